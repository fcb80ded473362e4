//! Flying: each mode's target (a velocity for the cascade, or a direct attitude and
//! throttle in STABILIZE and ALT_HOLD), the cascade to attitude, rates and motors, the
//! landed and on-the-ground logic, and hover-thrust learning.

use super::guided::GuidedTarget;
use super::land::LandDetector;
use super::missions::{NavCmd, RtlPhase};
use super::{Autopilot, wrap};
use crate::control::{accel_to_attitude, mix_quad_x, sqrt_controller};
use crate::estimator::NavSolution;
use crate::params::id;
use mavlink::dialects::ardupilotmega::MavSeverity;
use mavwire::CopterMode;
use msgs::SimDuration;
use msgs::state::MotorCommands;
use nalgebra::{UnitQuaternion, Vector3};

/// Stick positions: roll, pitch, yaw -1..1, throttle 0..1.
#[derive(Debug, Clone, Copy)]
pub(super) struct Sticks {
    roll: f64,
    pitch: f64,
    throttle: f64,
    yaw: f64,
}

/// What a mode asks of the cascade.
#[derive(Debug, Clone, Copy, Default)]
struct ModeOutput {
    /// A velocity target, NED m/s.
    velocity: Option<Vector3<f64>>,
    /// A direct attitude and thrust (STABILIZE, ALT_HOLD).
    manual: Option<(UnitQuaternion<f64>, f64)>,
    /// The pilot's yaw rate, rad/s.
    yaw_rate: f64,
    /// A descent to land is wanted (the land detector listens).
    landing: bool,
}

fn stick_climb(throttle: f64, up: f64, dn: f64) -> f64 {
    // Dead band around mid stick; NED: negative is up.
    let x = (throttle - 0.5) * 2.0;
    if x.abs() < 0.1 {
        0.0
    } else if x > 0.0 {
        -(x - 0.1) / 0.9 * up
    } else {
        -(x + 0.1) / 0.9 * dn
    }
}

impl Autopilot {
    /// True while an RC override is fresh (RC_OVERRIDE_TIME).
    pub(super) fn rc_active(&self) -> bool {
        let timeout = self.params.at(id::RC_OVERRIDE_TIME) as f64;
        match self.rc.at {
            Some(at) => timeout < 0.0 || self.since_s(at) < timeout,
            None => false,
        }
    }

    /// Without RC input the sticks read centred, and the throttle reads low in STABILIZE
    /// and centred elsewhere.
    fn sticks(&self) -> Sticks {
        if !self.rc_active() {
            let throttle = if self.mode == CopterMode::Stabilize { 0.0 } else { 0.5 };
            return Sticks { roll: 0.0, pitch: 0.0, throttle, yaw: 0.0 };
        }
        let n = |v: u16| ((v as f64 - 1500.0) / 500.0).clamp(-1.0, 1.0);
        let dz = |x: f64| if x.abs() < 0.05 { 0.0 } else { x };
        Sticks {
            roll: dz(n(self.rc.ch[0])),
            pitch: dz(n(self.rc.ch[1])),
            throttle: ((self.rc.ch[2] as f64 - 1000.0) / 1000.0).clamp(0.0, 1.0),
            yaw: dz(n(self.rc.ch[3])),
        }
    }

    fn wp_speed(&self) -> f64 {
        self.speed_override_mps.unwrap_or(self.params.at(id::WPNAV_SPEED) as f64 / 100.0)
    }

    /// The pilot's climb and descent limits, m/s.
    fn pilot_speeds(&self) -> (f64, f64) {
        let up = self.params.at(id::PILOT_SPEED_UP) as f64 / 100.0;
        let dn = match self.params.at(id::PILOT_SPEED_DN) {
            v if v > 0.0 => v as f64 / 100.0,
            _ => up,
        };
        (up, dn)
    }

    /// Velocity target to reach `target` (NED) with the waypoint speed limits.
    fn pos_to_vel(&self, nav: &NavSolution, target: &Vector3<f64>, max_xy: f64) -> Vector3<f64> {
        let p = &self.params;
        let e = target - nav.p_in_ned;
        // A second wall behind the request checks: a target that is not a number (or an
        // estimate that is not) holds still instead of reaching the controllers.
        if !e.iter().all(|x| x.is_finite()) {
            return Vector3::zeros();
        }
        let exy = Vector3::new(e.x, e.y, 0.0);
        let d = exy.norm();
        let accel = p.at(id::WPNAV_ACCEL) as f64 / 100.0;
        let vxy = if d > 1e-6 {
            exy / d * sqrt_controller(d, p.at(id::PSC_POSXY_P) as f64, accel).min(max_xy)
        } else {
            Vector3::zeros()
        };
        let up = p.at(id::WPNAV_SPEED_UP) as f64 / 100.0;
        let dn = p.at(id::WPNAV_SPEED_DN) as f64 / 100.0;
        let vz = sqrt_controller(e.z, p.at(id::PSC_POSZ_P) as f64, 2.5).clamp(-up, dn);
        Vector3::new(vxy.x, vxy.y, vz)
    }

    /// Velocity target along the straight leg `origin -> dest` (ArduPilot's WPNAV keeps to the
    /// line between waypoints): an along-track speed that decelerates into `dest` at
    /// WPNAV_ACCEL, plus a correction towards the closest point of the line.
    fn track_to_vel(&self, nav: &NavSolution, origin: &Vector3<f64>, dest: &Vector3<f64>, max_xy: f64) -> Vector3<f64> {
        let seg = dest - origin;
        let len = seg.norm();
        if !len.is_finite() || len < 0.5 {
            return self.pos_to_vel(nav, dest, max_xy);
        }
        let u = seg / len;
        let along = (nav.p_in_ned - origin).dot(&u).clamp(0.0, len);
        let closest = origin + u * along;
        let p = &self.params;
        let accel = p.at(id::WPNAV_ACCEL) as f64 / 100.0;
        let up = p.at(id::WPNAV_SPEED_UP) as f64 / 100.0;
        let dn = p.at(id::WPNAV_SPEED_DN) as f64 / 100.0;
        // Largest along-track speed that respects the horizontal and vertical limits.
        let uxy = u.xy().norm();
        let mut vmax = if uxy > 1e-6 { max_xy / uxy } else { f64::INFINITY };
        if u.z > 1e-6 {
            vmax = vmax.min(dn / u.z);
        } else if u.z < -1e-6 {
            vmax = vmax.min(up / -u.z);
        }
        let remaining = (dest - nav.p_in_ned).dot(&u).max(0.0);
        let speed = sqrt_controller(remaining, p.at(id::PSC_POSXY_P) as f64, accel).min(vmax);
        let cross = self.pos_to_vel(nav, &closest, max_xy);
        // The cross-track part only corrects sideways: drop its component along the track.
        let cross = cross - u * cross.dot(&u);
        let mut v = u * speed + cross;
        if remaining < 0.5 {
            v = self.pos_to_vel(nav, dest, max_xy);
        }
        v
    }

    /// Turns towards `target` (WP_YAW_BEHAVIOR 1), once it is far enough that estimate
    /// noise cannot swing the bearing around.
    fn face(&mut self, nav: &NavSolution, target: &Vector3<f64>) {
        if self.params.at(id::WP_YAW_BEHAVIOR) < 0.5 {
            return;
        }
        let d = target - nav.p_in_ned;
        if d.x.hypot(d.y) > 5.0 {
            self.yaw_target = d.y.atan2(d.x);
        }
    }

    /// Descent speed for landing: LAND_SPEED_HIGH above LAND_ALT_LOW, LAND_SPEED below.
    fn land_speed(&self, nav: &NavSolution) -> f64 {
        let p = &self.params;
        let alt = self.home_z(nav) - nav.p_in_ned.z;
        let high = match p.at(id::LAND_SPEED_HIGH) {
            v if v > 0.0 => v as f64 / 100.0,
            _ => p.at(id::WPNAV_SPEED_DN) as f64 / 100.0,
        };
        if alt > p.at(id::LAND_ALT_LOW) as f64 / 100.0 { high } else { p.at(id::LAND_SPEED) as f64 / 100.0 }
    }

    /// One loop of flight: the mode's target, the cascade, the land detector, the ground
    /// idle, hover learning and the mixer.
    pub(super) fn fly(&mut self, nav: &NavSolution, dt_s: f64) -> MotorCommands {
        let yaw_now = nav.ned_from_body.euler_angles().2;
        let out = self.mode_output(nav, dt_s);
        let hover = self.params.at(id::MOT_THST_HOVER) as f64;
        let (q_target, thrust) = match out.manual {
            Some(m) => m,
            None => self.velocity_cascade(nav, out.velocity.unwrap_or_default(), hover, dt_s),
        };
        if let Some(cmd) = self.land_detection(nav, out.landing, thrust, hover, dt_s) {
            return cmd;
        }
        if self.landed
            && let Some(cmd) = self.on_the_ground(nav, thrust, hover, yaw_now, dt_s)
        {
            return cmd;
        }
        if !self.landed {
            self.idle_landed_s = 0.0;
        }
        // Hover learning: steady, near-level flight.
        if !self.landed && nav.v_in_ned.z.abs() < 0.3 && out.manual.is_none() {
            let tilt = (nav.ned_from_body * Vector3::z()).z.clamp(0.5, 1.0);
            let learned = (hover + (thrust * tilt - hover) * dt_s / 10.0).clamp(0.125, 0.6875);
            let _ = self.params.set_at(id::MOT_THST_HOVER, learned as f32);
        }
        self.thrust = thrust;
        // ArduCopter's "land complete maybe": a descent is wanted, the vehicle has stopped
        // descending and the thrust is well under hover: it stands on its legs and the land
        // detector has not confirmed yet. The rate integrators are cleared and held: the
        // ground keeps the vehicle from turning, so they would wind up against it (a 0.2 deg
        // attitude error did, to a 35% motor difference in 1.5 s) and tip it over (2 of 40
        // seeds of open_sky did, and still counted as landed).
        let touchdown_suspected = out.landing && nav.v_in_ned.z.abs() < 0.2 && thrust < 0.8 * hover;
        if touchdown_suspected {
            self.rate.reset();
        }
        let w_target = self.att.update(&self.params, &nav.ned_from_body, &q_target, out.yaw_rate);
        let hold = self.landed || touchdown_suspected;
        let rpy = self.rate.update(&self.params, &w_target, &nav.omega_in_body_rad_s, dt_s, hold);
        MotorCommands { throttle: mix_quad_x(thrust, &rpy, self.params.at(id::MOT_SPIN_MIN) as f64) }
    }

    /// What the mode wants this loop.
    fn mode_output(&mut self, nav: &NavSolution, dt_s: f64) -> ModeOutput {
        let sticks = self.sticks();
        match self.mode {
            CopterMode::Stabilize | CopterMode::AltHold => self.manual_output(nav, &sticks, dt_s),
            CopterMode::Loiter => self.loiter_output(nav, &sticks, dt_s),
            CopterMode::Guided => {
                let v = self.guided_velocity(nav);
                ModeOutput { velocity: Some(v), landing: self.landed, ..Default::default() }
            }
            CopterMode::Auto | CopterMode::Rtl | CopterMode::Land => {
                let home = self.home.unwrap_or(nav.p_in_ned);
                let (v, landing) = self.auto_nav(nav, home, self.wp_speed());
                ModeOutput { velocity: Some(v), landing, ..Default::default() }
            }
        }
    }

    /// STABILIZE (throttle curve, mid stick = hover) and ALT_HOLD (climb rate from the
    /// throttle): attitude from the sticks.
    fn manual_output(&mut self, nav: &NavSolution, s: &Sticks, dt_s: f64) -> ModeOutput {
        let angle_max = (self.params.at(id::ANGLE_MAX) as f64 / 100.0).to_radians();
        let yaw_rate = s.yaw * 90f64.to_radians();
        self.yaw_target = wrap(self.yaw_target + yaw_rate * dt_s);
        let q = UnitQuaternion::from_euler_angles(s.roll * angle_max, -s.pitch * angle_max, self.yaw_target);
        let hover = self.params.at(id::MOT_THST_HOVER) as f64;
        if self.mode == CopterMode::Stabilize {
            let t = if s.throttle < 0.5 {
                s.throttle * 2.0 * hover
            } else {
                hover + (s.throttle - 0.5) * 2.0 * (1.0 - hover)
            };
            if s.throttle > 0.1 {
                self.landed = false;
            }
            // (The land detector listens in STABILIZE whatever the stick says.)
            return ModeOutput { manual: Some((q, t)), yaw_rate, ..Default::default() };
        }
        let (up, dn) = self.pilot_speeds();
        let vz = stick_climb(s.throttle, up, dn);
        // Hold horizontal attitude from the sticks; vertical from the climb rate.
        let target = Vector3::new(nav.v_in_ned.x, nav.v_in_ned.y, vz);
        let a = self.vel.update(&self.params, &target, &nav.v_in_ned, dt_s, self.landed);
        let g = self.cfg.gravity_mps2;
        let (_, t) = accel_to_attitude(&self.params, &Vector3::new(0.0, 0.0, a.z), self.yaw_target, hover, g);
        if vz < -0.1 {
            self.landed = false;
        }
        ModeOutput { manual: Some((q, t)), yaw_rate, landing: vz > 0.1, ..Default::default() }
    }

    /// LOITER: hold the position, the sticks fly it at up to LOIT_SPEED.
    fn loiter_output(&mut self, nav: &NavSolution, s: &Sticks, dt_s: f64) -> ModeOutput {
        let yaw_rate = s.yaw * 90f64.to_radians();
        self.yaw_target = wrap(self.yaw_target + yaw_rate * dt_s);
        let lspeed = self.params.at(id::LOIT_SPEED) as f64 / 100.0;
        let yaw_now = nav.ned_from_body.euler_angles().2;
        let (c, sn) = (yaw_now.cos(), yaw_now.sin());
        let fwd = s.pitch * -lspeed;
        let right = s.roll * lspeed;
        let (up, dn) = self.pilot_speeds();
        let climb = stick_climb(s.throttle, up, dn);
        if fwd != 0.0 || right != 0.0 {
            self.hold_p.x = nav.p_in_ned.x;
            self.hold_p.y = nav.p_in_ned.y;
        }
        if climb != 0.0 {
            self.hold_p.z = nav.p_in_ned.z;
        }
        let mut v = self.pos_to_vel(nav, &self.hold_p, lspeed);
        if fwd != 0.0 || right != 0.0 {
            v.x = c * fwd - sn * right;
            v.y = sn * fwd + c * right;
        }
        if climb != 0.0 {
            v.z = climb;
            if climb < -0.1 {
                self.landed = false;
            }
        }
        ModeOutput { velocity: Some(v), yaw_rate, landing: climb > 0.1, ..Default::default() }
    }

    /// GUIDED: the velocity towards the target.
    fn guided_velocity(&mut self, nav: &NavSolution) -> Vector3<f64> {
        let max_xy = self.wp_speed();
        match self.guided {
            GuidedTarget::Hold => self.pos_to_vel(nav, &self.hold_p, max_xy),
            GuidedTarget::Takeoff { z } => {
                let t = Vector3::new(self.hold_p.x, self.hold_p.y, z);
                if (nav.p_in_ned.z - z).abs() < 0.3 {
                    self.hold_p = t;
                    self.guided = GuidedTarget::Hold;
                    self.say(MavSeverity::MAV_SEVERITY_INFO, "Takeoff complete");
                }
                self.landed = false;
                self.pos_to_vel(nav, &t, max_xy)
            }
            GuidedTarget::Position { p: t, yaw } => {
                match yaw {
                    Some(y) => self.yaw_target = y,
                    None => self.face(nav, &t),
                }
                self.hold_p = t;
                self.pos_to_vel(nav, &t, max_xy)
            }
            GuidedTarget::Velocity { v, since, yaw } => {
                if let Some(y) = yaw {
                    self.yaw_target = y;
                }
                if self.elapsed(since, SimDuration::from_millis(3000)) {
                    self.hold_p = nav.p_in_ned;
                    self.guided = GuidedTarget::Hold;
                }
                self.hold_p = nav.p_in_ned;
                v
            }
        }
    }

    /// The velocity target shaped (no faster than WPNAV_ACCEL horizontally and 2.5 m/s^2
    /// vertically, so speed steps do not overshoot), then the velocity controller and the
    /// attitude and thrust it needs.
    fn velocity_cascade(
        &mut self,
        nav: &NavSolution,
        v_cmd: Vector3<f64>,
        hover: f64,
        dt_s: f64,
    ) -> (UnitQuaternion<f64>, f64) {
        let a_xy = self.params.at(id::WPNAV_ACCEL) as f64 / 100.0 * 2.0;
        let mut dv = v_cmd - self.v_shaped;
        let dxy = dv.xy().norm();
        if dxy > a_xy * dt_s {
            let k = a_xy * dt_s / dxy;
            dv.x *= k;
            dv.y *= k;
        }
        dv.z = dv.z.clamp(-2.5 * dt_s, 2.5 * dt_s);
        self.v_shaped += dv;
        if self.landed {
            self.v_shaped = nav.v_in_ned;
        }
        let v = self.v_shaped;
        let a = self.vel.update(&self.params, &v, &nav.v_in_ned, dt_s, self.landed);
        accel_to_attitude(&self.params, &a, self.yaw_target, hover, self.cfg.gravity_mps2)
    }

    /// The land detector. At touchdown in LAND, RTL and AUTO the vehicle disarms (and an
    /// AUTO landing item is reached): the motors stop.
    fn land_detection(
        &mut self,
        nav: &NavSolution,
        landing: bool,
        thrust: f64,
        hover: f64,
        dt_s: f64,
    ) -> Option<MotorCommands> {
        if self.landed {
            self.land_detector.reset();
        } else {
            let wanted = landing || self.mode == CopterMode::Stabilize;
            if self.land_detector.touchdown(wanted, nav.v_in_ned.into(), thrust, hover, dt_s) {
                self.landed = true;
                self.note("Landed".into());
                if matches!(self.mode, CopterMode::Land | CopterMode::Rtl | CopterMode::Auto) {
                    self.landing_item_reached();
                    self.armed = false;
                    self.say(MavSeverity::MAV_SEVERITY_INFO, "Disarming motors");
                    return Some(MotorCommands::default());
                }
            }
        }
        if self.landed && LandDetector::lifted_off(thrust, hover, nav.v_in_ned.z) {
            self.landed = false;
        }
        None
    }

    /// On the ground: idle, integrators cleared, auto-disarm after DISARM_DELAY; lift-off
    /// once the demanded thrust rises above idle (and, in ALT_HOLD and LOITER, the pilot
    /// moves the throttle).
    fn on_the_ground(
        &mut self,
        nav: &NavSolution,
        thrust: f64,
        hover: f64,
        yaw_now: f64,
        dt_s: f64,
    ) -> Option<MotorCommands> {
        self.vel.reset();
        self.rate.reset();
        self.idle_landed_s += dt_s;
        let delay = self.params.at(id::DISARM_DELAY) as f64;
        if delay > 0.0 && self.idle_landed_s > delay {
            self.armed = false;
            self.say(MavSeverity::MAV_SEVERITY_INFO, "Disarming motors (auto)");
            return Some(MotorCommands::default());
        }
        self.thrust = 0.0;
        let spin = self.params.at(id::MOT_SPIN_ARM) as f64;
        if thrust <= 0.9 * hover || (matches!(self.mode, CopterMode::AltHold | CopterMode::Loiter) && !self.rc_active())
        {
            self.hold_p.x = nav.p_in_ned.x;
            self.hold_p.y = nav.p_in_ned.y;
            self.yaw_target = yaw_now;
            return Some(MotorCommands { throttle: [spin; 4] });
        }
        None
    }

    /// Velocity target for AUTO, RTL and LAND; also says whether descent to land is wanted.
    fn auto_nav(&mut self, nav: &NavSolution, home: Vector3<f64>, max_xy: f64) -> (Vector3<f64>, bool) {
        match self.nav_cmd {
            NavCmd::None | NavCmd::Done => (self.pos_to_vel(nav, &self.hold_p, max_xy), false),
            NavCmd::Takeoff { z } => {
                let t = Vector3::new(self.hold_p.x, self.hold_p.y, z);
                self.landed = false;
                if (nav.p_in_ned.z - z).abs() < 0.5 {
                    self.hold_p = t;
                    self.item_reached();
                }
                (self.pos_to_vel(nav, &t, max_xy), false)
            }
            NavCmd::Waypoint { origin, p, hold_s, accept_m, arrived } => {
                (self.waypoint_nav(nav, origin, p, hold_s, accept_m, arrived, max_xy), false)
            }
            NavCmd::LoiterTime { p: t, time_s, arrived } => {
                if arrived.is_none() {
                    self.face(nav, &t);
                }
                self.hold_p = t;
                let d = (t - nav.p_in_ned).norm();
                match arrived {
                    None if d <= self.params.at(id::WPNAV_RADIUS) as f64 / 100.0 => {
                        self.nav_cmd = NavCmd::LoiterTime { p: t, time_s, arrived: Some(self.now) }
                    }
                    Some(at) if self.since_s(at) >= time_s => self.item_reached(),
                    _ => {}
                }
                (self.pos_to_vel(nav, &t, max_xy), false)
            }
            NavCmd::Land { p: target } => self.land_nav(nav, target, max_xy),
            NavCmd::Rtl(phase) => self.rtl_nav(nav, home, phase, max_xy),
        }
    }

    /// A waypoint leg: along the line, then the hold.
    #[allow(clippy::too_many_arguments)]
    fn waypoint_nav(
        &mut self,
        nav: &NavSolution,
        origin: Vector3<f64>,
        t: Vector3<f64>,
        hold_s: f64,
        accept_m: f64,
        arrived: Option<msgs::SimTime>,
        max_xy: f64,
    ) -> Vector3<f64> {
        // Face along the leg (a steady heading even when the estimate wanders near the
        // waypoint); a leg shorter than 2 m keeps the heading.
        let leg = t - origin;
        if self.params.at(id::WP_YAW_BEHAVIOR) >= 0.5 && leg.xy().norm() > 2.0 && arrived.is_none() {
            self.yaw_target = leg.y.atan2(leg.x);
        }
        self.hold_p = t;
        let d = (t - nav.p_in_ned).norm();
        match arrived {
            None if d <= accept_m => {
                if hold_s <= 0.0 {
                    self.item_reached();
                } else {
                    self.nav_cmd = NavCmd::Waypoint { origin, p: t, hold_s, accept_m, arrived: Some(self.now) };
                }
            }
            Some(at) if self.since_s(at) >= hold_s => self.item_reached(),
            _ => {}
        }
        if arrived.is_some() { self.pos_to_vel(nav, &t, max_xy) } else { self.track_to_vel(nav, &origin, &t, max_xy) }
    }

    /// LAND: to the landing spot first (at the present altitude), then straight down.
    fn land_nav(&mut self, nav: &NavSolution, target: Option<Vector3<f64>>, max_xy: f64) -> (Vector3<f64>, bool) {
        let spot = target.unwrap_or(self.hold_p);
        let horiz = Vector3::new(spot.x - nav.p_in_ned.x, spot.y - nav.p_in_ned.y, 0.0);
        if target.is_some() && horiz.norm() > 1.0 {
            let t = Vector3::new(spot.x, spot.y, nav.p_in_ned.z.min(self.hold_p.z));
            self.face(nav, &t);
            return (self.pos_to_vel(nav, &t, max_xy), false);
        }
        self.hold_p = Vector3::new(spot.x, spot.y, nav.p_in_ned.z);
        let mut v = self.pos_to_vel(nav, &Vector3::new(spot.x, spot.y, nav.p_in_ned.z), max_xy);
        v.z = self.land_speed(nav);
        (v, true)
    }

    /// RTL: climb to RTL_ALT, return, loiter RTL_LOIT_TIME, then descend to RTL_ALT_FINAL
    /// or land.
    fn rtl_nav(&mut self, nav: &NavSolution, home: Vector3<f64>, phase: RtlPhase, max_xy: f64) -> (Vector3<f64>, bool) {
        let rtl_alt = self.params.at(id::RTL_ALT) as f64 / 100.0;
        let speed = match self.params.at(id::RTL_SPEED) {
            v if v > 0.0 => v as f64 / 100.0,
            _ => max_xy,
        };
        let z_ret = (home.z - rtl_alt).min(nav.p_in_ned.z.min(self.hold_p.z));
        let over_home = Vector3::new(home.x, home.y, self.hold_p.z);
        match phase {
            RtlPhase::Climb => {
                let t = Vector3::new(self.hold_p.x, self.hold_p.y, z_ret);
                self.hold_p.z = z_ret;
                if nav.p_in_ned.z - z_ret < 0.5 {
                    self.nav_cmd = NavCmd::Rtl(RtlPhase::Return);
                }
                (self.pos_to_vel(nav, &t, speed), false)
            }
            RtlPhase::Return => {
                self.face(nav, &over_home);
                if (over_home - nav.p_in_ned).xy().norm() < 1.0 {
                    self.nav_cmd = NavCmd::Rtl(RtlPhase::Loiter(self.now));
                }
                (self.pos_to_vel(nav, &over_home, speed), false)
            }
            RtlPhase::Loiter(since) => {
                if self.since_s(since) * 1000.0 >= self.params.at(id::RTL_LOIT_TIME) as f64 {
                    let descend = self.params.at(id::RTL_ALT_FINAL) > 0.0;
                    self.nav_cmd = NavCmd::Rtl(if descend { RtlPhase::Descend } else { RtlPhase::Land });
                }
                (self.pos_to_vel(nav, &over_home, speed), false)
            }
            RtlPhase::Descend => {
                let t = Vector3::new(home.x, home.y, home.z - self.params.at(id::RTL_ALT_FINAL) as f64 / 100.0);
                (self.pos_to_vel(nav, &t, speed), false)
            }
            RtlPhase::Land => {
                let mut v = self.pos_to_vel(nav, &Vector3::new(home.x, home.y, nav.p_in_ned.z), speed);
                v.z = self.land_speed(nav);
                (v, true)
            }
        }
    }
}
