//! The GNSS spoofing monitor (thesis 3.2's integrity check, turned on interference; the
//! navigation issue's section 5), tightly coupled only: it needs the raw observables.
//!
//! What a spoofer shows: it transmits signals consistent with a receiver somewhere else,
//! so every pseudorange and every Doppler moves together, as if the antenna had moved
//! (`sensors_sim`'s `spoofing` fault does exactly that). A reflection or a satellite's
//! fault moves one satellite; the per-satellite gates deal with those. Before each epoch is
//! fused, [`super::measure::consistency`] fits one position offset to its pseudoranges and
//! one velocity offset to its range rates, against the INS, with their chi-squares.
//!
//! What tells a spoofer from an INS fault: its suddenness. A spoofer that starts dragging
//! the fix at some speed (a ramp) makes the satellites' velocity offset jump from nothing
//! to that speed between two epochs; one that moves the fix at once makes the position
//! offset jump. The INS cannot do that: an IMU bias step grows a velocity error at most at
//! the step's acceleration (0.06 m/s an epoch for 0.3 m/s^2), and the filter, accepting
//! most range rates meanwhile, follows it. So the monitor fires when, in one epoch, the
//! satellites agree with each other ([`super::measure::Agreement::agree`]) on an offset
//! whose chi-square exceeds its threshold ([`NavConfig::spoofing_velocity_jump_chi2`],
//! [`NavConfig::spoofing_position_jump_chi2`]) while at the epoch before they agreed with
//! the INS (inside [`NavConfig::gate_chi2_3dof`]), with the same satellites, the velocity
//! offset having moved by at least [`NavConfig::spoofing_velocity_jump_min_mps`] since
//! (more than an IMU fault moves it in an epoch; significance alone is not enough where the
//! Doppler is precise: at 2.5 cm/s an IMU step's first 0.1 m/s is a chi-square of 60), and
//! the jump holds for [`NavConfig::spoofing_confirm_epochs`] (not fused meanwhile). GNSS is then excluded
//! (the status table says why) and the epochs are still tested: once both offsets have been
//! inside the 3-dof gate for [`NavConfig::spoofing_clear_s`], the receiver is re-admitted
//! (and for as long again no jump is taken from the filter's own correction).
//!
//! The same fit gives the other half of the INS-or-GNSS decision: satellites that agree
//! with each other on a horizontal velocity offset from the INS, epoch after epoch, with
//! no jump, for [`NavConfig::ins_drift_s`], while the barometer and the magnetometer agree
//! with the INS, mean the INS has drifted (a roll or pitch gyro step, a horizontal
//! accelerometer step: what GNSS alone sees); its attitude and accelerometer biases
//! are reopened ([`Verdict::InsDrift`]). A vertical or heading fault, which the barometer or
//! the magnetometer sees too, is left to the IMU-fault monitor.
//!
//! Limits (measured in `open_sky`, seed 1, spoofers from 40 s for 30 s, the Doppler at
//! 2.5 cm/s):
//! - A spoofer that starts slowly is not told from an INS fault. Ramps of 0.33 m/s and
//!   faster (10 m over 30 s; 15, 30 and 60 m too) are detected three epochs after they
//!   start, the largest error after 40 s 5.2-5.6 m (the INS's drift over the exclusion,
//!   the receiver's own 2-3 m bias included). A 0.27 m/s ramp (8 m) moves the offset less
//!   than [`NavConfig::spoofing_velocity_jump_min_mps`] and is taken for the INS drifting
//!   (reopened onto it): 5.6 m, as without the monitor; a 0.2 m/s ramp, 3.7 m. (With the
//!   Doppler at 10 cm/s a 0.5 m/s ramp was missed, the filter following it, and its end,
//!   a 16 m jump, excluded the true signals: 37 m, against 13 m without the monitor.)
//! - While GNSS is excluded the INS drifts. A spoofer that holds its offset past the
//!   longest exclusion is accepted with it (the position reopened onto it), and its end is
//!   then excluded in turn. Without another absolute reference (a map, the lasers)
//!   nothing onboard can tell which of the two is right.

use super::config::NavConfig;
use super::measure::Consistency;
use msgs::SimTime;
use nalgebra::Vector3;

/// The satellites of an epoch's fit, sorted.
type Satellites = Vec<(msgs::sensors::Constellation, u8)>;

/// The monitor's memory.
#[derive(Debug, Clone, Default)]
pub struct SpoofWatch {
    /// The last tested epoch's chi-squares (position, velocity), its velocity offset and
    /// its satellites.
    last: Option<([f64; 2], Vector3<f64>, Satellites)>,
    /// A jump seen and not yet confirmed: since when, which offset (0 position, 1
    /// velocity), over how many epochs, and the velocity offset of the epoch before it.
    candidate: Option<(SimTime, usize, u32, Vector3<f64>)>,
    /// Since when the signals are taken for a spoofer's.
    suspected_since: Option<SimTime>,
    /// Since when, while suspected, the epochs agree with the INS.
    agree_since: Option<SimTime>,
    /// When the receiver was last re-admitted.
    cleared_at: Option<SimTime>,
    /// Since when the satellites have agreed on a velocity offset without a jump.
    drift_since: Option<SimTime>,
    /// INS drifts found in the run.
    pub drifts: u32,
    /// Spoofers detected in the run.
    pub detections: u32,
}

/// What to do with a GNSS epoch.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Fuse it.
    Fuse,
    /// Refuse it: the receiver is excluded, or a jump waits for its confirmation.
    Refuse,
    /// A spoofer is detected now: exclude the receiver, for this reason.
    Detected(String),
    /// The INS has drifted from the satellites: reopen its tilt and biases, for
    /// this reason, and fuse the epoch.
    InsDrift(String),
    /// Re-admit the receiver (and fuse the epoch), for this reason: its signals agree with
    /// the INS again, or (`reopen`) they have disagreed for
    /// [`NavConfig::spoofing_exclude_max_s`] and the position is reopened onto them.
    Cleared {
        /// Why.
        why: String,
        /// Reopen the position's uncertainty.
        reopen: bool,
    },
}

impl SpoofWatch {
    /// Whether GNSS is excluded for a suspected spoofer.
    pub fn suspected(&self) -> bool {
        self.suspected_since.is_some()
    }

    /// Judges one epoch valid at `t` by its consistency with the INS (`None`: too few
    /// satellites or no clock yet; a suspected receiver then stays excluded).
    /// `others_agree`: the barometer and the magnetometer agree with the INS (the
    /// INS-drift check is for what GNSS alone sees; what they see too is the IMU-fault
    /// monitor's).
    pub fn judge(&mut self, c: Option<&Consistency>, others_agree: bool, t: SimTime, cfg: &NavConfig) -> Verdict {
        if !cfg.spoofing_monitor {
            return Verdict::Fuse;
        }
        let now = c.map(|c| ([c.position.chi2, c.velocity.chi2], c.velocity.offset_ned, c.satellites.clone()));
        let last = std::mem::replace(&mut self.last, now);
        let Some(c) = c else {
            self.candidate = None;
            return if self.suspected() { Verdict::Refuse } else { Verdict::Fuse };
        };
        if let Some(since) = self.suspected_since {
            return self.while_suspected(c, since, t, cfg);
        }
        let offsets = [
            (&c.position, cfg.spoofing_position_jump_chi2, "position", "m"),
            (&c.velocity, cfg.spoofing_velocity_jump_chi2, "velocity", "m/s"),
        ];
        let far = |k: usize| offsets[k].0.agree && offsets[k].0.chi2 > offsets[k].1;
        // A velocity jump must also be one no IMU fault makes: the offset moved from the
        // epoch before the jump by at least the minimum, at every epoch it holds (with a
        // precise Doppler an INS error's first tenth of a metre a second is significant).
        let sudden = |k: usize, before: &Vector3<f64>| {
            k == 0 || (c.velocity.offset_ned - before).norm() >= cfg.spoofing_velocity_jump_min_mps
        };
        let (since, kind, epochs, before) = match self.candidate {
            // A jump must hold: the canyon's reflections make one-epoch jumps of the fit.
            Some((since, kind, n, before)) if far(kind) && sudden(kind, &before) => (since, kind, n + 1, before),
            Some(_) => {
                self.candidate = None;
                return Verdict::Fuse;
            }
            None => {
                // A jump is between two epochs of the same satellites (when satellites
                // come into view, at a street's end, the fit changes for that alone), and
                // not just after a re-admission, whose large correction moves the next
                // epochs' offsets.
                if self.cleared_at.is_some_and(|c| t.since(c).as_secs_f64() < cfg.spoofing_clear_s) {
                    return Verdict::Fuse;
                }
                let Some((last, before, _)) = last.filter(|(_, _, sats)| *sats == c.satellites) else {
                    return self.drift(c, others_agree, t, cfg);
                };
                let inside = cfg.gate_chi2_3dof;
                let Some(kind) = (0..2).find(|&k| far(k) && last[k] <= inside && sudden(k, &before)) else {
                    return self.drift(c, others_agree, t, cfg);
                };
                (t, kind, 1, before)
            }
        };
        if epochs < cfg.spoofing_confirm_epochs {
            self.candidate = Some((since, kind, epochs, before));
            return Verdict::Refuse;
        }
        self.candidate = None;
        self.suspected_since = Some(since);
        self.agree_since = None;
        self.detections += 1;
        let (a, _, what, unit) = offsets[kind];
        Verdict::Detected(format!(
            "spoofing suspected: {} satellites moved together, a {what} jump of {:.2} {unit} from the INS held for \
             {epochs} epochs (chi-square {:.0})",
            c.satellites.len(),
            a.offset_ned.norm(),
            a.chi2
        ))
    }

    /// The other half of the decision: the satellites agree with each other on a
    /// horizontal velocity offset from the INS over [`NavConfig::ins_drift_chi2`], epoch
    /// after epoch, with no jump, for [`NavConfig::ins_drift_s`], while the barometer and
    /// the magnetometer agree with the INS. The INS has drifted away from them: a roll or
    /// pitch gyro or a horizontal accelerometer step, which GNSS alone sees (a spoofer
    /// would have jumped). Its attitude and accelerometer biases are reopened.
    fn drift(&mut self, c: &Consistency, others_agree: bool, t: SimTime, cfg: &NavConfig) -> Verdict {
        let v = &c.velocity;
        if cfg.ins_drift_s <= 0.0 || !others_agree || !(v.agree && v.horizontal_chi2 > cfg.ins_drift_chi2) {
            self.drift_since = None;
            return Verdict::Fuse;
        }
        let since = *self.drift_since.get_or_insert(t);
        let for_s = t.since(since).as_secs_f64();
        if for_s < cfg.ins_drift_s {
            return Verdict::Fuse;
        }
        self.drift_since = None;
        self.drifts += 1;
        Verdict::InsDrift(format!(
            "{} satellites agree on a horizontal velocity {:.2} m/s from the INS for {for_s:.1} s, without a jump \
             (chi-square {:.0}): the INS has drifted; its attitude and biases reopened",
            c.satellites.len(),
            v.offset_ned.xy().norm(),
            v.horizontal_chi2
        ))
    }

    /// An epoch while the receiver is excluded: re-admitted once its signals have agreed
    /// with the INS for the clearing time, or after the longest exclusion, reopened.
    fn while_suspected(&mut self, c: &Consistency, since: SimTime, t: SimTime, cfg: &NavConfig) -> Verdict {
        let inside = cfg.gate_chi2_3dof;
        let excluded_s = t.since(since).as_secs_f64();
        let agrees = c.position.chi2 <= inside && c.velocity.chi2 <= inside;
        if !agrees {
            self.agree_since = None;
        }
        let agreed_s = self.agree_since.map_or(0.0, |a| t.since(a).as_secs_f64());
        if agrees && self.agree_since.is_none() {
            self.agree_since = Some(t);
        }
        let (why, reopen) = if agrees && agreed_s >= cfg.spoofing_clear_s {
            (format!("the signals agree with the INS again for {agreed_s:.1} s (excluded {excluded_s:.1} s)"), false)
        } else if excluded_s >= cfg.spoofing_exclude_max_s {
            let why = format!(
                "excluded {excluded_s:.1} s, the longest allowed: the signals still disagree with the INS, which may \
                 be the one that is wrong; position reopened onto GNSS"
            );
            (why, true)
        } else {
            return Verdict::Refuse;
        };
        self.suspected_since = None;
        self.agree_since = None;
        self.cleared_at = Some(t);
        Verdict::Cleared { why, reopen }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn epoch(pos_chi2: f64, vel_chi2: f64, agree: bool) -> Consistency {
        // The offset grows with the chi-square (0.1 m/s for a chi-square of 1).
        let a = |chi2: f64| crate::nav::measure::Agreement {
            offset_ned: Vector3::new(0.1 * chi2.sqrt(), 0.0, 0.0),
            chi2,
            horizontal_chi2: chi2,
            agree,
        };
        let satellites = (1..=8).map(|prn| (msgs::sensors::Constellation::Gps, prn)).collect();
        Consistency { position: a(pos_chi2), velocity: a(vel_chi2), satellites }
    }

    /// A jump after consistent epochs, held for the confirmation's epochs, is detected; a
    /// gradual rise (an INS fault), a jump the satellites disagree on (a reflection) and a
    /// one-epoch jump are not; the receiver comes back after the signals have agreed with
    /// the INS for the clearing time, not before, or after the longest exclusion. A held
    /// velocity offset with no jump is the INS's drift.
    #[test]
    fn a_sudden_jump_of_all_satellites_excludes_the_receiver_until_they_agree_again() {
        let cfg = NavConfig::default();
        assert_eq!(cfg.spoofing_confirm_epochs, 3);
        let at = |s: f64| SimTime::from_secs_f64(s);
        let mut w = SpoofWatch::default();
        let judge = |w: &mut SpoofWatch, pos: f64, vel: f64, agree: bool, t: f64| {
            w.judge(Some(&epoch(pos, vel, agree)), true, at(t), &cfg)
        };
        assert_eq!(judge(&mut w, 3.0, 3.0, true, 0.0), Verdict::Fuse);
        // A gradual rise: never a jump from inside the gate.
        for (k, chi2) in [10.0, 20.0, 40.0, 80.0].into_iter().enumerate() {
            assert_eq!(judge(&mut w, 3.0, chi2, true, 0.2 * (k + 1) as f64), Verdict::Fuse);
        }
        // From inside the gate to past the threshold in one epoch, but the offset moving
        // 0.16 m/s, less than the minimum (an IMU fault's error growing): not a jump.
        assert_eq!(judge(&mut w, 3.0, 16.0, true, 0.86), Verdict::Fuse);
        assert_eq!(judge(&mut w, 3.0, 31.0, true, 0.93), Verdict::Fuse);
        assert_eq!(judge(&mut w, 3.0, 3.0, true, 1.0), Verdict::Fuse);
        // One satellite off (they disagree): not a spoofer.
        assert_eq!(judge(&mut w, 190.0, 3.0, false, 1.2), Verdict::Fuse);
        assert_eq!(judge(&mut w, 3.0, 3.0, true, 1.4), Verdict::Fuse);
        // A position jump for one epoch (90 is under the position's threshold, not the
        // velocity's): held back, then fused again.
        assert_eq!(judge(&mut w, 190.0, 3.0, true, 1.6), Verdict::Refuse);
        assert_eq!(judge(&mut w, 90.0, 3.0, true, 1.8), Verdict::Fuse);
        // All of them together, at once, and held.
        assert_eq!(judge(&mut w, 3.0, 200.0, true, 2.0), Verdict::Refuse);
        assert_eq!(judge(&mut w, 3.0, 190.0, true, 2.2), Verdict::Refuse);
        assert!(!w.suspected());
        assert!(matches!(judge(&mut w, 3.0, 180.0, true, 2.4), Verdict::Detected(_)));
        assert!(w.suspected());
        assert_eq!(judge(&mut w, 3.0, 200.0, true, 2.6), Verdict::Refuse);
        assert_eq!(w.judge(None, true, at(2.8), &cfg), Verdict::Refuse);
        // Agreeing again: re-admitted only after spoofing_clear_s of agreement.
        let back = 3.0;
        let mut t = back;
        while t < back + cfg.spoofing_clear_s - 0.1 {
            assert_eq!(judge(&mut w, 3.0, 3.0, true, t), Verdict::Refuse, "at {t} s");
            t += 0.2;
        }
        let v = judge(&mut w, 3.0, 3.0, true, back + cfg.spoofing_clear_s);
        assert!(matches!(v, Verdict::Cleared { reopen: false, .. }), "{v:?}");
        assert!(!w.suspected());
        assert_eq!(w.detections, 1);
        // Just after, the filter's own correction is not taken for a jump.
        assert_eq!(judge(&mut w, 3.0, 200.0, true, back + cfg.spoofing_clear_s + 0.2), Verdict::Fuse);
        // A disagreement that lasts: re-admitted after the longest exclusion, reopened.
        let start = 20.0;
        judge(&mut w, 3.0, 3.0, true, start - 0.2);
        for k in 0..3 {
            let v = judge(&mut w, 300.0, 3.0, true, start + 0.2 * k as f64);
            assert_eq!(matches!(v, Verdict::Detected(_)), k == 2, "{v:?}");
        }
        let mut t = start + 0.6;
        while t < start + cfg.spoofing_exclude_max_s - 0.1 {
            assert_eq!(judge(&mut w, 300.0, 3.0, true, t), Verdict::Refuse, "at {t} s");
            t += 0.2;
        }
        let v = judge(&mut w, 300.0, 3.0, true, start + cfg.spoofing_exclude_max_s);
        assert!(matches!(v, Verdict::Cleared { reopen: true, .. }), "{v:?}");
        assert_eq!(w.detections, 2);
        // A velocity offset the satellites agree on, held without a jump: the INS drifted.
        let mut w = SpoofWatch::default();
        judge(&mut w, 3.0, 3.0, true, 60.0);
        for k in 1..=6 {
            let v = judge(&mut w, 3.0, 25.0, true, 60.0 + 0.2 * k as f64);
            assert_eq!(matches!(v, Verdict::InsDrift(_)), k == 6, "epoch {k}: {v:?}");
        }
        assert_eq!((w.drifts, w.detections), (1, 0));
        // Not when they disagree with each other (a reflection), nor when it comes and goes.
        for k in 0..20 {
            let v = judge(&mut w, 3.0, 25.0, k % 3 != 0, 62.0 + 0.2 * k as f64);
            assert_eq!(v, Verdict::Fuse, "epoch {k}");
        }
        // Off: everything is fused.
        let off = NavConfig { spoofing_monitor: false, ..cfg };
        let mut w = SpoofWatch::default();
        w.judge(Some(&epoch(3.0, 3.0, true)), true, at(0.0), &off);
        assert_eq!(w.judge(Some(&epoch(3.0, 200.0, true)), true, at(0.2), &off), Verdict::Fuse);
    }
}
