//! GNSS: the real GPS sky (a YUMA almanac) and Galileo's reference constellation, signals
//! traced through the world (direct, diffracted over roof edges, reflected off facades and
//! the ground), a receiver's tracking loops, raw observables as a real receiver reports
//! them, and its fixes (standalone, DGPS, RTK).
//!
//! **Sky** ([`almanac`]): the satellites' orbits and clocks by the IS-GPS-200 almanac
//! equations. With `galileo = true` Galileo joins: E1 shares L1's carrier frequency; the
//! receiver takes Galileo system time as GPS time corrected by the broadcast GGTO, so one
//! receiver clock serves both (no inter-system bias is modelled) and a combined fix needs
//! 4 satellites.
//!
//! **Observables.** For each satellite the signal's transmit time is solved from the
//! reception time (the transit, ~70 ms), the satellite's position is taken there and turned
//! by the Earth's rotation during the transit (Sagnac). The pseudorange is what a receiver
//! measures: geometric range + receiver clock bias - satellite clock offset + ionosphere +
//! troposphere + the tracking loops' multipath error (or a reflection's whole extra path),
//! plus noise; each observation carries the broadcast satellite position at transmission (in
//! the ECEF frame of the transmit time, with a constant per-satellite ephemeris error), the
//! broadcast clock offset to add (`sat_clock_bias_m`) and the broadcast ionosphere and
//! troposphere models to subtract (off by a per-run fraction, and the true ionosphere has
//! a horizontal gradient the model lacks, `iono_gradient_per_1000km`). So standard tools work on
//! the recorded observables with their defaults: gnss-lib-py's WLS, given
//! `pr + sat_clock_bias_m - iono_model_m - tropo_model_m` and the positions, rotates them
//! for the transit itself and agrees with the receiver's fix (`tests/py/test_gnss_wls.py`).
//!
//! **Signals through the world** ([`paths`], [`signal`]): per epoch and satellite above the
//! mask, the paths that arrive (direct when the ray to the satellite is clear, a knife-edge
//! diffraction over the roof edge that blocks it, specular reflections off up to two
//! facades anywhere in range, the ground's reflection), a diffuse Rician component, and the
//! early-late code loop and phase loop that track their sum: direct signals near walls get
//! metres of multipath error and C/N0 fading, blocked ones arrive (NLOS) with the whole extra
//! length of the strongest reflection, tens of metres off a far facade. C/N0 is the
//! open-sky value at the elevation (`cn0_horizon_dbhz` to `cn0_zenith_dbhz`) plus the
//! composite's gain, less jamming, with 0.5 dB of estimation noise; under
//! `tracking_threshold_dbhz` the satellite is lost. Pseudorange noise follows the DLL
//! thermal-noise formula (about 1.2 m at 45 dB-Hz, 3.7 m at 35, 6.9 m at 30 with a 1-chip
//! spacing); carrier phase has mm noise, an integer ambiguity drawn at each (re)lock, and
//! slips when lock is lost, C/N0 falls below the threshold or the loops jump to another
//! path. The Doppler is the antenna's range rate (the body's velocity and its lever arm's
//! turn) with the path's own rate. The receiver clock has a bias and a random-walk drift.
//! The fix uses carrier-smoothed pseudoranges (a Hatch filter over `carrier_smoothing_s`,
//! restarted at every new lock), as receivers do.
//!
//! **Differential receiver** (`[sensors.gnss.rtk]`, what survey-grade MAV payloads carry):
//! a base station at a surveyed point of the local frame tracks the same satellites under an
//! open sky from its mast (its own clock, noise, fading, integer ambiguities and locks; the
//! same atmosphere and broadcast ephemerides, so over the scenario's short baselines those
//! errors cancel in the differences: the model has no spatial decorrelation of them, which
//! is why the base must be within 20 km). Each epoch carries the base's observations (the
//! correction stream) and the rover's fix is, in order of preference:
//! - **RTK fixed**: single differences of carrier phase (rover minus base, the differenced
//!   clock solved for, which equals double differencing) with the integer ambiguities
//!   resolved, on at least `min_satellites` satellites, after a residual check that drops
//!   satellites whose residual exceeds `residual_gate_sigma` (a reflected signal's extra
//!   path, a slip) one at a time. When the ambiguities are resolved, and whether rightly,
//!   is modelled ([`rtk`]): a time to fix that varies, and rarely a wrong fix that the
//!   receiver flags later. The carrier's multipath and diffuse errors (millimetres to a
//!   centimetre per satellite) give the fixed solution its 1-2 cm.
//! - **DGPS**: single differences of the carrier-smoothed code (decimetres).
//! - **standalone** when fewer than four satellites are common to both receivers.

pub mod almanac;
mod constellation;
mod fixes;
mod params;
pub mod paths;
mod receiver;
mod rtk;
pub mod signal;

pub use almanac::{Almanac, Orbit, galileo_reference};
pub use constellation::*;
pub use fixes::*;
pub use params::*;
pub use paths::knife_edge_loss_db;

use msgs::geo::{LocalFrame, ecef_from_lla, ned_from_ecef_rotation};
use msgs::sensors::{BaseObservations, GnssEpoch};
use msgs::state::TruthState;
use msgs::{SimDuration, SimTime};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use receiver::{Station, View};

/// The base station of a differential receiver.
pub(crate) struct Base {
    pub(crate) p: RtkParams,
    pub(crate) station: Station,
    pub(crate) resolver: rtk::Resolver,
}

/// The receiver.
pub struct Gnss {
    pub(crate) p: GnssParams,
    pub(crate) period: SimDuration,
    pub(crate) next: SimTime,
    pub(crate) rover: Station,
    pub(crate) iono_scale: f64,
    pub(crate) iono_gradient_per_m: (f64, f64),
    pub(crate) tropo_scale: f64,
    /// The satellites tracked for (GPS from the almanac, then Galileo), each with its
    /// constant broadcast ephemeris error; the GPS weeks resolved at the first epoch.
    pub(crate) sky: Vec<(Orbit, Vector3<f64>)>,
    pub(crate) sky_epoch_gps_s: Option<f64>,
    pub(crate) tracer: Option<paths::Tracer>,
    pub(crate) last_fix: Option<Vector3<f64>>,
    pub(crate) jamming_db: f64,
    pub(crate) spoof_offset_ned_m: Vector3<f64>,
    pub(crate) base: Option<Base>,
}

impl Gnss {
    /// A receiver with its own RNG stream.
    pub fn new(p: GnssParams, seed: u64) -> Gnss {
        let mut rover = Station::new(ChaCha8Rng::seed_from_u64(seed), p.clock_bias_sigma_m);
        let rng = &mut rover.rng;
        let n = |rng: &mut ChaCha8Rng| -> f64 { StandardNormal.sample(rng) };
        let iono_scale = 1.0 + n(rng) * p.iono_model_error_frac;
        let tropo_scale = 1.0 + n(rng) * p.tropo_model_error_frac;
        let g = p.iono_gradient_per_1000km / 1e6;
        let iono_gradient_per_m = (n(rng) * g, n(rng) * g);
        // The embedded almanac's orbits (weeks resolved later, at the scenario's epoch).
        let mut orbits = Almanac::embedded_gps().orbits(0.0);
        if p.galileo {
            orbits.extend(galileo_reference());
        }
        let sky = orbits.into_iter().map(|o| (o, crate::gauss3(rng, p.ephemeris_error_sigma_m))).collect();
        let period = SimDuration::from_rate_hz(p.rate_hz);
        // The base's own streams (derived from this one's seed, so that a standalone
        // receiver's draws are the same with and without it).
        let base = p.rtk.clone().map(|rtk| Base {
            p: rtk,
            station: Station::new(
                ChaCha8Rng::seed_from_u64(msgs::seed::stream_seed(seed, "base")),
                p.clock_bias_sigma_m,
            ),
            resolver: rtk::Resolver::new(msgs::seed::stream_seed(seed, "rtk")),
        });
        Gnss {
            p,
            period,
            next: SimTime::ZERO,
            rover,
            iono_scale,
            iono_gradient_per_m,
            tropo_scale,
            sky,
            sky_epoch_gps_s: None,
            tracer: None,
            last_fix: None,
            jamming_db: 0.0,
            spoof_offset_ned_m: Vector3::zeros(),
            base,
        }
    }

    /// True when an epoch is due.
    pub fn due(&self, t: SimTime) -> bool {
        t >= self.next
    }

    /// Interference for the next epoch: C/N0 lost to jamming (dB) and a spoofer's position
    /// offset (NED, m) that every pseudorange and carrier phase is made consistent with.
    pub fn set_interference(&mut self, jamming_db: f64, spoof_offset_ned_m: Vector3<f64>) {
        self.jamming_db = jamming_db.max(0.0);
        self.spoof_offset_ned_m = spoof_offset_ned_m;
    }

    /// Parameters.
    pub fn params(&self) -> &GnssParams {
        &self.p
    }

    /// The GPS weeks resolved at the scenario's epoch (once: the sky does not change).
    fn resolve_sky(&mut self, epoch_gps_s: f64) {
        if self.sky_epoch_gps_s.is_some() {
            return;
        }
        self.sky_epoch_gps_s = Some(epoch_gps_s);
        let gps = Almanac::embedded_gps().orbits(epoch_gps_s);
        for ((orbit, _), resolved) in self.sky.iter_mut().zip(gps) {
            *orbit = resolved;
        }
    }

    /// One epoch at `t` (`utc_start_unix_s` is the UTC of sim time zero).
    pub fn epoch(
        &mut self,
        t: SimTime,
        utc_start_unix_s: f64,
        truth: &TruthState,
        world: &sim::World,
        frame: &LocalFrame,
    ) -> GnssEpoch {
        self.next += self.period;
        let dt = self.period.as_secs_f64();
        let walk = self.p.clock_drift_random_walk_mps_sqrt_s;
        self.rover.advance_clock(walk, dt);
        let clock_ref_gps_s = gps_from_unix_s(utc_start_unix_s);
        self.resolve_sky(clock_ref_gps_s);
        let gps_s = gps_from_unix_s(utc_start_unix_s + t.as_secs_f64());
        let tracer = self.tracer.get_or_insert_with(|| paths::Tracer::new(world));
        let caster = world.ray_caster();
        let lever = Vector3::from(self.p.antenna_position_m);
        let antenna_ned = truth.p_in_ned + truth.ned_from_body * lever;
        // The antenna's velocity: the body's and the lever arm's turn (0.1 m/s for 0.2 m at
        // 0.5 rad/s, a turn's roll rate), what its Doppler measures.
        let antenna_v_ned = truth.v_in_ned + truth.ned_from_body * truth.omega_in_body_rad_s.cross(&lever);
        let rx_lla = frame.lla_from_ned(&antenna_ned);
        let origin = frame.origin();
        let ned_from_ecef_world = ned_from_ecef_rotation(origin.lat_rad, origin.lon_rad);
        let view = View {
            t,
            dt_s: dt,
            gps_s,
            clock_ref_gps_s,
            antenna_ned,
            antenna_ecef: ecef_from_lla(&rx_lla),
            ned_from_ecef_rx: ned_from_ecef_rotation(rx_lla.lat_rad, rx_lla.lon_rad),
            ned_from_ecef_world,
            vel_ecef: ned_from_ecef_world.transpose() * antenna_v_ned,
            height_m: caster.cast_m(&antenna_ned, &Vector3::z(), 1_000.0),
            tracer: Some(tracer),
            caster: &caster,
            jamming_db: self.jamming_db,
            spoof_offset_ned_m: self.spoof_offset_ned_m,
            iono_scale: self.iono_scale,
            iono_gradient_per_m: self.iono_gradient_per_m,
            tropo_scale: self.tropo_scale,
        };
        // The base first (its own streams), then the rover.
        let mut base = self.base.as_mut().map(|b| {
            b.station.advance_clock(walk, dt);
            let site_ned = Vector3::from(b.p.base_ned_m);
            let lla = frame.lla_from_ned(&site_ned);
            let site = ecef_from_lla(&lla);
            let base_view = View {
                antenna_ned: site_ned,
                antenna_ecef: site,
                ned_from_ecef_rx: ned_from_ecef_rotation(lla.lat_rad, lla.lon_rad),
                vel_ecef: Vector3::zeros(),
                height_m: caster.cast_m(&site_ned, &Vector3::z(), 1_000.0),
                tracer: None,
                jamming_db: 0.0,
                spoof_offset_ned_m: Vector3::zeros(),
                ..view
            };
            let (observations, _) = b.station.observe_sky(&self.p, &self.sky, &base_view);
            (b, BaseObservations { antenna_ecef_m: [site.x, site.y, site.z], observations })
        });
        let (observations, above) = self.rover.observe_sky(&self.p, &self.sky, &view);
        let guess = self.last_fix.unwrap_or(ecef_from_lla(&origin));
        let fix = match &mut base {
            Some((b, base_obs)) => {
                let common: Vec<rtk::Common> = observations
                    .iter()
                    .filter_map(|o| {
                        let key = (o.constellation, o.prn);
                        let (lr, lb) = (self.rover.locks.get(&key)?, b.station.locks.get(&key)?);
                        Some(rtk::Common {
                            key,
                            path: o.path,
                            lock_s: t.since(lr.since).as_secs_f64().min(t.since(lb.since).as_secs_f64()),
                            los: (Vector3::from(o.sat_pos_ecef_m) - view.antenna_ecef).normalize(),
                            integers: lr.ambiguity_cycles - lb.ambiguity_cycles,
                        })
                    })
                    .collect();
                let (resolved, wrong) = b.resolver.resolve(t, &b.p, &common);
                differential_fix(&observations, base_obs, &resolved, &self.p, &b.p, guess)
                    .map(|mut f| {
                        f.wrong_fix = wrong && f.mode == msgs::sensors::FixMode::RtkFixed;
                        f
                    })
                    .or_else(|| wls_fix(&observations, &self.p, guess))
            }
            None => wls_fix(&observations, &self.p, guess),
        };
        self.last_fix = fix.as_ref().map(|f| ecef_from_lla(&msgs::geo::Lla::from_deg(f.lat_deg, f.lon_deg, f.alt_m)));
        GnssEpoch {
            time: t,
            gps_time_s: gps_s,
            satellites_above_mask: above,
            observations,
            fix,
            base: base.map(|(_, o)| o),
        }
    }
}

impl GnssParams {
    /// Open-sky C/N0 at an elevation, dB-Hz.
    pub(crate) fn open_sky_cn0_dbhz(&self, elev_rad: f64) -> f64 {
        self.cn0_horizon_dbhz + (self.cn0_zenith_dbhz - self.cn0_horizon_dbhz) * elev_rad.sin()
    }
}

#[cfg(test)]
mod tests;
