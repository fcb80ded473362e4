//! Thesis 5.1.4, the position-space tracker: one linear Kalman filter per victim on
//! `x = [north, east, v_north, v_east]` (Eq. 5.6) in a local NED frame fixed at the first
//! victim seen, measured by georeferenced points `z = [north, east]` (Eq. 5.7), so that a
//! victim drifting with the current stays one track through occlusions and gaps in coverage.
//!
//! - Prediction (Eq. 5.8, 5.10-5.11) with `A` the first-order system over the time since the
//!   track's last update, `dt` from the frames' timestamps (the thesis's `A` has `dt = 1`),
//!   and `B u = 0`.
//! - Process noise: white acceleration of spectral density `sigma_p^2` per axis (m^2/s^3),
//!   `Q = sigma_p^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]`. The default is the thesis's
//!   `sigma_p = 0.1`: a velocity that may wander 0.1 m/s in a second, right for people who
//!   walk, but with points of 1 m scatter at 10 Hz the velocity estimate then scatters by
//!   about 0.15 m/s. For victims drifting with a current, 0.02 (0.1 m/s in 25 s) follows the
//!   drift within a few cm/s; the shipwreck scenario sets it.
//! - Measurement noise: each point's own covariance from georeferencing plus
//!   `sigma_n^2 I` (the thesis's `sigma_n = 1e-4` m, a floor: the filter trusts
//!   measurements as the thesis intends, but by how much depends on the point).
//! - Update (Eq. 5.9, 5.12-5.13) with `H = [I 0]`.
//! - Association: a point continues the track whose predicted position is nearest, by the
//!   haversine distance (as the thesis's Swift Nav library computes it), within
//!   `maximum_relative_distance_m` widened by three of the track's predicted position sigmas
//!   (a victim seen on one short pass has a velocity hardly known, and drifts out of a fixed
//!   gate before the next pass), at most doubled; greedy, nearest pair first, each track
//!   and point once. With `maximum_speed_mps`, a lost track's gate widens further, up to
//!   that speed times the time since it was seen (where its victim cannot have gone,
//!   however uncertain its velocity), but only where that is unambiguous: the one point in
//!   the widened gate and in no other track's. So an isolated victim seen on two passes a
//!   minute apart is one track whose drift both passes measure, while a cluster whose
//!   members come back together starts new tracks rather than guess who is who.
//!   Otherwise it starts a track, with its position from the point and a velocity of zero
//!   with `initial_speed_sigma_mps` per axis.
//! - With `height_offset` (not in the thesis; off by default), the tracker also estimates
//!   the error of the camera's height above the victims' plane, `b` (m), one for every
//!   track: it is the camera's (the barometer's drift since take-off), the same for every
//!   point of a frame. A point is `z = [north, east] + J b` with `J` the point's
//!   [`GroundFix::height_jacobian_ne`] (the offset from the camera over the height), so the
//!   same height error throws the points of one victim seen from the south north of it and
//!   from the north south of it. Without it, those two passes make a victim appear to move
//!   (a barometer that drifted 1.3 m since take-off put a shipwreck victim's points 2.6 m
//!   beyond it from the south and 2 m beyond it from the north: a drift 0.13 m/s off). So
//!   the tracks and `b` are one joint state with one covariance (`b`, then each track's
//!   four states at its own last update): a victim seen from both sides measures `b` for
//!   all of them, and moves, through their correlation with `b`, the tracks of victims
//!   seen from one side only, before the next pass reaches them (on the shipwreck, two
//!   victims 4-5 m apart seen on one line swapped tracks on the next, from the other side,
//!   while each track had its own `b`). The points' own covariance is then
//!   [`GroundFix::level_cov_ne_m2`] (less the height terms); `b` starts at 0 with
//!   `height_offset_sigma_m` (or the height variance the first point carries) and wanders
//!   as a random walk of [`HEIGHT_OFFSET_WALK`] (the barometer's drift); a new track's
//!   position is its point less `J b`, correlated with everything `b` is. The joint state
//!   holds at most [`MAX_JOINT_TRACKS`]; beyond, the track seen longest ago leaves it (its
//!   correlations dropped) until it takes a point again.
//!   On the shipwreck (with the tracking passes, the Doppler at 2.5 cm/s), against one
//!   offset per track: seeds 1-8 every drift within 0.1 m/s in 8 of 8 (8), the mean drift
//!   error 0.019 m/s (0.019), no false track (1); seeds 9-16 7 of 8 (5), 1 of 72 victims over
//!   0.1 (9), the mean 0.025 (0.040), no false track (4); the median position errors about
//!   the same (means 1.38 and 1.20 m against 1.26 and 1.21).
//!
//! Tracks are never dropped: a rescue team wants every victim ever seen. A track is
//! *confirmed* (reported) after `minimum_updates` points, one of them at least as hot as
//! `minimum_peak_counts` (off by default; see [`WorldTrackerParams::minimum_peak_counts`]).

use super::georef::GroundFix;
use msgs::SimTime;
use msgs::geo::{Lla, LocalFrame, haversine_m};
use nalgebra::{DMatrix, DVector, Matrix2, Matrix4, SMatrix, SVector, Vector2, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// The position-space tracker's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldTrackerParams {
    /// MaximumRelativeDistance: the association gate, m.
    pub maximum_relative_distance_m: f64,
    /// sigma_p: process noise, white acceleration, m/s^(3/2).
    pub sigma_p: f64,
    /// sigma_n: measurement noise floor, m.
    pub sigma_n: f64,
    /// A new track's velocity uncertainty per axis, m/s.
    pub initial_speed_sigma_mps: f64,
    /// The fastest a victim moves, m/s: bounds how far a lost track's gate widens with the
    /// time since it was seen (a drifting victim: the current's speed and some). 0 (the
    /// default): the widening is at most the gate itself, whatever the time.
    pub maximum_speed_mps: f64,
    /// Points a track needs before it is reported.
    pub minimum_updates: u32,
    /// The raw count one of its points must have peaked at before a track is reported (0:
    /// no such test, the thesis's tracker). Not in the thesis: a radiometric camera's counts
    /// are an apparent temperature, and where sun-warmed things (planks, a hull) are as warm
    /// as a person seen from afar, only a person seen near enough to resolve the face or
    /// head reaches a skin's temperature. Dim, far points still start and feed tracks (so a
    /// victim's drift is known early); a track is reported once it has been seen hot. It is
    /// the thesis's fixed normalization ("quickly discard those regions that are either too
    /// cold or hot to be human bodies") applied to a track instead of to each frame.
    pub minimum_peak_counts: u16,
    /// Points whose blob peaked hotter than this are not tracked at all (raw counts; the
    /// default, 65535, tracks everything): the other side of the thesis's fixed window,
    /// "too hot to be human bodies" (an engine, a fire), which a lost track's widened gate
    /// would otherwise take for its victim.
    pub maximum_peak_counts: u16,
    /// The tracker estimates the error of the camera's height above the plane, shared by
    /// every track as a fifth state (see the module's docs); false (the default): the
    /// thesis's four states.
    pub height_offset: bool,
    /// The height offset's standard deviation at the first point, m (0: the point's own
    /// height variance, [`GroundFix::height_var_m2`]: the estimate's vertical and the
    /// plane's). The victims' plane follows the barometer, whose drift over a search is well
    /// under the GNSS-driven vertical error the estimate's covariance carries.
    pub height_offset_sigma_m: f64,
}

/// The random walk of the camera's height offset, m/s^(1/2) (0.3 m in 100 s: a
/// barometer's drift over a search). Measured against the truth in shipwreck seeds 1-6,
/// the camera's height error moved 0.17-0.26 m RMS over 60 s (0.021-0.033 m/s^(1/2)); at
/// 0.02, seed 4's moved 0.6 m in 130 s, more than the shared offset could follow, and four
/// of its victims' drifts were 0.11-0.12 m/s off (0.05 at most at 0.03).
pub const HEIGHT_OFFSET_WALK: f64 = 0.03;

type State = SVector<f64, 5>;
type Cov = SMatrix<f64, 5, 5>;

impl Default for WorldTrackerParams {
    fn default() -> WorldTrackerParams {
        WorldTrackerParams {
            maximum_relative_distance_m: 4.0,
            sigma_p: 0.1,
            sigma_n: 1e-4,
            initial_speed_sigma_mps: 0.5,
            maximum_speed_mps: 0.0,
            minimum_updates: 3,
            minimum_peak_counts: 0,
            maximum_peak_counts: u16::MAX,
            height_offset: false,
            height_offset_sigma_m: 0.0,
        }
    }
}

impl WorldTrackerParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        let ok = |v: f64| v >= 0.0 && v.is_finite();
        if !(self.maximum_relative_distance_m > 0.0 && ok(self.maximum_relative_distance_m)) {
            return Some(format!(
                "maximum_relative_distance_m must be positive (got {})",
                self.maximum_relative_distance_m
            ));
        }
        if !(ok(self.sigma_p) && ok(self.sigma_n) && ok(self.initial_speed_sigma_mps) && ok(self.maximum_speed_mps)) {
            return Some(
                "sigma_p, sigma_n, initial_speed_sigma_mps and maximum_speed_mps must be non-negative numbers".into(),
            );
        }
        if !(ok(self.height_offset_sigma_m) && self.height_offset_sigma_m <= 100.0) {
            return Some(format!("height_offset_sigma_m must be 0..=100 m (got {})", self.height_offset_sigma_m));
        }
        if self.minimum_peak_counts > self.maximum_peak_counts {
            return Some(format!(
                "minimum_peak_counts ({}) is above maximum_peak_counts ({}): no track could be reported",
                self.minimum_peak_counts, self.maximum_peak_counts
            ));
        }
        None
    }
}

/// A point's measurement covariance: its own (less the height terms where the track
/// estimates the height offset) and the `sigma_n` floor.
fn covariance(f: &GroundFix, p: &WorldTrackerParams) -> Matrix2<f64> {
    let own = if p.height_offset { f.level_cov_ne_m2 } else { f.cov_ne_m2 };
    own + Matrix2::identity() * p.sigma_n * p.sigma_n
}

/// One victim's track, as the joint state has it: its own states at its last update and the
/// shared height offset.
#[derive(Debug, Clone, PartialEq)]
pub struct VictimTrack {
    /// Unique within the run, from 1.
    pub id: u64,
    /// State at `updated` (Eq. 5.6): north, east (m, in the tracker's frame), v_north,
    /// v_east, and the camera's height offset `b` shared by every track, as of the last
    /// frame (m; 0 with no variance unless `height_offset`).
    pub x: State,
    /// Its covariance (the joint covariance's part for these five).
    pub p: Cov,
    /// Points fused.
    pub updates: u32,
    /// First point's time.
    pub first_seen: SimTime,
    /// Last point's time.
    pub updated: SimTime,
    /// The highest raw count of its points ([`GroundFix::peak_counts`]).
    pub peak_counts: u16,
    /// Where its four states are in the joint state (`None`: left out of it, beyond
    /// [`MAX_JOINT_TRACKS`], and held in `x` and `p` alone until it takes a point again).
    slot: Option<usize>,
}

/// The first-order transition of one track's four states over `dt` and the white
/// acceleration's process noise (Eq. 5.8, 5.10-5.11).
fn transition(dt: f64, sigma_p: f64) -> (Matrix4<f64>, Matrix4<f64>) {
    let mut a = Matrix4::identity();
    a[(0, 2)] = dt;
    a[(1, 3)] = dt;
    let q = sigma_p * sigma_p;
    let (q11, q12, q22) = (q * dt.powi(3) / 3.0, q * dt * dt / 2.0, q * dt);
    let mut qm = Matrix4::zeros();
    for i in 0..2 {
        qm[(i, i)] = q11;
        qm[(i, i + 2)] = q12;
        qm[(i + 2, i)] = q12;
        qm[(i + 2, i + 2)] = q22;
    }
    (a, qm)
}

/// A victim as reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Victim {
    /// The track's id.
    pub id: u64,
    /// Estimated position at `time`.
    pub position: Lla,
    /// Estimated velocity, north and east, m/s.
    pub velocity_ne_mps: [f64; 2],
    /// Position standard deviations, north and east, m.
    pub sigma_ne_m: [f64; 2],
    /// Points fused.
    pub updates: u32,
    /// When it was first seen.
    pub first_seen: SimTime,
    /// When last seen.
    pub time: SimTime,
    /// The highest raw count it was seen at.
    pub peak_counts: u16,
    /// Reported (at least `minimum_updates` points, one at `minimum_peak_counts`).
    pub confirmed: bool,
}

/// The most tracks the joint state holds (1 + 4 x 256 states; a point's update costs the
/// square of that). Beyond it, the track seen longest ago leaves the joint state, its
/// correlations with the others dropped, and comes back into it when it takes a point.
pub const MAX_JOINT_TRACKS: usize = 256;

/// The tracker: one joint state of the camera's height offset `b` and every track's four
/// states, each at its own last update (a track's states are predicted only when it takes
/// a point; its process noise is its own, so the others need not be), with one covariance.
#[derive(Debug)]
pub struct WorldTracker {
    frame: Option<LocalFrame>,
    tracks: Vec<VictimTrack>,
    next_id: u64,
    /// `b` (at `b_time`), then the tracks in the joint, four states each, in slot order.
    x: DVector<f64>,
    /// The joint covariance.
    p: DMatrix<f64>,
    /// The track in each slot.
    slots: Vec<usize>,
    /// When `b` was last predicted (the last frame).
    b_time: Option<SimTime>,
}

impl Default for WorldTracker {
    fn default() -> WorldTracker {
        WorldTracker {
            frame: None,
            tracks: Vec::new(),
            next_id: 0,
            x: DVector::zeros(1),
            p: DMatrix::zeros(1, 1),
            slots: Vec::new(),
            b_time: None,
        }
    }
}

/// Where slot `s`'s four states begin in the joint state.
fn at(s: usize) -> usize {
    1 + 4 * s
}

impl WorldTracker {
    /// Fuses one frame's georeferenced points (all at `time`); returns the track each went to
    /// (0: none, a point too hot to be a person).
    pub fn update(&mut self, time: SimTime, fixes: &[GroundFix], p: &WorldTrackerParams) -> Vec<u64> {
        if fixes.is_empty() {
            return Vec::new();
        }
        let frame = *self.frame.get_or_insert_with(|| LocalFrame::new(fixes[0].position));
        let origin_alt = frame.origin().alt_m;
        self.predict_offset(time, &fixes[0], p);
        let predicted: Vec<(State, Cov)> =
            (0..self.tracks.len()).map(|ti| self.predicted(ti, time, p.sigma_p)).collect();
        let mut pairs = self.candidates(time, fixes, &predicted, &frame, p);
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut owner = vec![0u64; fixes.len()];
        let mut track_used = vec![false; self.tracks.len()];
        for (_, ti, fi) in pairs {
            if track_used[ti] || owner[fi] != 0 {
                continue;
            }
            let f = &fixes[fi];
            let z = frame.ned_from_lla(&Lla { alt_m: origin_alt, ..f.position });
            let slot = self.predict_track(ti, time, p);
            if !self.fuse(slot, Vector2::new(z.x, z.y), f, p) {
                continue;
            }
            track_used[ti] = true;
            let t = &mut self.tracks[ti];
            t.updates += 1;
            t.peak_counts = t.peak_counts.max(f.peak_counts);
            owner[fi] = t.id;
        }
        for (fi, f) in fixes.iter().enumerate() {
            if owner[fi] != 0 || f.peak_counts > p.maximum_peak_counts {
                continue;
            }
            let z = frame.ned_from_lla(&Lla { alt_m: origin_alt, ..f.position });
            self.next_id += 1;
            self.start(self.next_id, time, Vector2::new(z.x, z.y), f, p);
            owner[fi] = self.next_id;
        }
        self.refresh();
        owner
    }

    /// Predicts `b` to `time` (its random walk), and gives it its prior variance the first
    /// time the height offset is estimated: `height_offset_sigma_m`, or the height variance
    /// the first point carries.
    fn predict_offset(&mut self, time: SimTime, first: &GroundFix, p: &WorldTrackerParams) {
        let dt = self.b_time.map_or(0.0, |b| time.since(b).as_secs_f64());
        self.b_time = Some(time);
        if !p.height_offset {
            return;
        }
        if self.p[(0, 0)] <= 0.0 {
            let var = if p.height_offset_sigma_m > 0.0 { p.height_offset_sigma_m.powi(2) } else { first.height_var_m2 };
            self.p[(0, 0)] = var;
        } else {
            self.p[(0, 0)] += HEIGHT_OFFSET_WALK * HEIGHT_OFFSET_WALK * dt;
        }
    }

    /// Track `ti`'s five states (its four predicted to `t`, no earlier than its last update,
    /// and `b`) and their covariance, the joint state unchanged.
    fn predicted(&self, ti: usize, t: SimTime, sigma_p: f64) -> (State, Cov) {
        let track = &self.tracks[ti];
        let (a, q) = transition(t.since(track.updated).as_secs_f64(), sigma_p);
        let (own, own_p, with_b) = match track.slot {
            Some(s) => {
                let k = at(s);
                let own = self.x.fixed_rows::<4>(k).clone_owned();
                (own, self.p.fixed_view::<4, 4>(k, k).clone_owned(), self.p.fixed_view::<4, 1>(k, 0).clone_owned())
            }
            // Left out of the joint state: its own states, uncorrelated with `b` now.
            None => (
                track.x.fixed_rows::<4>(0).clone_owned(),
                track.p.fixed_view::<4, 4>(0, 0).clone_owned(),
                Vector4::zeros(),
            ),
        };
        let mut x = State::zeros();
        x.fixed_rows_mut::<4>(0).copy_from(&(a * own));
        x[4] = self.x[0];
        let mut c = Cov::zeros();
        c.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * own_p * a.transpose() + q));
        let ab = a * with_b;
        c.fixed_view_mut::<4, 1>(0, 4).copy_from(&ab);
        c.fixed_view_mut::<1, 4>(4, 0).copy_from(&ab.transpose());
        c[(4, 4)] = self.p[(0, 0)];
        (x, c)
    }

    /// Predicts track `ti`'s four states in the joint state to `t` (bringing it back into
    /// it first if it was left out); returns its slot.
    fn predict_track(&mut self, ti: usize, t: SimTime, p: &WorldTrackerParams) -> usize {
        let slot = match self.tracks[ti].slot {
            Some(s) => s,
            None => {
                let (x, c) = (self.tracks[ti].x, self.tracks[ti].p);
                self.append(
                    ti,
                    x.fixed_rows::<4>(0).clone_owned(),
                    c.fixed_view::<4, 4>(0, 0).clone_owned(),
                    Vector4::zeros(),
                )
            }
        };
        let k = at(slot);
        let (a, q) = transition(t.since(self.tracks[ti].updated).as_secs_f64(), p.sigma_p);
        let own = a * self.x.fixed_rows::<4>(k);
        self.x.fixed_rows_mut::<4>(k).copy_from(&own);
        let rows = a * self.p.fixed_rows::<4>(k);
        self.p.fixed_rows_mut::<4>(k).copy_from(&rows);
        let cols = self.p.fixed_columns::<4>(k) * a.transpose();
        self.p.fixed_columns_mut::<4>(k).copy_from(&cols);
        let mut own_p = self.p.fixed_view_mut::<4, 4>(k, k);
        own_p += q;
        self.tracks[ti].updated = t;
        slot
    }

    /// Fuses point `z` (at the time slot's states are predicted to) into the joint state
    /// (Eq. 5.9, 5.12-5.13, with `z = [north, east] + J b`); false when its innovation's
    /// covariance is singular.
    fn fuse(&mut self, slot: usize, z: Vector2<f64>, f: &GroundFix, p: &WorldTrackerParams) -> bool {
        let k = at(slot);
        let j = Vector2::from(if p.height_offset { f.height_jacobian_ne } else { [0.0; 2] });
        // P H^T: the columns of the track's position and J times b's.
        let ph = self.p.fixed_columns::<2>(k) + self.p.column(0) * j.transpose();
        let s = ph.fixed_view::<2, 2>(k, 0) + j * ph.fixed_view::<1, 2>(0, 0) + covariance(f, p);
        let Some(s_inv) = s.try_inverse() else { return false };
        let innovation = z - (self.x.fixed_rows::<2>(k) + j * self.x[0]);
        let gain = &ph * s_inv;
        self.x += &gain * innovation;
        self.p -= &gain * ph.transpose();
        // Symmetric again, in place (each pair's mean, the same number both sides).
        let n = self.p.nrows();
        for c in 0..n {
            for r in c + 1..n {
                let mean = (self.p[(r, c)] + self.p[(c, r)]) * 0.5;
                self.p[(r, c)] = mean;
                self.p[(c, r)] = mean;
            }
        }
        true
    }

    /// Begins a track at `time` from point `f` at `z`: its position the point less `J b`,
    /// correlated with everything `b` is; a velocity of zero with `initial_speed_sigma_mps`.
    fn start(&mut self, id: u64, time: SimTime, z: Vector2<f64>, f: &GroundFix, p: &WorldTrackerParams) {
        let j = Vector2::from(if p.height_offset { f.height_jacobian_ne } else { [0.0; 2] });
        let b = self.x[0];
        let own = Vector4::new(z.x - j.x * b, z.y - j.y * b, 0.0, 0.0);
        let r = covariance(f, p);
        let mut own_p = Matrix4::zeros();
        own_p.fixed_view_mut::<2, 2>(0, 0).copy_from(&(r + j * j.transpose() * self.p[(0, 0)]));
        own_p[(2, 2)] = p.initial_speed_sigma_mps.powi(2);
        own_p[(3, 3)] = p.initial_speed_sigma_mps.powi(2);
        self.tracks.push(VictimTrack {
            id,
            x: State::zeros(),
            p: Cov::zeros(),
            updates: 1,
            first_seen: time,
            updated: time,
            peak_counts: f.peak_counts,
            slot: None,
        });
        let ti = self.tracks.len() - 1;
        // Correlated with the joint state through b: -J times b's row.
        let slot = self.append(ti, own, own_p, Vector4::zeros());
        let k = at(slot);
        for c in 0..k {
            let with_b = self.p[(0, c)];
            for i in 0..2 {
                self.p[(k + i, c)] = -j[i] * with_b;
                self.p[(c, k + i)] = -j[i] * with_b;
            }
        }
    }

    /// Puts track `ti` into the joint state with its four states `own`, their covariance
    /// and their covariance with `b`, uncorrelated with the other tracks (leaving the track
    /// seen longest ago out first when the joint state is full); returns its slot.
    fn append(&mut self, ti: usize, own: Vector4<f64>, own_p: Matrix4<f64>, with_b: Vector4<f64>) -> usize {
        if self.slots.len() >= MAX_JOINT_TRACKS {
            self.leave_out_oldest();
        }
        let n = self.x.len();
        self.x.resize_vertically_mut(n + 4, 0.0);
        self.p.resize_mut(n + 4, n + 4, 0.0);
        self.x.fixed_rows_mut::<4>(n).copy_from(&own);
        self.p.fixed_view_mut::<4, 4>(n, n).copy_from(&own_p);
        self.p.fixed_view_mut::<4, 1>(n, 0).copy_from(&with_b);
        self.p.fixed_view_mut::<1, 4>(0, n).copy_from(&with_b.transpose());
        let slot = self.slots.len();
        self.slots.push(ti);
        self.tracks[ti].slot = Some(slot);
        slot
    }

    /// Leaves the track seen longest ago out of the joint state: it keeps its own five
    /// states (as `refresh` last wrote them) and loses its correlations with the others.
    fn leave_out_oldest(&mut self) {
        let Some(s) = (0..self.slots.len()).min_by_key(|&s| (self.tracks[self.slots[s]].updated, s)) else { return };
        let ti = self.slots.remove(s);
        self.refresh_one(ti);
        self.tracks[ti].slot = None;
        let k = at(s);
        self.x = std::mem::replace(&mut self.x, DVector::zeros(0)).remove_rows(k, 4);
        self.p = std::mem::replace(&mut self.p, DMatrix::zeros(0, 0)).remove_rows(k, 4).remove_columns(k, 4);
        for (slot, &t) in self.slots.iter().enumerate().skip(s) {
            self.tracks[t].slot = Some(slot);
        }
    }

    /// Writes every track's five states and covariance from the joint state.
    fn refresh(&mut self) {
        for ti in 0..self.tracks.len() {
            self.refresh_one(ti);
        }
    }

    fn refresh_one(&mut self, ti: usize) {
        let Some(s) = self.tracks[ti].slot else {
            // Left out: only `b` moves on.
            self.tracks[ti].x[4] = self.x[0];
            self.tracks[ti].p[(4, 4)] = self.p[(0, 0)];
            return;
        };
        let k = at(s);
        let t = &mut self.tracks[ti];
        t.x.fixed_rows_mut::<4>(0).copy_from(&self.x.fixed_rows::<4>(k));
        t.x[4] = self.x[0];
        t.p.fixed_view_mut::<4, 4>(0, 0).copy_from(&self.p.fixed_view::<4, 4>(k, k));
        t.p.fixed_view_mut::<4, 1>(0, 4).copy_from(&self.p.fixed_view::<4, 1>(k, 0));
        t.p.fixed_view_mut::<1, 4>(4, 0).copy_from(&self.p.fixed_view::<1, 4>(0, k));
        t.p[(4, 4)] = self.p[(0, 0)];
    }

    /// The (distance, track, point) pairs within the gates: every point within a track's
    /// gate, and beyond it, within the distance a lost track's victim could have drifted,
    /// only where that is unambiguous (the one point in the track's widened gate and in no
    /// other track's: an isolated victim found again, not a cluster's members to be guessed
    /// among).
    fn candidates(
        &self,
        time: SimTime,
        fixes: &[GroundFix],
        predicted: &[(State, Cov)],
        frame: &LocalFrame,
        p: &WorldTrackerParams,
    ) -> Vec<(f64, usize, usize)> {
        let d0 = p.maximum_relative_distance_m;
        let mut near = Vec::new();
        let mut wide = Vec::new();
        for (ti, (x, pm)) in predicted.iter().enumerate() {
            let since_s = time.since(self.tracks[ti].updated).as_secs_f64();
            let reach = (p.maximum_speed_mps * since_s).max(d0);
            for (fi, f) in fixes.iter().enumerate().filter(|(_, f)| f.peak_counts <= p.maximum_peak_counts) {
                // Where the track would put this point: its position, thrown by its height
                // offset as this point's geometry throws it; and how well it knows that (the
                // predicted point's variance: the position's, less what the height offset's
                // correlation with it takes away along the line of sight).
                let j = if p.height_offset { f.height_jacobian_ne } else { [0.0; 2] };
                let at = frame.lla_from_ned(&Vector3::new(x[0] + j[0] * x[4], x[1] + j[1] * x[4], 0.0));
                let var = |i: usize| pm[(i, i)] + 2.0 * j[i] * pm[(i, 4)] + j[i] * j[i] * pm[(4, 4)];
                let widening = 3.0 * var(0).max(var(1)).max(0.0).sqrt();
                let d = haversine_m(&at, &f.position);
                if d <= d0 + widening.min(d0) {
                    near.push((d, ti, fi));
                } else if d <= d0 + widening.min(reach) {
                    wide.push((d, ti, fi));
                }
            }
        }
        let mut per_track = vec![0u32; predicted.len()];
        let mut per_point = vec![0u32; fixes.len()];
        for &(_, ti, fi) in near.iter().chain(&wide) {
            per_track[ti] += 1;
            per_point[fi] += 1;
        }
        near.extend(wide.into_iter().filter(|&(_, ti, fi)| per_track[ti] == 1 && per_point[fi] == 1));
        near
    }

    /// Every track as a victim report, at its last update.
    pub fn victims(&self, p: &WorldTrackerParams) -> Vec<Victim> {
        let Some(frame) = self.frame else { return Vec::new() };
        self.tracks
            .iter()
            .map(|t| Victim {
                id: t.id,
                position: frame.lla_from_ned(&Vector3::new(t.x[0], t.x[1], 0.0)),
                velocity_ne_mps: [t.x[2], t.x[3]],
                sigma_ne_m: [t.p[(0, 0)].sqrt(), t.p[(1, 1)].sqrt()],
                updates: t.updates,
                first_seen: t.first_seen,
                time: t.updated,
                peak_counts: t.peak_counts,
                confirmed: t.updates >= p.minimum_updates && t.peak_counts >= p.minimum_peak_counts,
            })
            .collect()
    }

    /// The tracks.
    pub fn tracks(&self) -> &[VictimTrack] {
        &self.tracks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fix(frame: &LocalFrame, n: f64, e: f64, t: SimTime, sigma: f64) -> GroundFix {
        GroundFix {
            time: t,
            position: frame.lla_from_ned(&Vector3::new(n, e, 0.0)),
            cov_ne_m2: Matrix2::identity() * sigma * sigma,
            range_m: 30.0,
            peak_counts: 5000,
            height_jacobian_ne: [0.0; 2],
            height_var_m2: 0.0,
            level_cov_ne_m2: Matrix2::identity() * sigma * sigma,
        }
    }

    /// A victim drifting east at 0.3 m/s, seen from 25 m up on a pass from the south and,
    /// 10 s later, on one from the north, with the camera's height above the plane 1.3 m
    /// off: every point is thrown 1.3 m times its offset from the camera over the height,
    /// beyond the victim. The thesis's four states take the throw for a drift (north
    /// velocity well off); the fifth state finds the height error and the true drift.
    #[test]
    fn the_height_offset_state_tells_a_plane_error_from_a_drift() {
        let frame = LocalFrame::new(Lla::from_deg(38.67, -9.16, 0.0));
        let (b, h) = (1.3, 25.0);
        let point = |k: u64| {
            let t = k as f64 / 10.0;
            let victim = Vector2::new(0.0, 0.3 * t);
            let north = if t <= 10.0 { -50.0 + 3.0 * t } else { 50.0 - 3.0 * (t - 20.0) };
            let j = (victim - Vector2::new(north, victim.y)) / h;
            let level = Matrix2::identity() * 0.09;
            let z = victim + j * b;
            GroundFix {
                height_jacobian_ne: [j.x, j.y],
                height_var_m2: 4.0,
                level_cov_ne_m2: level,
                cov_ne_m2: level + j * j.transpose() * 4.0,
                ..fix(&frame, z.x, z.y, SimTime::from_secs_f64(t), 0.3)
            }
        };
        let frames: Vec<u64> = (0..=100).chain(200..=300).collect();
        let run = |height_offset: bool| {
            let p = WorldTrackerParams { sigma_p: 0.02, height_offset, ..WorldTrackerParams::default() };
            let mut w = WorldTracker::default();
            for &k in &frames {
                w.update(SimTime::from_secs_f64(k as f64 / 10.0), &[point(k)], &p);
            }
            assert_eq!(w.tracks().len(), 1, "one track through both passes");
            (w.tracks()[0].clone(), w.victims(&p)[0])
        };
        let (four, _) = run(false);
        assert!(four.x[2].abs() > 0.05, "the thesis's filter takes the throw for a drift: {:?}", four.x);
        let (five, victim) = run(true);
        let error = haversine_m(&victim.position, &frame.lla_from_ned(&Vector3::new(0.0, 9.0, 0.0)));
        assert!(error < 0.3, "{error} m off");
        assert!(five.x[2].abs() < 0.03 && (five.x[3] - 0.3).abs() < 0.03, "drift {:?}", five.x);
        assert!((five.x[4] - b).abs() < 0.2, "the height error {:?}", five.x);
    }

    /// Two victims 5 m apart, north and south, seen on a pass from the south and then on
    /// one from the north, after a third victim 30 m north of them, with the camera's
    /// height above the plane 1.3 m off: each pass throws the points 2.6 m along its line
    /// of sight (two heights ahead of the camera), the second the other way, so that the
    /// northern victim's points fall 0.2 m from the southern one's track. The height
    /// offset is the camera's, the same for every point: learnt from the third victim seen
    /// from both sides, it moves the pair's tracks where they are before the second pass
    /// reaches them, and each victim stays its own track. Without it the northern victim's
    /// points go to the southern one's track, and with an offset per track (before it was
    /// shared) too: each of the pair's had been seen from one side only.
    #[test]
    fn the_camera_height_offset_learnt_on_one_victim_keeps_a_pair_apart() {
        let frame = LocalFrame::new(Lla::from_deg(38.67, -9.16, 0.0));
        let b = 1.3;
        let victims = [Vector2::new(0.0, 0.0), Vector2::new(5.0, 0.0), Vector2::new(30.0, 0.0)];
        // When each is in view (s), and the offset from the camera over its height: the
        // pair, then the third, northward; from 30 s the third, then the pair, southward.
        let windows = [(0.0, 4.0, 2.0), (6.0, 10.0, 2.0), (30.0, 34.0, -2.0), (35.0, 39.0, -2.0), (36.0, 40.0, -2.0)];
        let who = [0, 2, 2, 1, 0];
        let both = |w: usize| if w == 0 { vec![0, 1] } else { vec![who[w]] };
        let run = |height_offset: bool| {
            let p = WorldTrackerParams { sigma_p: 0.02, height_offset, ..WorldTrackerParams::default() };
            let mut w = WorldTracker::default();
            let mut owners: [Vec<u64>; 3] = Default::default();
            for k in 0..=400 {
                let t = 0.1 * k as f64;
                let which: Vec<(usize, f64)> = (0..windows.len())
                    .filter(|&w| (windows[w].0..=windows[w].1).contains(&t))
                    .flat_map(|w| both(w).into_iter().map(move |i| (i, windows[w].2)))
                    .collect();
                let fixes: Vec<GroundFix> = which
                    .iter()
                    .map(|&(i, j)| {
                        let z = victims[i] + Vector2::new(j, 0.0) * b;
                        let level = Matrix2::identity() * 0.09;
                        GroundFix {
                            height_jacobian_ne: [j, 0.0],
                            height_var_m2: 4.0,
                            level_cov_ne_m2: level,
                            cov_ne_m2: level + Matrix2::new(j * j, 0.0, 0.0, 0.0) * 4.0,
                            ..fix(&frame, z.x, z.y, SimTime::from_secs_f64(t), 0.3)
                        }
                    })
                    .collect();
                for ((i, _), id) in which.into_iter().zip(w.update(SimTime::from_secs_f64(t), &fixes, &p)) {
                    owners[i].push(id);
                }
            }
            (owners, w.victims(&p), w.tracks()[0].x[4])
        };
        let one_track = |o: &Vec<u64>| o.iter().all(|id| *id == o[0]);
        let (owners, seen, offset) = run(true);
        assert!(owners.iter().all(one_track), "{owners:?}");
        assert_eq!(seen.len(), 3, "{seen:?}");
        for (i, v) in victims.iter().enumerate() {
            let track = seen.iter().find(|t| t.id == owners[i][0]).expect("its track");
            let error = haversine_m(&track.position, &frame.lla_from_ned(&Vector3::new(v.x, v.y, 0.0)));
            assert!(error < 0.3, "victim {i}: {error} m off");
        }
        assert!((offset - b).abs() < 0.1, "the height offset {offset}");
        let (owners, _, _) = run(false);
        assert!(owners[1].contains(&owners[0][0]), "the thesis's four states: {owners:?}");
    }

    #[test]
    fn a_drifting_victim_stays_one_track_through_a_gap_and_its_drift_is_estimated() {
        let frame = LocalFrame::new(Lla::from_deg(38.67, -9.16, 0.0));
        // A current changes slowly: 0.02 m/s^(3/2) (the shipwreck scenario's value).
        let p = WorldTrackerParams { sigma_p: 0.02, ..WorldTrackerParams::default() };
        let mut w = WorldTracker::default();
        // Two victims 6 m apart drifting at 0.3 m/s east; measured at 10 Hz with 0.8 m of
        // noise (a fixed pseudo-random sequence), and not at all from 20 s to 40 s.
        let mut s = 12345u64;
        let mut noise = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.8 * 12f64.sqrt()
        };
        for k in 0..600u64 {
            let t = k as f64 * 0.1;
            if (20.0..40.0).contains(&t) {
                continue;
            }
            let time = SimTime((t * 1e9) as u64);
            let fixes: Vec<GroundFix> =
                [0.0, 6.0].iter().map(|&n0| fix(&frame, n0 + noise(), 0.3 * t + noise(), time, 0.8)).collect();
            w.update(time, &fixes, &p);
        }
        let v = w.victims(&p);
        assert_eq!(v.len(), 2, "{v:#?}");
        for victim in &v {
            assert!(victim.confirmed);
            assert!((victim.velocity_ne_mps[1] - 0.3).abs() < 0.1, "{:?}", victim.velocity_ne_mps);
            assert!(victim.velocity_ne_mps[0].abs() < 0.1, "{:?}", victim.velocity_ne_mps);
        }
    }

    /// A track is reported once one of its points peaked at `minimum_peak_counts`: dim
    /// points start and feed it before that, and a sun-warmed plank that never gets as hot
    /// as a face stays unreported however often it is seen.
    #[test]
    fn a_track_is_reported_only_once_seen_as_hot_as_a_person() {
        let frame = LocalFrame::new(Lla::from_deg(38.67, -9.16, 0.0));
        let p = WorldTrackerParams { minimum_peak_counts: 4620, ..WorldTrackerParams::default() };
        let mut w = WorldTracker::default();
        let at = |k: u64| SimTime(k * 100_000_000);
        let point = |n: f64, k: u64, peak: u16| GroundFix { peak_counts: peak, ..fix(&frame, n, 0.0, at(k), 0.5) };
        for k in 0..20 {
            let peak = if k == 12 { 4700 } else { 4450 };
            w.update(at(k), &[point(0.0, k, peak), point(20.0, k, 4550)], &p);
            let v = w.victims(&p);
            assert_eq!(v.len(), 2);
            assert_eq!(v[0].confirmed, k >= 12, "frame {k}: {:?}", v[0]);
            assert!(!v[1].confirmed, "the plank at frame {k}");
        }
        let v = w.victims(&p);
        assert_eq!((v[0].peak_counts, v[1].peak_counts, v[1].updates), (4700, 4550, 20));
        let off = WorldTrackerParams { minimum_peak_counts: 0, ..p };
        assert!(w.victims(&off).iter().all(|v| v.confirmed), "0: the thesis's tracker, no such test");
        let capped = WorldTrackerParams { maximum_peak_counts: 6000, ..p };
        let engine = w.update(at(20), &[point(0.3, 20, 7100), point(40.0, 20, 7100)], &capped);
        assert_eq!(engine, vec![0, 0], "an engine is neither a victim's point nor a new track");
        assert_eq!(w.victims(&p).len(), 2);
    }

    /// A victim seen for 3 s at 0.1 m/s, then lost for 40 s while the current took it 9 m
    /// farther than that speed says (its drift seen on so short a pass is poor): with
    /// `maximum_speed_mps` its track's gate widens with the time it could have drifted, and
    /// the same track takes it back (its drift then known from both passes); without, it
    /// becomes a new track. A point farther than the victim could have gone is never taken.
    #[test]
    fn a_lost_track_takes_its_victim_back_within_the_distance_it_could_have_drifted() {
        let frame = LocalFrame::new(Lla::from_deg(38.67, -9.16, 0.0));
        let at = |t: f64| SimTime((t * 1e9).round() as u64);
        let run = |p: &WorldTrackerParams, east_at_43_s: &[f64]| {
            let mut w = WorldTracker::default();
            for k in 0..30 {
                let t = k as f64 * 0.1;
                w.update(at(t), &[fix(&frame, 0.0, 0.1 * t, at(t), 0.5)], p);
            }
            let points: Vec<GroundFix> = east_at_43_s.iter().map(|&e| fix(&frame, 0.0, e, at(43.0), 0.5)).collect();
            w.update(at(43.0), &points, p)
        };
        let p = WorldTrackerParams { sigma_p: 0.02, maximum_speed_mps: 0.6, ..WorldTrackerParams::default() };
        assert_eq!(run(&p, &[12.9]), vec![1], "back to its track");
        assert_eq!(run(&p, &[40.0]), vec![2], "40 m in 40 s is not a drifting victim");
        assert_eq!(run(&p, &[12.9, 17.0]), vec![2, 3], "two in the widened gate: a cluster, not guessed");
        let thesis = WorldTrackerParams { maximum_speed_mps: 0.0, ..p };
        let sigma_v = {
            let mut w = WorldTracker::default();
            for k in 0..30 {
                let t = k as f64 * 0.1;
                w.update(at(t), &[fix(&frame, 0.0, 0.1 * t, at(t), 0.5)], &thesis);
            }
            w.tracks()[0].p[(3, 3)].sqrt()
        };
        assert!(sigma_v * 40.0 * 3.0 > 9.0, "the miss is inside its 3 sigmas: {sigma_v}");
        assert_eq!(run(&thesis, &[12.9]), vec![2], "a new track without the speed bound");
    }

    /// More tracks than the joint state holds: it stays at its size, the tracks seen
    /// longest ago leave it, and one of them that takes a point again comes back into it
    /// as the same track, its position kept.
    #[test]
    fn tracks_beyond_the_joint_states_size_leave_it_and_come_back() {
        let frame = LocalFrame::new(Lla::from_deg(38.67, -9.16, 0.0));
        let p = WorldTrackerParams { height_offset: true, height_offset_sigma_m: 0.5, ..WorldTrackerParams::default() };
        let mut w = WorldTracker::default();
        let at = |k: usize| SimTime::from_secs_f64(0.1 * k as f64);
        let n = MAX_JOINT_TRACKS + 4;
        for k in 0..n {
            let mut f = fix(&frame, 0.0, 20.0 * k as f64, at(k), 0.5);
            f.height_jacobian_ne = [1.0, 0.0];
            assert_eq!(w.update(at(k), &[f], &p), vec![k as u64 + 1]);
        }
        assert_eq!(w.x.len(), 1 + 4 * MAX_JOINT_TRACKS);
        assert_eq!(w.tracks().iter().filter(|t| t.slot.is_none()).count(), 4);
        assert_eq!(w.tracks()[0].slot, None, "the first, seen longest ago, left it");
        let again = fix(&frame, 0.2, 0.0, at(n), 0.5);
        assert_eq!(w.update(at(n), &[again], &p), vec![1], "the same track");
        assert!(w.tracks()[0].slot.is_some() && w.tracks()[4].slot.is_none());
        assert_eq!((w.x.len(), w.tracks()[0].updates), (1 + 4 * MAX_JOINT_TRACKS, 2));
        let v = w.victims(&p)[0];
        assert!(haversine_m(&v.position, &frame.lla_from_ned(&Vector3::new(0.1, 0.0, 0.0))) < 0.3, "{v:?}");
    }

    #[test]
    fn a_point_outside_the_gate_starts_a_new_track() {
        let frame = LocalFrame::new(Lla::from_deg(38.67, -9.16, 0.0));
        let p = WorldTrackerParams::default();
        let mut w = WorldTracker::default();
        let a = w.update(SimTime(0), &[fix(&frame, 0.0, 0.0, SimTime(0), 1.0)], &p);
        let b = w.update(SimTime(1_000_000_000), &[fix(&frame, 10.0, 0.0, SimTime(1_000_000_000), 1.0)], &p);
        let c = w.update(SimTime(2_000_000_000), &[fix(&frame, 0.5, 0.0, SimTime(2_000_000_000), 1.0)], &p);
        assert_eq!((a, b, c), (vec![1], vec![2], vec![1]));
        assert!(w.victims(&p).iter().all(|v| !v.confirmed), "two points each are not yet a victim");
    }
}
