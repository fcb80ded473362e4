//! The cameras of a run: the thermal camera (`[sensors.thermal]`) on its oblique mount and
//! the nadir RGB mapping camera (`[sensors.mapping]`), both on the wgpu renderer, looking
//! at the scenario's world, victims and distractors from the vehicle's true pose.
//!
//! The thermal camera renders every frame at its rate (FFC timing, noise and fixed pattern
//! evolve frame by frame) and labels each from its id pass; the mapping camera takes an
//! image at its rate. [`Cameras::step`] returns what they took ([`CameraShot`]); what is
//! recorded of it, and how often, is the recording sink's business
//! ([`crate::recording`]).

use crate::schema::Scenario;
use msgs::seed::stream_seed;
use msgs::state::TruthState;
use msgs::{SimDuration, SimTime};
use nalgebra::Vector3;
use sensors_sim::render::Gpu;
use sensors_sim::thermal::{
    CameraCalibration, CameraPose, Environment, MappingCamera, Materials, Scene, ThermalCamera, ThermalShot,
};

/// One camera exposure.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraShot {
    /// A thermal frame with its per-actor truth.
    Thermal {
        /// The frame and its labels.
        shot: Box<ThermalShot>,
        /// Where the camera was.
        pose: CameraPose,
        /// Flat-field corrections so far.
        ffc_count: u32,
    },
    /// A mapping camera image.
    Mapping {
        /// The RGB image.
        image: Box<msgs::sensors::CameraImage>,
        /// Where the camera was.
        pose: CameraPose,
        /// The camera's calibration (intrinsics and lens distortion).
        calibration: Box<CameraCalibration>,
    },
}

struct Thermal {
    camera: ThermalCamera,
    period: SimDuration,
    next: SimTime,
    position_in_body_m: Vector3<f64>,
    pitch_down_deg: f64,
}

struct Mapping {
    camera: MappingCamera,
    /// The shortest interval between images (the camera's rate).
    period: SimDuration,
    next: SimTime,
    /// With a forward overlap: the fraction of the along-track footprint consecutive images
    /// share, and where the last image was taken.
    overlap: Option<f64>,
    last_ne_m: Option<[f64; 2]>,
}

/// With an overlap trigger, no images below this height above what the camera looks at
/// (take-off and landing), m.
pub const MAPPING_MIN_HEIGHT_M: f64 = 5.0;

/// The run's cameras.
pub struct Cameras {
    gpu: Gpu,
    scene: Scene,
    env: Environment,
    thermal: Option<Thermal>,
    mapping: Option<Mapping>,
}

impl Cameras {
    /// The cameras a scenario switches on (`None` when neither is).
    pub fn new(s: &Scenario, seed: u64, world: &sim::World) -> anyhow::Result<Option<Cameras>> {
        if s.sensors.thermal.is_none() && s.sensors.mapping.is_none() {
            return Ok(None);
        }
        let gpu = Gpu::new()?;
        let scene = Scene::build(world, &s.thermal.victims, &s.thermal.distractors, &Materials::shipped())
            .map_err(|e| anyhow::anyhow!("thermal: {e}"))?;
        let thermal = match &s.sensors.thermal {
            Some(p) => {
                let mut camera = ThermalCamera::new(&gpu, p.clone(), stream_seed(seed, "thermal"))?;
                camera.set_scene(&gpu, &scene);
                let position_in_body_m = Vector3::from(camera.calibration().position_m);
                Some(Thermal {
                    period: SimDuration::from_rate_hz(p.rate_hz),
                    next: SimTime::ZERO,
                    position_in_body_m,
                    pitch_down_deg: p.pitch_down_from_horizontal_deg,
                    camera,
                })
            }
            None => None,
        };
        let mapping = match &s.sensors.mapping {
            Some(m) => {
                let cal = crate::map::mapping_calibration(m.pitch_down_deg);
                let sensor = sensors_sim::thermal::MappingSensor::default();
                let mut camera = MappingCamera::with(&gpu, cal, sensor, stream_seed(seed, "mapping"))?;
                camera.set_scene(&gpu, &scene);
                // The first image one period in, when the autopilot has an estimate to stamp.
                let period = SimDuration::from_rate_hz(m.rate_hz);
                Some(Mapping {
                    camera,
                    period,
                    next: SimTime::ZERO + period,
                    overlap: m.forward_overlap,
                    last_ne_m: None,
                })
            }
            None => None,
        };
        Ok(Some(Cameras { gpu, scene, env: s.thermal.environment.clone(), thermal, mapping }))
    }

    /// The scene's victims and actors, and the renderer's name (for the statistics).
    pub fn describe(&self) -> (u32, usize, String) {
        let victims =
            self.scene.actors.iter().filter(|a| a.class == sensors_sim::thermal::ObjectClass::Person).count() as u32;
        (victims, self.scene.actors.len(), self.gpu.description())
    }

    /// Takes the frames due at `t` from the vehicle's true pose, appending them to `out`.
    pub fn step(
        &mut self,
        t: SimTime,
        truth: &TruthState,
        world: &sim::World,
        out: &mut Vec<CameraShot>,
    ) -> anyhow::Result<()> {
        self.scene.advance_to(t);
        if let Some(th) = self.thermal.as_mut()
            && t >= th.next
        {
            th.next += th.period;
            let body_from_camera = CameraCalibration::body_from_camera(th.pitch_down_deg);
            let pose =
                CameraPose::mounted(&truth.p_in_ned, &truth.ned_from_body, &th.position_in_body_m, &body_from_camera)
                    .moving(&truth.v_in_ned, &truth.omega_in_body_rad_s, &body_from_camera);
            let shot = th.camera.capture(&self.gpu, &self.scene, &pose, &self.env, t)?;
            out.push(CameraShot::Thermal { shot: Box::new(shot), pose, ffc_count: th.camera.ffc_count() });
        }
        if let Some(m) = self.mapping.as_mut()
            && t >= m.next
        {
            let cal = m.camera.calibration();
            let body_from_camera = CameraCalibration::body_from_camera(cal.pitch_down_from_horizontal_deg);
            let pose = CameraPose::mounted(
                &truth.p_in_ned,
                &truth.ned_from_body,
                &Vector3::from(cal.position_m),
                &body_from_camera,
            );
            if m.due(&pose, world) {
                m.next = t + m.period;
                m.last_ne_m = Some([pose.position_ned.x, pose.position_ned.y]);
                let calibration = Box::new(m.camera.calibration().clone());
                let image = m.camera.capture(&self.gpu, &self.scene, &pose, &self.env, t)?;
                out.push(CameraShot::Mapping { image: Box::new(image), pose, calibration });
            }
        }
        Ok(())
    }
}

impl Mapping {
    /// Whether an image is due from `pose` (the rate already allows one): always on a
    /// timer; with a forward overlap (a survey camera's distance trigger, as ArduPilot's
    /// `CAM_TRIGG_DIST`, here from the overlap), once the camera has moved
    /// `(1 - overlap)` of the along-track footprint (the image's height, which the nadir
    /// mount lays along the body's forward axis) at its height above what it looks at,
    /// and not below [`MAPPING_MIN_HEIGHT_M`].
    fn due(&self, pose: &CameraPose, world: &sim::World) -> bool {
        let Some(overlap) = self.overlap else { return true };
        let axis = pose.ned_from_camera * Vector3::z();
        // What the camera looks at: the nearest solid, or the water plane.
        let solid = world.cast_ray_m(&pose.position_ned, &axis, 2000.0);
        let water = world
            .water_level_z_m
            .filter(|_| axis.z > 1e-6)
            .map(|z| (z - pose.position_ned.z) / axis.z)
            .filter(|r| *r >= 0.0);
        let Some(range_m) = [solid, water].into_iter().flatten().reduce(f64::min) else { return false };
        let height_m = range_m * axis.z.max(0.0);
        if height_m < MAPPING_MIN_HEIGHT_M {
            return false;
        }
        let cal = self.camera.calibration();
        // The nadir footprint at its height; an oblique mount's at its slant range.
        let slant_m = height_m / cal.pitch_down_from_horizontal_deg.to_radians().sin();
        let footprint_m = slant_m * cal.height_px as f64 / cal.k[1][1];
        let Some([n, e]) = self.last_ne_m else { return true };
        let moved = (pose.position_ned.x - n).hypot(pose.position_ned.y - e);
        moved >= (1.0 - overlap) * footprint_m
    }
}
