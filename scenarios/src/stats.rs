//! What a run measured, for `summary.json`, the plots and the pass/fail checks. [`Stats`]
//! is one of the scheduler's sinks: it is handed every sensor delivery, camera frame,
//! autopilot status and truth sample, and keeps the numbers people look at afterwards.

use crate::cameras::CameraShot;
use msgs::SimTime;
use msgs::geo::{Lla, LocalFrame};
use msgs::sensors::{Delivery, SensorMessage, SignalPath};
use msgs::state::TruthState;
use nalgebra::Vector3;
use serde::Serialize;
use std::collections::BTreeMap;

/// A time series kept in bounded memory: every item until `cap` are held, then every other
/// one is dropped and only every second item pushed after is kept, and so on (the stride
/// doubles each time it fills). A run shorter than `cap` items keeps all of them; a long one
/// keeps between `cap / 2` and `cap`, evenly spread over the run. Reads as a slice.
#[derive(Debug, Clone)]
pub struct Trace<T> {
    items: Vec<T>,
    cap: usize,
    stride: u64,
    pushed: u64,
}

impl<T> Trace<T> {
    /// An empty trace of at most `cap` (>= 2) items.
    pub fn new(cap: usize) -> Trace<T> {
        Trace { items: Vec::new(), cap: cap.max(2), stride: 1, pushed: 0 }
    }
    /// Offers the next item of the series.
    pub fn push(&mut self, x: T) {
        if self.pushed.is_multiple_of(self.stride) {
            if self.items.len() == self.cap {
                let mut k = 0;
                self.items.retain(|_| {
                    k += 1;
                    k % 2 == 1
                });
                self.stride *= 2;
            }
            if self.pushed.is_multiple_of(self.stride) {
                self.items.push(x);
            }
        }
        self.pushed += 1;
    }
    /// Items offered so far (kept or not).
    pub fn pushed(&self) -> u64 {
        self.pushed
    }
    /// One item kept for every `stride()` offered.
    pub fn stride(&self) -> u64 {
        self.stride
    }
}

impl<T> std::ops::Deref for Trace<T> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        &self.items
    }
}

impl<'a, T> IntoIterator for &'a Trace<T> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.items.iter()
    }
}

impl<T: Serialize> Serialize for Trace<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.items.serialize(s)
    }
}

/// Trajectory samples kept for the plots and checks: 65,536 (5 MB; 22 minutes at the
/// default 50 Hz recording rate) before they are thinned (truth.tum is written at the full
/// rate as the run goes).
pub const MAX_SAMPLES: usize = 1 << 16;
/// GNSS epochs kept for the summary and plots (1.8 hours at 10 Hz) before they are thinned.
pub const MAX_GNSS_ROWS: usize = 1 << 16;
/// Sky-plot points kept.
pub const MAX_SKY_POINTS: usize = 1 << 16;
/// Text events kept; later ones are counted in `events_dropped`.
pub const MAX_EVENTS: usize = 10_000;

/// One trajectory sample (at the recording rate).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Sample {
    /// Time, s.
    pub t_s: f64,
    /// Position NED, m.
    pub p: [f64; 3],
    /// Attitude quaternion (x, y, z, w).
    pub q: [f64; 4],
    /// Ground speed, m/s.
    pub speed_mps: f64,
    /// Altitude above home, m.
    pub alt_m: f64,
}

/// Everything a run measured.
#[derive(Debug, Clone, Serialize)]
pub struct RunData {
    /// Scenario name.
    pub scenario: String,
    /// Seed used.
    pub seed: u64,
    /// Simulated seconds.
    pub sim_time_s: f64,
    /// Wall seconds.
    pub wall_time_s: f64,
    /// Wall seconds inside the copilot's own calls (its sensor inputs, its update): what
    /// `sartwin bench --nav` reports as the filter's share of the run. Never written to
    /// the outputs (the wall clock is not deterministic).
    #[serde(skip)]
    pub copilot_wall_s: f64,
    /// Home position (NED).
    pub home: [f64; 3],
    /// Waypoints (NED) and the closest the vehicle came to each, m.
    pub waypoints: Vec<([f64; 3], f64)>,
    /// Trajectory at the recording rate (thinned past [`MAX_SAMPLES`]).
    #[serde(skip)]
    pub samples: Trace<Sample>,
    /// Collisions with anything but the ground.
    pub collisions: u32,
    /// Touched water.
    pub ditched: bool,
    /// Flew (armed and left the ground).
    pub flew: bool,
    /// Landed and disarmed after flying, at this time (s).
    pub finished_at_s: Option<f64>,
    /// Final position (NED).
    pub final_p: [f64; 3],
    /// Final tilt (the body's down axis from the vertical), degrees: 180 is upside down.
    pub final_tilt_deg: f64,
    /// Failsafes seen (in order, unique).
    pub failsafes: Vec<flight::Failsafe>,
    /// Final autopilot mode.
    pub final_mode: String,
    /// Copilot final state.
    pub copilot_state: String,
    /// What each sensor wired to the copilot delivered to it.
    pub copilot_inputs: copilot::SensorInputs,
    /// Mission items the copilot saw reached.
    pub items_reached: Vec<u16>,
    /// Text events (autopilot STATUSTEXT, copilot changes), with times.
    pub events: Vec<(f64, String)>,
    /// Events past [`MAX_EVENTS`], not kept.
    pub events_dropped: u64,
    /// MCAP messages written.
    pub mcap_messages: u64,
    /// Battery used, mAh.
    pub battery_used_mah: f64,
    /// Frames over the companion link (to autopilot, to copilot).
    pub companion_frames: (u64, u64),
    /// What the GCS link took and refused, in runs with a ground station.
    pub gcs: Option<GcsCounts>,
    /// Stopped early by the user.
    pub interrupted: bool,
    /// Samples delivered per sensor (name -> count).
    pub sensor_samples: BTreeMap<String, u64>,
    /// Samples lost to faults per sensor (unplugged, dropped).
    pub sensor_dropouts: BTreeMap<String, u64>,
    /// GNSS epochs: (time s, satellites above the mask, tracked, direct, fix error m if any).
    pub gnss: Trace<GnssRow>,
    /// Tracked satellites every 2 s for the sky plot: (time s, PRN, azimuth deg, elevation
    /// deg, line of sight).
    #[serde(skip)]
    pub gnss_sky: Trace<(f64, u8, f64, f64, bool)>,
    /// The copilot's navigation against the truth, when its filter ran.
    pub nav: Option<crate::navstats::NavSummary>,
    /// The copilot's victim search against the truth (with `[copilot.thermal]`).
    pub search: Option<crate::victims::SearchSummary>,
    /// The copilot's aerial map (with `[copilot.mapping]`).
    pub map: Option<crate::map::MapSummary>,
    /// The copilot's thermal map (with `[copilot.thermal_map]`).
    pub thermal_map: Option<crate::map::MapSummary>,
    /// Its error series (for nav_errors.png; not in summary.json).
    #[serde(skip)]
    pub nav_rows: Vec<crate::navstats::NavRow>,
    /// Thermal and mapping camera statistics, when they were on.
    pub cameras: Option<ThermalStats>,
}

/// What the autopilot's GCS link took and refused over a run (`summary.json` `gcs`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct GcsCounts {
    /// Frames accepted and acted on.
    pub frames_accepted: u64,
    /// Frames sent to the ground station.
    pub frames_sent: u64,
    /// Candidate frames dropped for a bad CRC.
    pub refused_crc: u64,
    /// Candidate frames with a message id outside the dialect.
    pub refused_unknown_id: u64,
    /// Frames refused by the signature checks (unsigned, wrong key, replayed, stale).
    pub refused_signature: u64,
    /// Frames whose payload did not decode.
    pub refused_undecodable: u64,
    /// Requests refused for their values (NaN, infinite, out of range).
    pub refused_values: u64,
    /// Datagrams over the per-loop limit, dropped (in-process ground stations only; a
    /// socket's wait in the kernel).
    pub datagrams_dropped: u64,
    /// Accepted frames left out of the recording by its per-link budget.
    pub unrecorded_frames: u64,
}

/// One GNSS epoch as the summary and plots need it.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct GnssRow {
    /// Time, s.
    pub t_s: f64,
    /// Satellites above the elevation mask.
    pub above_mask: u8,
    /// Satellites tracked (direct or reflected).
    pub tracked: u8,
    /// Satellites in line of sight.
    pub direct: u8,
    /// Horizontal and vertical fix error against truth, m, when there is a fix.
    pub fix_error_m: Option<(f64, f64)>,
    /// HDOP of the fix.
    pub hdop: Option<f64>,
    /// How the fix was computed.
    pub mode: Option<msgs::sensors::FixMode>,
}

/// GNSS statistics over a run.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct GnssStats {
    /// Epochs.
    pub epochs: usize,
    /// Fraction of epochs with a fix.
    pub fix_fraction: f64,
    /// Mean horizontal error of the fixes, m.
    pub horizontal_mean_m: f64,
    /// 95th percentile of the horizontal error, m.
    pub horizontal_p95_m: f64,
    /// Largest horizontal error, m.
    pub horizontal_max_m: f64,
    /// Mean vertical error, m.
    pub vertical_mean_m: f64,
    /// Fewest and most satellites tracked.
    pub tracked_min_max: (u8, u8),
    /// Per fix mode (standalone, DGPS, RTK fixed) that occurred: its share of the epochs
    /// and its fixes' mean horizontal and vertical errors.
    pub by_mode: Vec<ModeStats>,
}

/// One fix mode's share of a run's GNSS epochs (see [`GnssStats::by_mode`]).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct ModeStats {
    /// The mode.
    pub mode: msgs::sensors::FixMode,
    /// Fraction of all epochs with a fix of this mode.
    pub fraction: f64,
    /// Mean horizontal error of those fixes, m.
    pub horizontal_mean_m: f64,
    /// Mean vertical error of those fixes, m.
    pub vertical_mean_m: f64,
}

impl RunData {
    /// GNSS statistics, when the run had a receiver.
    pub fn gnss_stats(&self) -> Option<GnssStats> {
        if self.gnss.is_empty() {
            return None;
        }
        let mut h: Vec<f64> = self.gnss.iter().filter_map(|g| g.fix_error_m.map(|e| e.0)).collect();
        let v: Vec<f64> = self.gnss.iter().filter_map(|g| g.fix_error_m.map(|e| e.1)).collect();
        h.sort_by(|a, b| a.total_cmp(b));
        let mean = |x: &[f64]| if x.is_empty() { f64::NAN } else { x.iter().sum::<f64>() / x.len() as f64 };
        use msgs::sensors::FixMode;
        let by_mode = [FixMode::Standalone, FixMode::Dgps, FixMode::RtkFixed]
            .into_iter()
            .filter_map(|mode| {
                let errs: Vec<(f64, f64)> =
                    self.gnss.iter().filter(|g| g.mode == Some(mode)).filter_map(|g| g.fix_error_m).collect();
                (!errs.is_empty()).then(|| ModeStats {
                    mode,
                    fraction: errs.len() as f64 / self.gnss.len() as f64,
                    horizontal_mean_m: mean(&errs.iter().map(|e| e.0).collect::<Vec<_>>()),
                    vertical_mean_m: mean(&errs.iter().map(|e| e.1).collect::<Vec<_>>()),
                })
            })
            .collect();
        Some(GnssStats {
            epochs: self.gnss.len(),
            fix_fraction: h.len() as f64 / self.gnss.len() as f64,
            horizontal_mean_m: mean(&h),
            horizontal_p95_m: h
                .get(((h.len() as f64 * 0.95) as usize).min(h.len().saturating_sub(1)))
                .copied()
                .unwrap_or(f64::NAN),
            horizontal_max_m: h.last().copied().unwrap_or(f64::NAN),
            vertical_mean_m: mean(&v),
            tracked_min_max: (
                self.gnss.iter().map(|g| g.tracked).min().unwrap_or(0),
                self.gnss.iter().map(|g| g.tracked).max().unwrap_or(0),
            ),
            by_mode,
        })
    }
}

/// Per-run thermal and mapping camera statistics for the summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ThermalStats {
    /// Frames rendered.
    pub frames: u64,
    /// Frames recorded.
    pub recorded: u64,
    /// Flat-field corrections.
    pub ffc: u32,
    /// Frames frozen by an FFC.
    pub frozen_frames: u64,
    /// Frames in which at least one victim was visible.
    pub frames_with_victims: u64,
    /// Victims (by instance) seen in at least one frame.
    pub victims_seen: u32,
    /// Victims in the scene.
    pub victims: u32,
    /// Mapping images taken.
    pub mapping_images: u64,
    /// Renderer.
    pub device: String,
}

/// The statistics sink: [`RunData`] as it fills up during a run.
pub struct Stats {
    /// What has been measured so far.
    pub data: RunData,
    /// The GNSS antenna in the body frame (fix errors are measured at the antenna).
    gnss_antenna_m: Vector3<f64>,
    /// Thermal actors already seen, by instance index.
    seen: Vec<bool>,
}

impl Stats {
    /// An empty record of a run of `scenario` with `seed`, starting at `home`, flying to
    /// `waypoints`; `cameras` when the run has cameras (their scene's victims and the
    /// renderer's name).
    pub fn new(
        scenario: &str,
        seed: u64,
        home: Vector3<f64>,
        waypoints: &[Vector3<f64>],
        gnss_antenna_m: [f64; 3],
        cameras: Option<(u32, usize, String)>,
    ) -> Stats {
        let p = [home.x, home.y, home.z];
        let (seen, cameras) = match cameras {
            Some((victims, actors, device)) => {
                (vec![false; actors], Some(ThermalStats { victims, device, ..Default::default() }))
            }
            None => (Vec::new(), None),
        };
        let data = RunData {
            scenario: scenario.to_string(),
            seed,
            sim_time_s: 0.0,
            wall_time_s: 0.0,
            copilot_wall_s: 0.0,
            home: p,
            waypoints: waypoints.iter().map(|w| ([w.x, w.y, w.z], f64::INFINITY)).collect(),
            samples: Trace::new(MAX_SAMPLES),
            collisions: 0,
            ditched: false,
            flew: false,
            finished_at_s: None,
            final_p: p,
            final_tilt_deg: 0.0,
            failsafes: Vec::new(),
            final_mode: String::new(),
            copilot_state: String::new(),
            copilot_inputs: Default::default(),
            items_reached: Vec::new(),
            events: Vec::new(),
            events_dropped: 0,
            mcap_messages: 0,
            battery_used_mah: 0.0,
            companion_frames: (0, 0),
            gcs: None,
            interrupted: false,
            sensor_samples: Default::default(),
            sensor_dropouts: Default::default(),
            gnss: Trace::new(MAX_GNSS_ROWS),
            gnss_sky: Trace::new(MAX_SKY_POINTS),
            nav: None,
            search: None,
            map: None,
            thermal_map: None,
            nav_rows: Vec::new(),
            cameras,
        };
        Stats { data, gnss_antenna_m: Vector3::from(gnss_antenna_m), seen }
    }

    /// A text event at `t` (autopilot STATUSTEXT, copilot changes, scenario events).
    pub fn event(&mut self, t: SimTime, text: &str) {
        if self.data.events.len() >= MAX_EVENTS {
            self.data.events_dropped += 1;
            return;
        }
        self.data.events.push((t.as_secs_f64(), text.to_string()));
    }

    /// A sensor delivery; `truth` is the vehicle's at delivery (GNSS fix errors are
    /// measured against it, at the antenna).
    pub fn delivery(&mut self, d: &Delivery, truth: &TruthState, frame: &LocalFrame) {
        *self.data.sensor_samples.entry(d.sensor.name().to_string()).or_default() += 1;
        let SensorMessage::Gnss(ep) = &d.message else { return };
        let antenna = truth.p_in_ned + truth.ned_from_body * self.gnss_antenna_m;
        let err = ep.fix.map(|f| {
            let p = frame.ned_from_lla(&Lla::from_deg(f.lat_deg, f.lon_deg, f.alt_m));
            ((p - antenna).xy().norm(), (p.z - antenna.z).abs())
        });
        let data = &mut self.data;
        if data.gnss.pushed().is_multiple_of(10) {
            for o in &ep.observations {
                data.gnss_sky.push((
                    ep.time.as_secs_f64(),
                    o.prn,
                    o.azimuth_deg,
                    o.elevation_deg,
                    o.path == SignalPath::Direct,
                ));
            }
        }
        data.gnss.push(GnssRow {
            t_s: ep.time.as_secs_f64(),
            above_mask: ep.satellites_above_mask,
            tracked: ep.observations.len() as u8,
            direct: ep.observations.iter().filter(|o| o.path == SignalPath::Direct).count() as u8,
            fix_error_m: err,
            hdop: ep.fix.map(|f| f.hdop),
            mode: ep.fix.map(|f| f.mode),
        });
    }

    /// Messages lost to faults so far, per sensor (only those that lost any).
    pub fn dropouts(&mut self, lost: impl Iterator<Item = (msgs::sensors::SensorId, u64)>) {
        for (sensor, n) in lost.filter(|l| l.1 > 0) {
            self.data.sensor_dropouts.insert(sensor.name().to_string(), n);
        }
    }

    /// A camera frame.
    pub fn camera(&mut self, shot: &CameraShot) {
        let Some(c) = self.data.cameras.as_mut() else { return };
        match shot {
            CameraShot::Thermal { shot, ffc_count, .. } => {
                c.frames += 1;
                c.frozen_frames += shot.frame.ffc_in_progress as u64;
                c.ffc = *ffc_count;
                let mut any = false;
                for (i, o) in shot.truth.iter().enumerate() {
                    if o.visible && o.class == sensors_sim::thermal::ObjectClass::Person {
                        any = true;
                        if let Some(seen) = self.seen.get_mut(i).filter(|s| !**s) {
                            *seen = true;
                            c.victims_seen += 1;
                        }
                    }
                }
                c.frames_with_victims += any as u64;
                *self.data.sensor_samples.entry("thermal".into()).or_default() += 1;
            }
            CameraShot::Mapping { .. } => {
                c.mapping_images += 1;
                *self.data.sensor_samples.entry("mapping".into()).or_default() += 1;
            }
        }
    }

    /// The autopilot's status after its update at `t`, and the truth then: failsafes seen,
    /// whether it flew and finished, the closest approach to each waypoint.
    pub fn autopilot(
        &mut self,
        t: SimTime,
        st: &flight::AutopilotStatus,
        truth: &TruthState,
        waypoints: &[Vector3<f64>],
    ) {
        let data = &mut self.data;
        for f in &st.failsafes {
            if !data.failsafes.contains(f) {
                data.failsafes.push(*f);
            }
        }
        if st.armed && !st.landed {
            data.flew = true;
        }
        if data.flew && !st.armed && data.finished_at_s.is_none() {
            data.finished_at_s = Some(t.as_secs_f64());
        }
        if st.armed {
            data.finished_at_s = None;
        }
        for (i, w) in waypoints.iter().enumerate() {
            let d = (truth.p_in_ned - w).norm();
            if d < data.waypoints[i].1 {
                data.waypoints[i].1 = d;
            }
        }
    }

    /// A trajectory sample at the recording rate; `home_down_m` is home's NED z.
    pub fn sample(&mut self, t: SimTime, truth: &TruthState, home_down_m: f64) -> Sample {
        let q = truth.ned_from_body.quaternion();
        let s = Sample {
            t_s: t.as_secs_f64(),
            p: [truth.p_in_ned.x, truth.p_in_ned.y, truth.p_in_ned.z],
            q: [q.i, q.j, q.k, q.w],
            speed_mps: truth.v_in_ned.xy().norm(),
            alt_m: home_down_m - truth.p_in_ned.z,
        };
        self.data.samples.push(s);
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trace_keeps_everything_up_to_its_cap_then_an_even_thinning() {
        let mut t = Trace::new(8);
        (0..8).for_each(|i| t.push(i));
        assert_eq!(&*t, &[0, 1, 2, 3, 4, 5, 6, 7]);
        (8..100).for_each(|i| t.push(i));
        assert_eq!(t.stride(), 16);
        assert_eq!(&*t, &[0, 16, 32, 48, 64, 80, 96]);
        assert_eq!(t.pushed(), 100);
    }
}
