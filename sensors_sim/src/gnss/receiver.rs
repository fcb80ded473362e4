//! One receiver's view of the sky in an epoch (the rover's, or the base station's): for each
//! satellite, the transmit time, the paths through the world, the tracking loops, and the
//! observables with their noise.

use super::almanac::{Orbit, SatState};
use super::constellation::{C_MPS, LAMBDA_L1_M, OMEGA_E_RAD_S};
use super::paths::{Path, PathLosses, Tracer, db_to_amplitude};
use super::signal::{Tracked, track};
use super::{GnssParams, iono_obliquity, iono_pierce_offset_m, tropo_mapping};
use msgs::SimTime;
use msgs::sensors::{Constellation, GnssObservation, SignalPath};
use nalgebra::{Complex, Matrix3, Vector3};
use navcore::gnss::sat_in_reception_frame;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::collections::BTreeMap;

/// A satellite's key: system and number.
pub(crate) type SatKey = (Constellation, u8);

/// A satellite's carrier lock.
pub(crate) struct Lock {
    pub(crate) since: SimTime,
    pub(crate) ambiguity_cycles: f64,
    /// Hatch filter state: (smoothed pseudorange, last carrier phase in m, epochs).
    pub(crate) smooth: Option<(f64, f64, f64)>,
    /// The path the loops are locked to (a change of path is a cycle slip).
    pub(crate) path_id: u32,
    /// The last epoch's carrier delay over the geometric range, the path's and a spoofer's
    /// (for the Doppler), m.
    pub(crate) last_carrier: Option<(SimTime, f64)>,
}

impl Lock {
    pub(crate) fn new(t: SimTime, path_id: u32) -> Lock {
        Lock { since: t, ambiguity_cycles: 0.0, smooth: None, path_id, last_carrier: None }
    }
}

/// A receiver: its noise stream, clock, locks and fading states.
pub(crate) struct Station {
    pub(crate) rng: ChaCha8Rng,
    pub(crate) clock_bias_m: f64,
    pub(crate) clock_drift_mps: f64,
    pub(crate) locks: BTreeMap<SatKey, Lock>,
    pub(crate) diffuse: BTreeMap<SatKey, Complex<f64>>,
    pub(crate) last_antenna: Option<Vector3<f64>>,
}

impl Station {
    pub(crate) fn new(mut rng: ChaCha8Rng, clock_bias_sigma_m: f64) -> Station {
        let n = |rng: &mut ChaCha8Rng| -> f64 { StandardNormal.sample(rng) };
        let clock_bias_m = n(&mut rng) * clock_bias_sigma_m;
        let clock_drift_mps = n(&mut rng) * 1.0;
        Station {
            rng,
            clock_bias_m,
            clock_drift_mps,
            locks: BTreeMap::new(),
            diffuse: BTreeMap::new(),
            last_antenna: None,
        }
    }

    /// The clock's random-walk drift over `dt` s.
    pub(crate) fn advance_clock(&mut self, random_walk_mps_sqrt_s: f64, dt: f64) {
        let n: f64 = StandardNormal.sample(&mut self.rng);
        self.clock_drift_mps += n * random_walk_mps_sqrt_s * dt.sqrt();
        self.clock_bias_m += self.clock_drift_mps * dt;
    }
}

/// Where a receiver is in one epoch and what its signals cross.
pub(crate) struct View<'a> {
    pub(crate) t: SimTime,
    pub(crate) dt_s: f64,
    /// GPS time of reception, s.
    pub(crate) gps_s: f64,
    /// Reference time of the satellites' clock polynomials, GPS s.
    pub(crate) clock_ref_gps_s: f64,
    pub(crate) antenna_ned: Vector3<f64>,
    pub(crate) antenna_ecef: Vector3<f64>,
    /// Local NED at the antenna from ECEF (elevations, azimuths).
    pub(crate) ned_from_ecef_rx: Matrix3<f64>,
    /// The world's NED from ECEF (ray directions).
    pub(crate) ned_from_ecef_world: Matrix3<f64>,
    pub(crate) vel_ecef: Vector3<f64>,
    /// Height over the surface under the antenna, m.
    pub(crate) height_m: Option<f64>,
    /// The walls' tracer; `None`: an open sky (a base station on its mast).
    pub(crate) tracer: Option<&'a Tracer>,
    pub(crate) caster: &'a sim::RayCaster<'a>,
    pub(crate) jamming_db: f64,
    pub(crate) spoof_offset_ned_m: Vector3<f64>,
    pub(crate) iono_scale: f64,
    /// The ionosphere's relative gradient (north, east) per metre of pierce-point offset.
    pub(crate) iono_gradient_per_m: (f64, f64),
    pub(crate) tropo_scale: f64,
}

/// One satellite at its transmit time, seen from the antenna.
pub(crate) struct Sighting {
    pub(crate) key: SatKey,
    /// The satellite's true state at transmission (ECEF of the transmit time).
    pub(crate) state: SatState,
    /// The broadcast position at transmission (with the ephemeris error).
    pub(crate) broadcast: Vector3<f64>,
    /// Unit line of sight in the reception frame (ECEF) and the geometric range.
    pub(crate) e: Vector3<f64>,
    pub(crate) range: f64,
    /// The satellite's velocity in the reception frame.
    pub(crate) vel_rx: Vector3<f64>,
    pub(crate) elev: f64,
    pub(crate) az_deg: f64,
}

/// The satellite's state at the time its signal left for `view`'s antenna: the transit
/// time solved by iteration from `first` (the state 75 ms before the reception: two more
/// rounds bring the range within a nanometre, for the satellite moves at most ~1 km/s
/// along the line of sight, so each round shrinks the transit's error by ~3e-6).
fn sight(orbit: &Orbit, first: SatState, eph_err: &Vector3<f64>, view: &View<'_>) -> Sighting {
    let rx = view.antenna_ecef;
    let mut state = first;
    for _ in 0..2 {
        let tau = (sat_in_reception_frame(&state.pos, &rx) - rx).norm() / C_MPS;
        state = orbit.state(view.gps_s - tau, view.clock_ref_gps_s);
    }
    let sat_rx = sat_in_reception_frame(&state.pos, &rx);
    let los = sat_rx - rx;
    let range = los.norm();
    let e = los / range;
    let theta = OMEGA_E_RAD_S * (state.pos - rx).norm() / C_MPS;
    let (s, c) = theta.sin_cos();
    let v = state.vel;
    let vel_rx = Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z);
    let e_ned = view.ned_from_ecef_rx * e;
    Sighting {
        key: (orbit.constellation, orbit.prn),
        state,
        broadcast: state.pos + eph_err,
        e,
        range,
        vel_rx,
        elev: (-e_ned.z).asin(),
        az_deg: e_ned.y.atan2(e_ned.x).to_degrees().rem_euclid(360.0),
    }
}

/// The elevation (rad) of a satellite at `pos` (ECEF) seen from the view's antenna, without
/// the transit: within a hundredth of a degree of the true one, enough to skip those well
/// below the mask.
fn rough_elevation(pos: &Vector3<f64>, view: &View<'_>) -> f64 {
    let e_ned = view.ned_from_ecef_rx * (pos - view.antenna_ecef).normalize();
    (-e_ned.z).asin()
}

impl Station {
    /// This receiver's observations of `sky` (orbits with their ephemeris errors) in one
    /// epoch, and how many satellites were above the mask.
    pub(crate) fn observe_sky(
        &mut self,
        p: &GnssParams,
        sky: &[(Orbit, Vector3<f64>)],
        view: &View<'_>,
    ) -> (Vec<GnssObservation>, u8) {
        let losses = PathLosses {
            reflections: p.reflections,
            wall_reflection_loss_db: p.wall_reflection_loss_db,
            ground_reflection_loss_db: p.ground_reflection_loss_db,
        };
        let moved = self.last_antenna.map_or(0.0, |a| (view.antenna_ned - a).norm());
        self.last_antenna = Some(view.antenna_ned);
        let rho = (-view.dt_s / 10.0 - moved / (2.0 * LAMBDA_L1_M)).exp();
        let diffuse_sigma = db_to_amplitude(p.rician_k_db);
        let clock = (self.clock_bias_m, self.clock_drift_mps);
        let mut observations = Vec::new();
        let mut above = 0u8;
        let mut in_view = Vec::new();
        let mask = p.elevation_mask_deg.to_radians();
        for (orbit, eph_err) in sky {
            let first = orbit.state(view.gps_s - 0.075, view.clock_ref_gps_s);
            if rough_elevation(&first.pos, view) < mask - 0.02 {
                continue; // more than a degree below the mask
            }
            let s = sight(orbit, first, eph_err, view);
            if s.elev.to_degrees() < p.elevation_mask_deg {
                continue;
            }
            above = above.saturating_add(1);
            in_view.push(s.key);
            let u = view.ned_from_ecef_world * s.e;
            let paths = match view.tracer {
                Some(tracer) => tracer.paths(view.caster, &view.antenna_ned, &u, view.height_m, &losses),
                None => open_sky_paths(view.height_m, &u, &losses),
            };
            // The diffuse component's Gauss-Markov step (stationary at first sight).
            let (n1, n2): (f64, f64) = (StandardNormal.sample(&mut self.rng), StandardNormal.sample(&mut self.rng));
            let fresh = Complex::new(n1, n2) * (diffuse_sigma / std::f64::consts::SQRT_2);
            let z = match self.diffuse.get(&s.key) {
                Some(prev) => prev * rho + fresh * (1.0 - rho * rho).sqrt(),
                None => fresh,
            };
            self.diffuse.insert(s.key, z);
            // Rician: the diffuse power is K below the strongest specular path's.
            let strongest = paths.iter().map(|p| p.amplitude).fold(0.0, f64::max);
            let Some(tracked) = track(&paths, z * strongest, p.correlator_spacing_chips) else { continue };
            let cn0 = p.open_sky_cn0_dbhz(s.elev) + tracked.gain_db - view.jamming_db
                + 0.5 * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut self.rng);
            if cn0 < p.tracking_threshold_dbhz {
                continue;
            }
            let lock = self.locks.entry(s.key).or_insert_with(|| Lock::new(view.t, tracked.id));
            if lock.path_id != tracked.id {
                *lock = Lock::new(view.t, tracked.id); // the loops jump to another path: a slip
            }
            // A spoofer replays signals consistent with a receiver moved by the offset.
            let spoof = -s.e.dot(&(view.ned_from_ecef_world.transpose() * view.spoof_offset_ned_m));
            observations.push(observe(p, &mut self.rng, lock, view, &s, &tracked, clock, spoof, cn0));
        }
        // Satellites not tracked this epoch lose lock: the next acquisition is a cycle slip.
        self.locks.retain(|key, _| observations.iter().any(|o| (o.constellation, o.prn) == *key));
        self.diffuse.retain(|key, _| in_view.contains(key));
        (observations, above)
    }
}

/// A mast in the open: the direct path and the ground's reflection.
fn open_sky_paths(height_m: Option<f64>, u: &Vector3<f64>, losses: &PathLosses) -> Vec<Path> {
    let mut paths = vec![Path { kind: SignalPath::Direct, id: 0, amplitude: 1.0, delay_m: 0.0, phase_rad: 0.0 }];
    if let Some(h) = height_m.filter(|h| *h > 0.0) {
        let delay_m = 2.0 * h * (-u.z);
        paths.push(Path {
            kind: SignalPath::Reflected,
            id: 1,
            amplitude: db_to_amplitude(losses.ground_reflection_loss_db),
            delay_m,
            phase_rad: -2.0 * std::f64::consts::PI * delay_m / LAMBDA_L1_M + std::f64::consts::PI,
        });
    }
    paths
}

/// One tracked satellite's observables (`clock`: the receiver's bias, m, and drift, m/s): draws the integer ambiguity at a new lock, then the
/// code, carrier and Doppler noise (in that order), and runs the Hatch filter.
#[allow(clippy::too_many_arguments)]
fn observe(
    p: &GnssParams,
    rng: &mut ChaCha8Rng,
    lock: &mut Lock,
    view: &View<'_>,
    s: &Sighting,
    tracked: &Tracked,
    clock: (f64, f64),
    spoof_m: f64,
    cn0: f64,
) -> GnssObservation {
    let t = view.t;
    if lock.since == t {
        lock.ambiguity_cycles = (rng.random::<f64>() * 2.0e6 - 1.0e6).round();
    }
    let broadcast_iono = p.iono_zenith_m * iono_obliquity(s.elev);
    let (dn, de) = iono_pierce_offset_m(s.elev, s.az_deg.to_radians());
    let (gn, ge) = view.iono_gradient_per_m;
    // Pierce points in the world's frame: a base 10 km away sees a slightly different
    // ionosphere (about 1 ppm of the baseline in the differences).
    let (pn, pe) = (dn + view.antenna_ned.x, de + view.antenna_ned.y);
    let iono = broadcast_iono * (1.0 + gn * pn + ge * pe).max(0.1);
    let tropo = p.tropo_zenith_m * tropo_mapping(s.elev);
    let nc: f64 = StandardNormal.sample(rng);
    let np: f64 = StandardNormal.sample(rng);
    let nd: f64 = StandardNormal.sample(rng);
    let common = s.range + spoof_m + clock.0 - s.state.clock_m + tropo;
    let pseudorange_m = common + iono + tracked.code_error_m + nc * p.code_sigma_m(cn0);
    let carrier_m = common - iono + tracked.carrier_error_m + np * p.phase_sigma_m(cn0);
    // Hatch filter: average the code with the carrier's change, over up to
    // carrier_smoothing_s (restarted by a slip, i.e. a new lock).
    let n_max = (p.carrier_smoothing_s * p.rate_hz).max(1.0);
    let carrier_with_amb_m = carrier_m + lock.ambiguity_cycles * LAMBDA_L1_M;
    let smoothed = match lock.smooth {
        Some((prev, prev_carrier, n)) if n_max > 1.0 => {
            let n = (n + 1.0).min(n_max);
            (pseudorange_m + (n - 1.0) * (prev + carrier_with_amb_m - prev_carrier)) / n
        }
        _ => pseudorange_m,
    };
    let n_now = lock.smooth.map_or(1.0, |s| (s.2 + 1.0).min(n_max));
    lock.smooth = Some((smoothed, carrier_with_amb_m, n_now));
    // The path's own rate of change (a reflection's extra length changes as the antenna
    // moves) is in the Doppler too, and so is a spoofer's: it transmits signals whose
    // carrier, and so Doppler, moves with the position it drags the receiver to.
    let carrier_delay = tracked.carrier_error_m + spoof_m;
    let path_rate = match lock.last_carrier {
        Some((t0, c0)) if t > t0 => (carrier_delay - c0) / t.since(t0).as_secs_f64(),
        _ => 0.0,
    };
    lock.last_carrier = Some((t, carrier_delay));
    let range_rate = s.e.dot(&(s.vel_rx - view.vel_ecef)) + clock.1 - s.state.clock_rate_mps + path_rate;
    GnssObservation {
        constellation: s.key.0,
        prn: s.key.1,
        pseudorange_m,
        smoothed_pseudorange_m: smoothed,
        carrier_phase_cycles: carrier_m / LAMBDA_L1_M + lock.ambiguity_cycles,
        doppler_hz: -range_rate / LAMBDA_L1_M + nd * p.doppler_noise_hz,
        cn0_dbhz: cn0,
        lock_time_s: t.since(lock.since).as_secs_f64(),
        sat_pos_ecef_m: [s.broadcast.x, s.broadcast.y, s.broadcast.z],
        sat_vel_ecef_mps: [s.state.vel.x, s.state.vel.y, s.state.vel.z],
        sat_clock_bias_m: s.state.clock_m,
        elevation_deg: s.elev.to_degrees(),
        azimuth_deg: s.az_deg,
        iono_model_m: broadcast_iono * view.iono_scale,
        tropo_model_m: tropo * view.tropo_scale,
        path: tracked.kind,
    }
}
