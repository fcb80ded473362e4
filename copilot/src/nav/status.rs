//! The sensor status table (thesis 3.1): per wired sensor, whether it is connected,
//! initialising, healthy or excluded, why, and since when; the connection monitor (a
//! sensor silent for its timeout is disconnected, and re-admitted when it delivers again)
//! and the integrity monitor (a sensor whose measurements keep failing their innovation
//! gate is excluded for a while, then tested again).

use super::config::NavConfig;
use super::measure::Outcome;
use msgs::SimTime;
use msgs::nav::{NisTally, SensorHealth, SensorStatus};
use msgs::sensors::SensorId;
use std::collections::BTreeMap;

/// How many accepted measurements the mean NIS averages.
const NIS_WINDOW: usize = 50;

/// One sensor's row and its monitors' memory.
#[derive(Debug, Clone)]
struct Row {
    health: SensorHealth,
    reason: String,
    since: SimTime,
    messages: u64,
    last_message: Option<SimTime>,
    accepted: u64,
    rejected: u64,
    /// Since when every measurement has been refused.
    refused_since: Option<SimTime>,
    excluded_until: Option<SimTime>,
    /// NIS per degree of freedom of the last accepted measurements.
    nis: std::collections::VecDeque<f64>,
    run_nis: NisTally,
    rate_nis: Option<NisTally>,
    carrier_nis: Option<NisTally>,
}

/// The table.
#[derive(Debug, Clone, Default)]
pub struct StatusTable {
    rows: BTreeMap<SensorId, Row>,
    /// Changes since the last call of [`StatusTable::take_changes`], for the events.
    changes: Vec<(SimTime, String)>,
}

impl StatusTable {
    /// A table with the wired sensors, none heard yet.
    pub fn new(sensors: &[SensorId]) -> StatusTable {
        let rows = sensors
            .iter()
            .map(|s| {
                (
                    *s,
                    Row {
                        health: SensorHealth::Disconnected,
                        reason: "nothing received yet".into(),
                        since: SimTime::ZERO,
                        messages: 0,
                        last_message: None,
                        accepted: 0,
                        rejected: 0,
                        refused_since: None,
                        excluded_until: None,
                        nis: Default::default(),
                        run_nis: NisTally::default(),
                        rate_nis: None,
                        carrier_nis: None,
                    },
                )
            })
            .collect();
        StatusTable { rows, changes: Vec::new() }
    }

    fn set(&mut self, sensor: SensorId, health: SensorHealth, reason: &str, t: SimTime) {
        let Some(r) = self.rows.get_mut(&sensor) else { return };
        if r.health != health {
            self.changes.push((t, format!("nav: {sensor} {} ({reason})", name(health))));
            r.health = health;
            r.since = t;
        }
        r.reason = reason.to_string();
    }

    /// A message arrived from `sensor`, valid at `t`.
    pub fn heard(&mut self, sensor: SensorId, t: SimTime) {
        let Some(r) = self.rows.get_mut(&sensor) else { return };
        r.messages += 1;
        r.last_message = Some(r.last_message.map_or(t, |l| l.max(t)));
        if r.health == SensorHealth::Disconnected {
            self.set(sensor, SensorHealth::Initialising, "delivering", t);
        }
    }

    /// The sensor is in use (after its initialisation).
    pub fn in_use(&mut self, sensor: SensorId, t: SimTime) {
        if self.rows.get(&sensor).is_some_and(|r| r.health == SensorHealth::Initialising) {
            self.set(sensor, SensorHealth::Healthy, "in use", t);
        }
    }

    /// Whether measurements of `sensor` may be fused at `t` (not excluded, not
    /// disconnected); an exclusion that has run its time ends here.
    pub fn usable(&mut self, sensor: SensorId, t: SimTime) -> bool {
        let Some(r) = self.rows.get(&sensor) else { return false };
        match r.health {
            SensorHealth::Excluded if r.excluded_until.is_some_and(|u| t >= u) => {
                if let Some(r) = self.rows.get_mut(&sensor) {
                    r.refused_since = None;
                    r.excluded_until = None;
                }
                self.set(sensor, SensorHealth::Healthy, "re-admitted for testing", t);
                true
            }
            SensorHealth::Excluded | SensorHealth::Disconnected => false,
            _ => true,
        }
    }

    /// Excludes `sensor` at `t` for `why` until [`StatusTable::readmit`] (a monitor that
    /// keeps testing it decides: the spoofing monitor), not for a fixed time.
    pub fn exclude(&mut self, sensor: SensorId, why: &str, t: SimTime) {
        if let Some(r) = self.rows.get_mut(&sensor) {
            r.excluded_until = None;
            r.refused_since = None;
        }
        self.set(sensor, SensorHealth::Excluded, why, t);
    }

    /// A monitor's event at `t`, given out with the changes of state.
    pub fn event(&mut self, t: SimTime, text: String) {
        self.changes.push((t, text));
    }

    /// Re-admits a sensor that [`StatusTable::exclude`] excluded.
    pub fn readmit(&mut self, sensor: SensorId, why: &str, t: SimTime) {
        if self.rows.get(&sensor).is_some_and(|r| r.health == SensorHealth::Excluded) {
            self.set(sensor, SensorHealth::Healthy, why, t);
        }
    }

    /// What became of one of `sensor`'s measurements at `t`, the mean of `samples` of its
    /// samples (counted each).
    pub fn outcome(&mut self, sensor: SensorId, o: Outcome, samples: u32, t: SimTime, cfg: &NavConfig) {
        let Some(r) = self.rows.get_mut(&sensor) else { return };
        let samples = u64::from(samples.max(1));
        match o {
            Outcome::Fused { nis, dof } => {
                r.accepted += samples;
                r.refused_since = None;
                r.nis.push_back(nis / f64::from(dof.max(1)));
                r.run_nis.add(nis, dof);
                if r.nis.len() > NIS_WINDOW {
                    r.nis.pop_front();
                }
            }
            Outcome::Refused => {
                r.rejected += samples;
                let since = *r.refused_since.get_or_insert(t);
                let for_s = t.since(since).as_secs_f64();
                if for_s >= cfg.exclude_after_s && r.health != SensorHealth::Excluded {
                    r.excluded_until = Some(t + msgs::SimDuration::from_secs_f64(cfg.readmit_after_s));
                    let why = format!("every measurement out of its gate for {for_s:.1} s");
                    self.set(sensor, SensorHealth::Excluded, &why, t);
                }
            }
            Outcome::Taken => {
                r.accepted += samples;
                r.refused_since = None;
            }
            Outcome::Skipped => {}
        }
    }

    /// `n` parts of an accepted measurement were refused (a GNSS epoch's satellites):
    /// counted, without the exclusion's clock.
    pub fn parts_refused(&mut self, sensor: SensorId, n: u32) {
        if let Some(r) = self.rows.get_mut(&sensor) {
            r.rejected += u64::from(n);
        }
    }

    /// The NIS of range rates fused with an accepted measurement of `sensor` (a GNSS
    /// epoch's Doppler).
    pub fn rates_fused(&mut self, sensor: SensorId, nis: &[f64]) {
        if let Some(r) = self.rows.get_mut(&sensor) {
            let tally = r.rate_nis.get_or_insert_default();
            for n in nis {
                tally.add(*n, 1);
            }
        }
    }

    /// The NIS of carrier-phase combinations fused with an accepted measurement of
    /// `sensor` (a GNSS epoch's).
    pub fn carrier_fused(&mut self, sensor: SensorId, nis: &[f64]) {
        if let Some(r) = self.rows.get_mut(&sensor) {
            let tally = r.carrier_nis.get_or_insert_default();
            for n in nis {
                tally.add(*n, 1);
            }
        }
    }

    /// The connection monitor at `now`: sensors silent past their timeouts are
    /// disconnected.
    pub fn check_timeouts(&mut self, now: SimTime, cfg: &NavConfig) {
        let silent: Vec<(SensorId, f64)> = self
            .rows
            .iter()
            .filter(|(_, r)| r.health != SensorHealth::Disconnected)
            .filter_map(|(s, r)| {
                let timeout = timeout_s(*s, cfg)?;
                let age = now.since(r.last_message?).as_secs_f64();
                (age > timeout).then_some((*s, timeout))
            })
            .collect();
        for (s, timeout) in silent {
            self.set(s, SensorHealth::Disconnected, &format!("nothing for {timeout} s"), now);
        }
    }

    /// The sensor's health.
    pub fn health(&self, sensor: SensorId) -> Option<SensorHealth> {
        self.rows.get(&sensor).map(|r| r.health)
    }

    /// The rows, for publishing.
    pub fn rows(&self) -> Vec<SensorStatus> {
        self.rows
            .iter()
            .map(|(s, r)| SensorStatus {
                sensor: *s,
                health: r.health,
                reason: r.reason.clone(),
                since_s: r.since.as_secs_f64(),
                messages: r.messages,
                accepted: r.accepted,
                rejected: r.rejected,
                mean_nis: if r.nis.is_empty() { 0.0 } else { r.nis.iter().sum::<f64>() / r.nis.len() as f64 },
                run_nis: r.run_nis,
                rate_nis: r.rate_nis,
                carrier_nis: r.carrier_nis,
            })
            .collect()
    }

    /// The changes of state since the last call, as text events.
    pub fn take_changes(&mut self) -> Vec<(SimTime, String)> {
        std::mem::take(&mut self.changes)
    }
}

fn timeout_s(s: SensorId, cfg: &NavConfig) -> Option<f64> {
    let t = &cfg.timeouts_s;
    match s {
        SensorId::Imu => Some(t.imu),
        SensorId::Baro => Some(t.baro),
        SensorId::Mag => Some(t.mag),
        SensorId::Gnss => Some(t.gnss),
        SensorId::LaserDown => Some(t.laser_down),
        _ => None,
    }
}

/// A state's name in the events.
pub fn name(h: SensorHealth) -> &'static str {
    match h {
        SensorHealth::Disconnected => "disconnected",
        SensorHealth::Initialising => "initialising",
        SensorHealth::Healthy => "healthy",
        SensorHealth::Excluded => "excluded",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sensor goes disconnected -> initialising -> healthy -> excluded after its
    /// refusals -> healthy again after the re-admission time -> disconnected when silent.
    #[test]
    fn the_monitors_walk_a_sensor_through_its_states() {
        let cfg = NavConfig { exclude_after_s: 2.0, readmit_after_s: 5.0, ..Default::default() };
        let mut t = StatusTable::new(&[SensorId::Baro]);
        let at = |s: f64| SimTime::from_secs_f64(s);
        assert_eq!(t.health(SensorId::Baro), Some(SensorHealth::Disconnected));
        assert!(!t.usable(SensorId::Baro, at(0.0)));
        t.heard(SensorId::Baro, at(1.0));
        t.in_use(SensorId::Baro, at(1.0));
        assert_eq!(t.health(SensorId::Baro), Some(SensorHealth::Healthy));
        t.outcome(SensorId::Baro, Outcome::Fused { nis: 2.0, dof: 1 }, 1, at(1.0), &cfg);
        for k in 0..3 {
            t.outcome(SensorId::Baro, Outcome::Refused, 1, at(2.0 + k as f64), &cfg);
            assert_eq!(t.health(SensorId::Baro) == Some(SensorHealth::Excluded), k == 2, "after {k} s of refusals");
        }
        assert_eq!(t.health(SensorId::Baro), Some(SensorHealth::Excluded));
        assert!(!t.usable(SensorId::Baro, at(6.0)));
        assert!(t.usable(SensorId::Baro, at(9.0)));
        assert_eq!(t.health(SensorId::Baro), Some(SensorHealth::Healthy));
        t.heard(SensorId::Baro, at(9.0));
        t.check_timeouts(at(9.4), &cfg);
        assert_eq!(t.health(SensorId::Baro), Some(SensorHealth::Healthy));
        t.check_timeouts(at(9.6), &cfg);
        assert_eq!(t.health(SensorId::Baro), Some(SensorHealth::Disconnected));
        let rows = t.rows();
        assert_eq!((rows[0].accepted, rows[0].rejected, rows[0].mean_nis), (1, 3, 2.0));
        assert_eq!(t.take_changes().len(), 5);
    }
}
