//! The scenario file format (TOML). Every table rejects unknown keys, every value carries its
//! unit in its name, and [`validate`] reports every problem at once with the file, line
//! and what was expected. See `scenarios/README.md` for a commented example.

use msgs::sensors::SensorId;
use serde::Deserialize;

pub mod drift;
mod validate;

use std::collections::BTreeMap;
pub use validate::validate;

/// A whole scenario.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name (used for the run folder).
    pub name: String,
    /// What it shows.
    #[serde(default)]
    pub description: String,
    /// Run control.
    #[serde(default)]
    pub run: RunSpec,
    /// The world.
    pub world: WorldSpec,
    /// Vehicle overrides.
    #[serde(default)]
    pub vehicle: VehicleSpec,
    /// Wind.
    #[serde(default)]
    pub wind: WindSpec,
    /// The autopilot's estimate error model.
    #[serde(default)]
    pub estimator: crate::estimator::ErrorModel,
    /// Fly the autopilot on its EKF (fed by the scenario's IMU, baro, mag and GNSS) instead
    /// of truth plus errors.
    pub ekf: Option<flight::EkfParams>,
    /// Autopilot parameter overrides (ArduPilot names).
    #[serde(default)]
    pub params: BTreeMap<String, f32>,
    /// The companion link (copilot <-> autopilot).
    #[serde(default)]
    pub link: LinkSpec,
    /// What the copilot does.
    #[serde(default)]
    pub copilot: CopilotSpec,
    /// The mission.
    #[serde(default)]
    pub mission: MissionSpec,
    /// Simulated sensors; each table present switches that sensor on.
    #[serde(default)]
    pub sensors: SensorsSpec,
    /// Timed events.
    #[serde(default)]
    pub events: Vec<EventSpec>,
    /// Pass/fail criteria.
    #[serde(default)]
    pub expect: ExpectSpec,
    /// What the thermal camera sees: environment, victims and distractors.
    #[serde(default)]
    pub thermal: ThermalSpec,
    /// Randomisation ranges for `sartwin dataset`.
    #[serde(default)]
    pub dataset: DatasetSpec,
}

impl Scenario {
    /// The scenario without its thermal victim search: no thermal camera, detector, search
    /// lines, rescue (nor its keep-out zones) or search checks (the rubble field's mapping
    /// pass alone, say).
    pub fn without_victim_search(mut self) -> Scenario {
        (self.copilot.search_plan, self.copilot.thermal, self.copilot.rescue) = (None, None, None);
        self.copilot.keep_out.clear();
        self.expect.search = None;
        self.sensors.thermal = None;
        self.copilot.sensors.retain(|x| *x != SensorId::Thermal);
        self
    }
}

/// The thermal scene (`[thermal.environment]`, `[[thermal.victims]]`,
/// `[[thermal.distractors]]`).
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ThermalSpec {
    /// Air, water, sun, cloud, humidity, sea state.
    pub environment: sensors_sim::thermal::Environment,
    /// Victims.
    pub victims: Vec<sensors_sim::thermal::VictimSpec>,
    /// Hot distractors.
    pub distractors: Vec<sensors_sim::thermal::DistractorSpec>,
}

/// Ranges `sartwin dataset` draws from (`[dataset]`); each `[lo, hi]` is uniform.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatasetSpec {
    /// Camera height above the aimed-at point, m.
    pub altitude_m: [f64; 2],
    /// Optical axis below the horizontal, deg (the thesis mount is 30; 90 is nadir).
    pub pitch_down_deg: [f64; 2],
    /// Air temperature (the season), C.
    pub ambient_c: [f64; 2],
    /// How much colder than the air the water is, K.
    pub water_below_ambient_k: [f64; 2],
    /// Local solar time, h.
    pub time_of_day_h: [f64; 2],
    /// Sea state, Douglas.
    pub sea_state: [f64; 2],
    /// Relative humidity.
    pub relative_humidity: [f64; 2],
    /// Frames rendered per scenario seed (one randomised scene each).
    pub frames_per_seed: u32,
    /// Victims added at random in the search area per seed, on top of the scenario's.
    pub extra_victims: [u32; 2],
    /// Distractors added at random per seed, on top of the scenario's.
    pub extra_distractors: [u32; 2],
    /// The extra victims come in groups of this many (lo..=hi, the last group what is
    /// left), each within `group_radius_m` of a random point of the area: people on a
    /// campus walk, stand and play together, as HIT-UAV's frames show. [1, 1]: each alone.
    pub group_size: [u32; 2],
    /// Radius of a group, m.
    pub group_radius_m: f64,
    /// Half size of the square search area centred on `area_center_ne_m`, m.
    pub area_half_size_m: f64,
    /// Centre of the search area, north/east m.
    pub area_center_ne_m: [f64; 2],
    /// How far victims and distractors move from their scenario positions, m.
    pub position_jitter_m: f64,
    /// Fraction of frames aimed at a random point instead of a victim (background-heavy).
    pub background_fraction: f64,
    /// Smallest visible pixel count that gets a label.
    pub min_label_px: u32,
    /// Label the distractors as their own classes (else they are unlabelled hard negatives).
    pub label_distractors: bool,
    /// How far the labels reach beyond the object's visible pixels, each side, as a
    /// fraction of the box's side (at least one pixel): human labellers box the blurred
    /// outline with a margin, not the pixel-exact silhouette the id pass gives
    /// (`/thermal/truth` keeps the tight box). 0 leaves the tight boxes.
    pub label_padding: f64,
    /// The smallest box side a label gets, px, grown about its centre (0: none). Human
    /// labellers do not draw boxes smaller than about a dozen pixels: HIT-UAV's person boxes
    /// are 13 x 16 px at 130 m, where a person spans about 6 px (its sample's 60-130 m boxes
    /// shrink far less than 1 / altitude).
    pub label_min_side_px: u32,
    /// The 8-bit frames' automatic gain control (the Tau2's factory settings).
    pub agc: sensors_sim::thermal::Agc,
}

impl Default for DatasetSpec {
    fn default() -> Self {
        DatasetSpec {
            altitude_m: [10.0, 60.0],
            pitch_down_deg: [25.0, 90.0],
            ambient_c: [0.0, 35.0],
            water_below_ambient_k: [0.0, 8.0],
            time_of_day_h: [0.0, 24.0],
            sea_state: [0.0, 5.0],
            relative_humidity: [0.3, 0.95],
            frames_per_seed: 4,
            extra_victims: [0, 4],
            extra_distractors: [1, 4],
            group_size: [1, 1],
            group_radius_m: 5.0,
            area_half_size_m: 40.0,
            area_center_ne_m: [0.0, 0.0],
            position_jitter_m: 3.0,
            background_fraction: 0.15,
            min_label_px: 12,
            label_distractors: true,
            label_padding: 0.1,
            label_min_side_px: 0,
            agc: sensors_sim::thermal::Agc::default(),
        }
    }
}

/// Sensor tables: `[sensors.imu]`, `[sensors.baro]`, `[sensors.mag]` (keys and defaults in
/// `sensors_sim`'s parameter structs; an empty table takes every default).
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SensorsSpec {
    /// The IMU (ADIS16448 defaults).
    pub imu: Option<sensors_sim::imu::ImuParams>,
    /// The barometer (MS5611-like defaults).
    pub baro: Option<sensors_sim::baro::BaroParams>,
    /// The magnetometer.
    pub mag: Option<sensors_sim::mag::MagParams>,
    /// The GNSS receiver (nominal GPS constellation, shadowing by the world).
    pub gnss: Option<sensors_sim::gnss::GnssParams>,
    /// The stereo camera (VI-sensor calibration from `assets/calibration/vi_sensor.toml`).
    pub stereo: Option<sensors_sim::stereo::StereoParams>,
    /// The forward-horizontal 2D laser (Hokuyo UTM-30LX defaults).
    pub laser_forward: Option<sensors_sim::laser::LaserParams>,
    /// The FLIR Tau2-like thermal camera (calibration from `assets/calibration/flir_tau2.toml`).
    pub thermal: Option<sensors_sim::thermal::ThermalParams>,
    /// The RGB mapping camera (calibration from `assets/calibration/mapping_camera.toml`:
    /// nadir unless `pitch_down_deg` tilts it).
    pub mapping: Option<MappingSpec>,
    /// The downward-vertical cross-track 2D laser: the same keys, with the down mount as
    /// the default (see [`SensorsSpec::laser_down_params`]).
    pub laser_down: Option<toml::Table>,
}

impl SensorsSpec {
    /// Whether the scenario switches `sensor` on.
    pub fn has(&self, sensor: SensorId) -> bool {
        match sensor {
            SensorId::Imu => self.imu.is_some(),
            SensorId::Baro => self.baro.is_some(),
            SensorId::Mag => self.mag.is_some(),
            SensorId::Gnss => self.gnss.is_some(),
            SensorId::LaserForward => self.laser_forward.is_some(),
            SensorId::LaserDown => self.laser_down.is_some(),
            SensorId::Stereo => self.stereo.is_some(),
            SensorId::Thermal => self.thermal.is_some(),
            SensorId::Mapping => self.mapping.is_some(),
        }
    }

    /// The down laser's parameters: [`sensors_sim::laser::LaserParams::down`] with the
    /// table's keys on top; `None` when there is no `[sensors.laser_down]`.
    pub fn laser_down_params(&self) -> Option<Result<sensors_sim::laser::LaserParams, String>> {
        let user = self.laser_down.as_ref()?;
        let mut table = match toml::Table::try_from(sensors_sim::laser::LaserParams::down()) {
            Ok(t) => t,
            Err(e) => return Some(Err(e.to_string())),
        };
        for (k, v) in user {
            table.insert(k.clone(), v.clone());
        }
        Some(table.try_into::<sensors_sim::laser::LaserParams>().map_err(|e| e.message().trim().to_string()))
    }
}

/// The mapping camera (`[sensors.mapping]`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MappingSpec {
    /// Images per second (each recorded as a geotagged PNG); with `forward_overlap`, the
    /// most the camera takes.
    pub rate_hz: f64,
    /// Trigger by distance instead of time: an image each time the camera has moved
    /// `1 - forward_overlap` of its along-track ground footprint (photogrammetry wants
    /// 0.7-0.8), above 5 m over the ground. `None`: every `1 / rate_hz` s.
    pub forward_overlap: Option<f64>,
    /// The mount, degrees below the horizontal along the body's forward axis: 90 looks
    /// straight down (the calibration's, when unset); less is an oblique camera looking
    /// ahead. The copilot's calibration of the camera has the same mount.
    pub pitch_down_deg: Option<f64>,
}

impl Default for MappingSpec {
    fn default() -> Self {
        MappingSpec { rate_hz: 1.0, forward_overlap: None, pitch_down_deg: None }
    }
}

/// Run control.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSpec {
    /// Longest simulated time, s.
    pub duration_s: f64,
    /// Default seed (the CLI's `--seed` wins).
    pub seed: u64,
    /// Physics rate, Hz.
    pub physics_rate_hz: f64,
    /// Autopilot loop rate, Hz.
    pub autopilot_rate_hz: f64,
    /// Copilot rate, Hz.
    pub copilot_rate_hz: f64,
    /// Stop early when the vehicle has flown, landed and disarmed.
    pub stop_when_landed: bool,
    /// Truth recording rate, Hz.
    pub record_rate_hz: f64,
    /// UTC of sim time zero, Unix seconds (signing timestamps count from it).
    pub utc_start_unix_s: u64,
}

impl Default for RunSpec {
    fn default() -> RunSpec {
        RunSpec {
            duration_s: 300.0,
            seed: 1,
            physics_rate_hz: 1000.0,
            autopilot_rate_hz: 400.0,
            copilot_rate_hz: 50.0,
            stop_when_landed: true,
            record_rate_hz: 50.0,
            utc_start_unix_s: 1_781_000_000,
        }
    }
}

/// A geodetic origin.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OriginSpec {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Height above the WGS84 ellipsoid, m (reported as AMSL; geoid ignored).
    pub alt_m: f64,
}

/// World geometry.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldSpec {
    /// Scenario origin (the NED frame's origin).
    pub origin: OriginSpec,
    /// Ground slab half size, m (0: no ground).
    #[serde(default = "default_ground")]
    pub ground_half_size_m: f64,
    /// Ground material.
    #[serde(default = "default_ground_material")]
    pub ground_material: String,
    /// Buildings.
    #[serde(default)]
    pub buildings: Vec<sim::Building>,
    /// Free boxes.
    #[serde(default)]
    pub boxes: Vec<sim::Block>,
    /// Water surface height above the origin, m.
    pub water_level_m: Option<f64>,
    /// Buildings or heaps extruded from footprint polygons (triangle meshes).
    #[serde(default)]
    pub extrusions: Vec<sim::Extrusion>,
    /// Rolling terrain (a Rapier heightfield); replaces the flat ground slab.
    pub terrain: Option<TerrainSpec>,
}

/// Generated rolling terrain: a sum of seeded sinusoids, flat (0 m) at the centre.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainSpec {
    /// Half the side of the square terrain, m.
    pub half_size_m: f64,
    /// Grid spacing, m.
    #[serde(default = "default_cell")]
    pub cell_m: f64,
    /// Peak height variation, m.
    pub amplitude_m: f64,
    /// Typical hill wavelength, m.
    pub wavelength_m: f64,
    /// Material.
    #[serde(default = "default_ground_material")]
    pub material: String,
}
fn default_cell() -> f64 {
    5.0
}

fn default_ground() -> f64 {
    500.0
}
fn default_ground_material() -> String {
    "grass".into()
}

/// Vehicle overrides of the LIFT IV defaults.
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// Take-off mass, kg.
    pub mass_kg: Option<f64>,
    /// Battery capacity, mAh.
    pub battery_capacity_mah: Option<f64>,
    /// Initial charge, 0..1.
    pub battery_charge_frac: Option<f64>,
    /// Start position north, east, m.
    #[serde(default)]
    pub start_ne_m: [f64; 2],
    /// Start heading, degrees.
    #[serde(default)]
    pub start_yaw_deg: f64,
    /// Height of the surface the vehicle starts on, m up (default: the highest surface
    /// under `start_ne_m`, found by a ray cast; give 0 to start on the floor of a building).
    pub start_up_m: Option<f64>,
    /// What the gripper carries (`[vehicle.payload]`, a lifejacket by default): it falls
    /// when the autopilot is told MAV_CMD_DO_GRIPPER release ([`sim::payload`]).
    #[serde(default)]
    pub payload: sim::payload::PayloadParams,
}

/// Wind.
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct WindSpec {
    /// Mean wind speed, m/s.
    #[serde(default)]
    pub speed_mps: f64,
    /// Direction the wind blows from, degrees clockwise from north.
    #[serde(default)]
    pub from_deg: f64,
    /// Gust standard deviation, m/s.
    #[serde(default)]
    pub gust_sigma_mps: f64,
    /// Turbulence length scale, m.
    #[serde(default = "default_scale")]
    pub length_scale_m: f64,
}
fn default_scale() -> f64 {
    50.0
}

/// In-memory link properties.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkSpec {
    /// One-way latency, ms.
    pub latency_ms: f64,
    /// Frame loss probability, 0..1.
    pub loss: f64,
    /// Bandwidth, bytes per second (0: unlimited).
    pub bandwidth_bytes_s: f64,
    /// Sign the companion link with this 64-hex-digit key.
    pub sign_key_hex: Option<String>,
}
impl Default for LinkSpec {
    fn default() -> LinkSpec {
        LinkSpec { latency_ms: 2.0, loss: 0.0, bandwidth_bytes_s: 11_520.0 * 10.0, sign_key_hex: None }
    }
}

/// What the copilot does with the autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CopilotMode {
    /// Upload the scenario's mission, arm, fly it.
    #[default]
    Mission,
    /// Only watch: a ground station flies.
    Monitor,
}

/// The copilot (`[copilot]`).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CopilotSpec {
    /// `mission` (upload and fly the mission) or `monitor` (a GCS flies).
    pub mode: CopilotMode,
    /// The sensors wired to the onboard computer, whose messages the copilot is fed as its
    /// drivers would publish them (thesis 2.3.1: the VI-sensor's IMU and stereo pair, the
    /// lasers, the u-blox receiver and the cameras sit on the onboard PC). Each must be
    /// switched on in `[sensors]`.
    pub sensors: Vec<SensorId>,
    /// Each wired sensor's delivery latency to the onboard computer, ms (its driver's and
    /// the bus's: a u-blox receiver's solution comes ~50-100 ms after its epoch), e.g.
    /// `latency_ms = { gnss = 80 }`; on top of any `latency` fault.
    pub latency_ms: std::collections::BTreeMap<SensorId, f64>,
    /// The copilot's navigation filter (`[copilot.nav]`, thesis chapter 3): present, it
    /// runs on the wired IMU, barometer, magnetometer, GNSS and down laser; its keys are
    /// [`copilot::NavConfig`]'s.
    pub nav: Option<copilot::NavConfig>,
    /// The copilot's victim search (`[copilot.thermal]`, thesis 5.1): present, it runs on
    /// the wired thermal camera's frames with the navigation filter's poses; its tables
    /// (`normalization`, `detector`, `image_tracker`, `georef`, `world_tracker`) are
    /// [`copilot::thermal::SearchParams`]'s, every key named as the thesis names it.
    pub thermal: Option<copilot::thermal::SearchParams>,
    /// The search pattern the copilot plans and flies (`[copilot.search_plan]`, thesis 6.1's
    /// scanning mission): lines over `area` (a circle `{ center_ne_m, radius_m }` or a
    /// polygon `{ polygon_ne_m }`, north/east of the origin) spaced by the thermal camera's
    /// footprint; [`copilot::mission::SearchPlanParams`]'s keys. Its lines follow
    /// `mission.waypoints` (a mapping pass first, say; no `mission.lawnmower` with it);
    /// `[mission]` still gives the take-off, the speed and the end.
    pub search_plan: Option<copilot::mission::SearchPlanParams>,
    /// The rescue after the scan (`[copilot.rescue]`): to the isolated victim in GUIDED, a
    /// lifejacket dropped over it, tracking, home; [`copilot::mission::RescueParams`]'s keys.
    /// It needs `[copilot.search_plan]` and `mission.end = "hold"` (it returns itself).
    pub rescue: Option<copilot::mission::RescueParams>,
    /// What the operator knows of the obstacles around the search (`[[copilot.keep_out]]`,
    /// each `{ polygon_ne_m = [[n, e], ...], top_m }`: a footprint north/east of the origin
    /// and its top above the origin, m): the rescue's legs keep `clearance_m` from them
    /// ([`copilot::mission::KeepOut`]). Needs `[copilot.rescue]`.
    pub keep_out: Vec<KeepOutSpec>,
    /// The aerial mapping (`[copilot.mapping]`, thesis chapter 4): present, the copilot
    /// geotags the wired mapping camera's images with its navigation estimate, matches them
    /// as they come, and at the end of the run makes the map (`map.png`, `map.tif`,
    /// `map.kml`, `map.json` in the run folder); its keys are
    /// [`copilot::mapping::MapParams`]'s.
    pub mapping: Option<copilot::mapping::MapParams>,
    /// The map's classification (`[copilot.classify]`, thesis 4.7): the operator's training
    /// regions (`samples = [{ class, polygon_ne_m }]`, classes `vegetation`, `concrete`,
    /// `houses`, `soil`, `water`) and the classifier's `params`; the classified map is
    /// written beside the map (`classes.png`, `classes.tif`). Needs `[copilot.mapping]`.
    pub classify: Option<crate::map::classes::ClassifySpec>,
    /// Ground control points for the map (`[copilot.control_points]`, thesis 4.5): `count`
    /// of the ground marks' corners, surveyed and marked in the images by an operator
    /// (simulated: [`crate::map::control`]); the map is drawn through Eq. 4.5 to them and
    /// the other corners stay checkpoints. Needs `[copilot.mapping]`.
    pub control_points: Option<crate::map::control::ControlSpec>,
    /// A thermal map of the wired thermal camera's frames (`[copilot.thermal_map]`, after
    /// thesis Fig. 63): the mapping pipeline on frames kept for `forward_overlap`, greyed
    /// through one fixed window; `thermal_map.png`, `.tif`, `.kml`, `.json` at the end of the
    /// run ([`copilot::mapping::thermal`]). Its `mapping` keys are `[copilot.mapping]`'s.
    pub thermal_map: Option<copilot::mapping::ThermalMapParams>,
}

/// One keep-out zone (`[[copilot.keep_out]]`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeepOutSpec {
    /// Footprint vertices north, east of the origin, m, in order.
    pub polygon_ne_m: Vec<[f64; 2]>,
    /// Its top above the origin, m.
    pub top_m: f64,
}

/// The mission: a take-off, then explicit waypoints or a lawnmower over a polygon, then an end.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionSpec {
    /// Take-off altitude above home, m (0: no take-off item).
    pub takeoff_alt_m: f64,
    /// Horizontal speed, m/s (0: WPNAV_SPEED).
    pub speed_mps: f64,
    /// Explicit waypoints.
    pub waypoints: Vec<WaypointSpec>,
    /// A generated survey pattern.
    pub lawnmower: Option<LawnmowerSpec>,
    /// What comes after the last waypoint.
    pub end: MissionEnd,
}
impl Default for MissionSpec {
    fn default() -> MissionSpec {
        MissionSpec {
            takeoff_alt_m: 10.0,
            speed_mps: 0.0,
            waypoints: Vec::new(),
            lawnmower: None,
            end: MissionEnd::Rtl,
        }
    }
}

/// How a mission ends (`mission.end`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissionEnd {
    /// Return to launch and land there.
    Rtl,
    /// Land where the last waypoint is.
    Land,
    /// Hold at the last waypoint (no end item).
    Hold,
}

/// A waypoint.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaypointSpec {
    /// North, east of the origin, m (or give lat/lon).
    pub ne_m: Option<[f64; 2]>,
    /// Latitude, degrees.
    pub lat_deg: Option<f64>,
    /// Longitude, degrees.
    pub lon_deg: Option<f64>,
    /// Altitude above home, m.
    pub alt_m: f64,
    /// Hold time, s.
    #[serde(default)]
    pub hold_s: f64,
    /// Acceptance radius, m (0: WPNAV_RADIUS).
    #[serde(default)]
    pub acceptance_m: f64,
    /// Ground speed from this waypoint on, m/s: a DO_CHANGE_SPEED item before it (0: keep
    /// the speed flown so far).
    #[serde(default)]
    pub speed_mps: f64,
}

/// A boustrophedon survey over a polygon.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LawnmowerSpec {
    /// Polygon vertices north, east, m.
    pub polygon_ne_m: Vec<[f64; 2]>,
    /// Altitude above home, m.
    pub alt_m: f64,
    /// Line spacing, m.
    pub spacing_m: f64,
    /// Direction of the lines, degrees clockwise from north.
    #[serde(default)]
    pub angle_deg: f64,
}

/// Which MAVLink link an event acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkName {
    /// Copilot <-> autopilot.
    Companion,
    /// Ground station <-> autopilot.
    Gcs,
}

/// A timed event (`[[events]]`), told apart by its `kind`.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EventSpec {
    /// A link goes down both ways.
    LinkLoss {
        /// When, s.
        at_s: f64,
        /// How long, s (0: for the rest of the run).
        #[serde(default)]
        duration_s: f64,
        /// Which link.
        link: LinkName,
    },
    /// An autopilot parameter is set (as a ground station would).
    Param {
        /// When, s.
        at_s: f64,
        /// Parameter name (ArduPilot's).
        name: String,
        /// Value.
        value: f32,
    },
    /// A sensor fault (`fault = { type = "unplug" }`, see `sensors_sim::faults`).
    SensorFault {
        /// When, s.
        at_s: f64,
        /// How long, s (0: for the rest of the run).
        #[serde(default)]
        duration_s: f64,
        /// Which sensor.
        sensor: SensorId,
        /// The fault.
        fault: sensors_sim::faults::FaultSpec,
    },
}

impl EventSpec {
    /// When it happens, s.
    pub fn at_s(&self) -> f64 {
        match self {
            EventSpec::LinkLoss { at_s, .. } | EventSpec::Param { at_s, .. } | EventSpec::SensorFault { at_s, .. } => {
                *at_s
            }
        }
    }

    /// How long it lasts, s (0: for the rest of the run; a parameter change is instant).
    pub fn duration_s(&self) -> f64 {
        match self {
            EventSpec::LinkLoss { duration_s, .. } | EventSpec::SensorFault { duration_s, .. } => *duration_s,
            EventSpec::Param { .. } => 0.0,
        }
    }

    /// The window it acts over: from `at_s` to the end of its duration (never, for 0).
    pub fn window(&self) -> (msgs::SimTime, msgs::SimTime) {
        let start = msgs::SimTime::from_secs_f64(self.at_s());
        let end = if self.duration_s() > 0.0 {
            msgs::SimTime::from_secs_f64(self.at_s() + self.duration_s())
        } else {
            msgs::SimTime(u64::MAX)
        };
        (start, end)
    }
}

/// Pass/fail criteria; each present key is one check.
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ExpectSpec {
    /// Landed and disarmed within this horizontal distance of home, m.
    pub landed_within_m_of_home: Option<f64>,
    /// Every mission waypoint passed within this distance (3D), m.
    pub waypoints_within_m: Option<f64>,
    /// No collision with anything but the ground.
    pub no_collision: Option<bool>,
    /// Finished (landed and disarmed) before this time, s.
    pub finished_before_s: Option<f64>,
    /// A failsafe that must have triggered: `companion`, `gcs`, `battery_low`,
    /// `battery_critical` or `fence`.
    pub failsafe: Option<flight::Failsafe>,
    /// Hover-hold check.
    pub hover: Option<HoverExpect>,
    /// The copilot's navigation against the truth (`[expect.nav]`; needs `[copilot.nav]`).
    pub nav: Option<NavExpect>,
    /// The copilot's victim search against the truth (`[expect.search]`; needs
    /// `[copilot.thermal]`).
    pub search: Option<SearchExpect>,
    /// The copilot's aerial map against the world's checkpoints (`[expect.map]`; needs
    /// `[copilot.mapping]`).
    pub map: Option<MapExpect>,
}

/// Aerial-map checks (`[expect.map]`): each key present is a check of `summary.json`'s
/// `run.map` figures.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapExpect {
    /// Largest median error at the checkpoints (the ground marks' corners), m.
    pub checkpoint_median_max_m: Option<f64>,
    /// Largest 95th-percentile error at the checkpoints, m.
    pub checkpoint_p95_max_m: Option<f64>,
    /// Fewest checkpoints the map must show.
    pub checkpoints_min: Option<u32>,
    /// Smallest fraction of the images in the map.
    pub mapped_fraction_min: Option<f64>,
    /// Largest reprojection RMSE after the bundle adjustment, px.
    pub reprojection_rmse_max_px: Option<f64>,
    /// Smallest fraction of the classified map's pixels of the right class (needs
    /// `[copilot.classify]`).
    pub class_accuracy_min: Option<f64>,
}

/// Victim-search checks (`[expect.search]`): each key present is a check of
/// `summary.json`'s `run.search` figures (see `scenarios::victims::SearchSummary`).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchExpect {
    /// Fewest true victims with a confirmed track.
    pub victims_confirmed_min: Option<u32>,
    /// Largest median georeferencing error of the confirmed victims, m.
    pub median_error_max_m: Option<f64>,
    /// Most confirmed tracks near no victim.
    pub false_tracks_max: Option<u32>,
    /// Most victims the thermal camera never saw (buried, hidden under a roof) with a
    /// confirmed track all the same: a report of a person no camera could see is a false
    /// report however near it lands (a warm patch of rubble over them, say).
    pub unseen_reported_max: Option<u32>,
    /// Largest drift-velocity error of any confirmed victim, m/s.
    pub drift_error_max_mps: Option<f64>,
    /// Latest time the first victim may be confirmed, s.
    pub first_confirmed_before_s: Option<f64>,
    /// Farthest the lifejacket may land from the nearest victim, m (it must have been
    /// dropped).
    pub lifejacket_within_m: Option<f64>,
    /// Farthest the lifejacket may land from the nearest victim or distractor, m: the drop's
    /// own accuracy, whether the rescue went for a victim or for a false track.
    pub lifejacket_on_target_m: Option<f64>,
}

/// Navigation checks (`[expect.nav]`): each key present is a check of `summary.json`'s
/// `nav` figures.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavExpect {
    /// Largest horizontal position RMSE, m.
    pub horizontal_rmse_m: Option<f64>,
    /// Largest vertical position RMSE, m.
    pub vertical_rmse_m: Option<f64>,
    /// Largest horizontal error at any estimate, m.
    pub max_horizontal_error_m: Option<f64>,
    /// Largest roll and pitch RMSE, degrees.
    pub roll_pitch_rmse_deg: Option<f64>,
    /// Largest yaw RMSE, degrees.
    pub yaw_rmse_deg: Option<f64>,
    /// Largest mean position NEES (3 for a consistent filter).
    pub mean_nees_pos_max: Option<f64>,
    /// Smallest fraction of estimates with the horizontal error inside 3 sigma.
    pub inside_3_sigma_min: Option<f64>,
    /// The copilot's horizontal RMSE at most this fraction of the receiver's own.
    pub horizontal_rmse_vs_receiver_max: Option<f64>,
    /// Longest gap between estimates once aligned, s.
    pub longest_gap_s: Option<f64>,
    /// Largest RMSE of the height above the surface below (the down laser's), m.
    pub height_above_surface_rmse_m: Option<f64>,
}

/// Hover-hold check over a time window.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoverExpect {
    /// Window start, s.
    pub from_s: f64,
    /// Window end, s.
    pub to_s: f64,
    /// Altitude above home the vehicle should hold, m.
    pub alt_m: f64,
    /// Largest altitude error allowed, m.
    pub alt_within_m: f64,
    /// Largest horizontal drift from the window's first position... from home, m.
    pub pos_within_m: f64,
}

/// One problem found in a scenario file.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// Dotted key path.
    pub path: String,
    /// 1-based line in the file, when known.
    pub line: Option<usize>,
    /// What was expected.
    pub message: String,
}

/// Parsing or validation failed: every problem, with the file name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}", render(.file, .problems))]
pub struct ScenarioError {
    /// File name as given.
    pub file: String,
    /// Problems found.
    pub problems: Vec<Problem>,
}

fn render(file: &str, problems: &[Problem]) -> String {
    problems
        .iter()
        .map(|p| match p.line {
            Some(l) => format!("{file}:{l}: {}: {}", p.path, p.message),
            None => format!("{file}: {}: {}", p.path, p.message),
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Line starts of a source, for line numbers of byte offsets in O(log n) (a file with
/// 100,000 problems is reported in linear time).
struct Lines(Vec<usize>);

impl Lines {
    fn new(src: &str) -> Lines {
        Lines(std::iter::once(0).chain(src.match_indices('\n').map(|(i, _)| i + 1)).collect())
    }
    /// The 1-based line of `offset`.
    fn of(&self, offset: usize) -> usize {
        self.0.partition_point(|&start| start <= offset)
    }
}

/// Finds the span of a dotted path like `mission.waypoints[2].alt_m` in the source; for a
/// key the file leaves to its default, the span of the deepest table that is written.
fn span_of_path(doc: &toml_edit::Document<&str>, path: &str) -> Option<std::ops::Range<usize>> {
    let mut item: Option<&toml_edit::Item> = None;
    let mut span = None;
    for part in path.split('.') {
        let (key, idx) = match part.find('[') {
            Some(i) => (&part[..i], part[i + 1..part.len().saturating_sub(1)].parse::<usize>().ok()),
            None => (part, None),
        };
        let Some(next) = (match item {
            None => doc.as_table().get(key),
            Some(it) => it.get(key),
        }) else {
            break;
        };
        let Some(next) = (match idx {
            Some(i) => next.get(i),
            None => Some(next),
        }) else {
            break;
        };
        if let Some(s) = next.span() {
            span = Some(s);
        } else if let Some(t) = next.as_table() {
            span = t.span().or(span);
        }
        item = Some(next);
    }
    span
}

/// The largest scenario file read (a scenario is a few kB; this bounds what `validate
/// /dev/zero` or a runaway generator can make us read).
pub const MAX_SCENARIO_BYTES: usize = 1 << 20;

/// The most problems reported for one file (the rest are counted).
const MAX_PROBLEMS: usize = 100;

/// Parses and validates a scenario from its bytes: at most [`MAX_SCENARIO_BYTES`], UTF-8
/// (an invalid byte is reported with its line and column), then as [`parse`].
pub fn parse_bytes(file: &str, bytes: &[u8]) -> Result<Scenario, ScenarioError> {
    let one = |line, message: String| ScenarioError {
        file: file.into(),
        problems: vec![Problem { path: "scenario".into(), line, message }],
    };
    if bytes.len() > MAX_SCENARIO_BYTES {
        return Err(one(None, format!("more than {MAX_SCENARIO_BYTES} bytes: not a scenario file")));
    }
    match std::str::from_utf8(bytes) {
        Ok(src) => parse(file, src),
        Err(e) => {
            let at = e.valid_up_to();
            let line = bytes[..at].iter().filter(|&&b| b == b'\n').count() + 1;
            let column = at - bytes[..at].iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1) + 1;
            Err(one(Some(line), format!("byte 0x{:02X} at column {column} is not UTF-8", bytes[at])))
        }
    }
}

/// A value found in a document: its dotted path, span and value.
type Found = Vec<(String, Option<std::ops::Range<usize>>, f64)>;

/// Every float in the document that is NaN or infinite (TOML allows `nan` and `inf`; no
/// quantity of a scenario may be either), with its path and span.
fn non_finite(doc: &toml_edit::Document<&str>) -> Found {
    fn walk(item: &toml_edit::Item, path: String, out: &mut Found) {
        match item {
            toml_edit::Item::Value(v) => value(v, path, out),
            toml_edit::Item::Table(t) => {
                for (k, it) in t.iter() {
                    walk(it, join(&path, k), out);
                }
            }
            toml_edit::Item::ArrayOfTables(a) => {
                for (i, t) in a.iter().enumerate() {
                    for (k, it) in t.iter() {
                        walk(it, join(&format!("{path}[{i}]"), k), out);
                    }
                }
            }
            toml_edit::Item::None => {}
        }
    }
    fn value(v: &toml_edit::Value, path: String, out: &mut Found) {
        match v {
            toml_edit::Value::Float(f) if !f.value().is_finite() => out.push((path, v.span(), *f.value())),
            toml_edit::Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    value(x, format!("{path}[{i}]"), out);
                }
            }
            toml_edit::Value::InlineTable(t) => {
                for (k, x) in t.iter() {
                    value(x, join(&path, k), out);
                }
            }
            _ => {}
        }
    }
    fn join(path: &str, key: &str) -> String {
        if path.is_empty() { key.to_string() } else { format!("{path}.{key}") }
    }
    let mut out = Vec::new();
    for (k, it) in doc.as_table().iter() {
        walk(it, k.to_string(), &mut out);
    }
    out
}

/// Parses and validates a scenario. `file` names it in messages.
pub fn parse(file: &str, src: &str) -> Result<Scenario, ScenarioError> {
    let lines = Lines::new(src);
    let err = |mut problems: Vec<Problem>| {
        let extra = problems.len().saturating_sub(MAX_PROBLEMS);
        problems.truncate(MAX_PROBLEMS);
        if extra > 0 {
            let message = format!("and {extra} more problems");
            problems.push(Problem { path: "scenario".into(), line: None, message });
        }
        ScenarioError { file: file.into(), problems }
    };
    let doc = toml_edit::Document::parse(src);
    if let Ok(doc) = &doc {
        let bad: Vec<Problem> = non_finite(doc)
            .into_iter()
            .map(|(path, span, v)| Problem {
                path,
                line: span.map(|s| lines.of(s.start)),
                message: format!("expected a finite number, got {v}"),
            })
            .collect();
        if !bad.is_empty() {
            return Err(err(bad));
        }
    }
    let scenario: Scenario = match toml::from_str(src) {
        Ok(s) => s,
        Err(e) => {
            let line = e.span().map(|s| lines.of(s.start));
            let message = e.message().trim().to_string();
            return Err(err(vec![Problem { path: "scenario".into(), line, message }]));
        }
    };
    let mut problems = validate(&scenario);
    if !problems.is_empty() {
        if let Ok(doc) = &doc {
            for p in &mut problems {
                p.line = span_of_path(doc, &p.path).map(|s| lines.of(s.start));
            }
        }
        return Err(err(problems));
    }
    Ok(scenario)
}
