//! The differential receiver's ambiguity resolution, modelled rather than searched: when
//! the fixed solution is (re)gained, whether it is right, and when a wrong one is flagged.
//!
//! After a start, or whenever the fixed solution is lost (fewer than `min_satellites`
//! satellites tracked on both receivers long enough), the time to fix is drawn log-normally
//! with the median `ambiguity_resolution_s` (sigma 0.5 in the logarithm: a factor of 1.65;
//! a single-frequency search takes seconds to minutes, longer for fewer satellites and more
//! multipath, which this model does not distinguish). From then on every satellite tracked
//! without a slip on both receivers for [`JOIN_S`] has its integer resolved (a receiver with
//! a fixed position resolves a new satellite in seconds), and a slip drops it until it has
//! been tracked that long again. Only satellites whose strongest path is direct are
//! resolved: a reflected or diffracted carrier's extra path (centimetres to tens of metres)
//! makes its float ambiguity disagree with the others' and a receiver's validation leaves
//! it out (and a change of path is a slip, so a satellite resolved while direct leaves the
//! set when it turns NLOS). The residual check of the fixed solution then drops what is
//! left over (a slip, strong multipath).
//!
//! With the chance `wrong_fix_probability` a fix is on a wrong integer set: the solution is
//! offset by a few decimetres (drawn: 0.35 m per axis, 1 sigma)
//! with carrier residuals as small as a right fix's, so it passes the residual check; the
//! satellites that join later inherit the offset, as they do in a receiver that resolves
//! them from its (wrong) position. The receiver's validation flags it after a time drawn
//! exponentially with the mean `wrong_fix_detection_s`; it then drops to DGPS and draws a
//! new time to fix. `GnssFix::wrong_fix` marks the wrong fixes (simulation truth).

use super::RtkParams;
use super::constellation::LAMBDA_L1_M;
use msgs::SimTime;
use msgs::sensors::{Constellation, SignalPath};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A resolved satellite: its key and its integer difference (rover minus base, cycles).
pub(crate) type Resolved = ((Constellation, u8), f64);

/// Lock time on both receivers after which a satellite joins a fixed solution, s.
pub const JOIN_S: f64 = 2.0;

enum Phase {
    /// No fixed solution; it comes at the time drawn.
    Float { fix_at: SimTime },
    /// Fixed; on a wrong set of integers (the solution's offset, ECEF m) until flagged.
    Fixed { wrong: Option<(Vector3<f64>, SimTime)> },
}

/// The resolution state of one differential receiver.
pub(crate) struct Resolver {
    rng: ChaCha8Rng,
    phase: Option<Phase>,
}

/// One satellite in view of both receivers: its key, how long each has tracked it
/// (s), its line of sight (ECEF, unit) and the true integer difference (rover minus base).
pub(crate) struct Common {
    pub(crate) key: (Constellation, u8),
    /// The rover's strongest path (only a direct carrier is resolved).
    pub(crate) path: SignalPath,
    pub(crate) lock_s: f64,
    pub(crate) los: Vector3<f64>,
    pub(crate) integers: f64,
}

impl Resolver {
    pub(crate) fn new(seed: u64) -> Resolver {
        Resolver { rng: ChaCha8Rng::seed_from_u64(seed), phase: None }
    }

    fn draw_fix_at(&mut self, t: SimTime, p: &RtkParams) -> Phase {
        let z: f64 = StandardNormal.sample(&mut self.rng);
        let wait = p.ambiguity_resolution_s * (0.5 * z).exp();
        Phase::Float { fix_at: t + msgs::SimDuration::from_secs_f64(wait) }
    }

    /// The integers resolved at `t` (rover minus base, cycles, with a wrong fix's offset
    /// folded in) and whether they are a wrong set.
    pub(crate) fn resolve(&mut self, t: SimTime, p: &RtkParams, common: &[Common]) -> (Vec<Resolved>, bool) {
        let ready: Vec<&Common> =
            common.iter().filter(|c| c.lock_s >= JOIN_S && c.path == SignalPath::Direct).collect();
        let enough = ready.len() >= usize::from(p.min_satellites);
        let phase = match self.phase.take() {
            None => self.draw_fix_at(t, p),
            Some(Phase::Fixed { .. }) if !enough => self.draw_fix_at(t, p),
            Some(Phase::Fixed { wrong: Some((_, flagged)) }) if t >= flagged => self.draw_fix_at(t, p),
            Some(Phase::Float { fix_at }) if t >= fix_at && enough => {
                let wrong = (self.rng.random::<f64>() < p.wrong_fix_probability).then(|| {
                    let offset = crate::gauss3(&mut self.rng, 0.35);
                    let wait = -p.wrong_fix_detection_s * (1.0 - self.rng.random::<f64>()).ln();
                    (offset, t + msgs::SimDuration::from_secs_f64(wait))
                });
                Phase::Fixed { wrong }
            }
            Some(other) => other,
        };
        let out = match &phase {
            Phase::Float { .. } => (Vec::new(), false),
            Phase::Fixed { wrong } => {
                // A wrong set shifts each satellite's integer by its share of the offset.
                let shift = |c: &Common| wrong.map_or(0.0, |(d, _)| c.los.dot(&d) / LAMBDA_L1_M);
                (ready.iter().map(|c| (c.key, c.integers + shift(c))).collect(), wrong.is_some())
            }
        };
        self.phase = Some(phase);
        out
    }
}
