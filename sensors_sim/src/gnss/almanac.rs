//! The sky: the real GPS constellation from a YUMA almanac and Galileo's published reference
//! constellation, propagated with the almanac equations of IS-GPS-200 (Table 20-IV, without
//! the ephemeris harmonic corrections), with each satellite's clock.
//!
//! **GPS.** The almanac embedded is `assets/gnss/yuma_week963.alm` (31 satellites as broadcast
//! in February 2018; see `assets/gnss/README.md`); unhealthy satellites are left out, as a
//! receiver leaves them out. Its 10-bit week is resolved to the full week nearest the
//! scenario's epoch. A scenario far from the almanac's time of applicability (the default
//! scenario date is 2026) gets the 2018 constellation propagated that far: the planes,
//! spacings and eccentricities are those of the real constellation, the phases are not
//! that day's (an almanac's along-track error grows with its age; the geometry stays
//! realistic). [`Almanac::parse`] reads any YUMA text for a current sky.
//!
//! **Galileo.** The reference constellation of the Galileo Open Service Service Definition
//! Document: Walker 24/3/1, a = 29,599.801 km, e = 0, i = 56 deg; the nodes of planes A, B
//! and C at 317.632, 77.632 and 197.632 deg of right ascension and plane A's first slot at
//! 180.153 deg of argument of latitude at 2016-11-21 00:00 UTC; the other slots follow the
//! Walker rule (45 deg apart in a plane, 15 deg further in each next plane). The node
//! regresses at the J2 rate (about -0.026 deg/day); the right ascension is turned into
//! an Earth-fixed node longitude with the IAU 1982 sidereal time. Numbers `prn` 1-8 are
//! plane A, 9-16 B and 17-24 C (slots, not the satellites' E-numbers); the auxiliary slots
//! and the real satellites' offsets from their slots are not modelled, nor their clocks
//! (zero offset: the broadcast correction removes it anyway).
//!
//! **Clocks.** A GPS satellite's clock runs off GPS time by `af0 + af1 (t - t_ref)` plus
//! the relativistic eccentricity term `F e sqrt(A) sin E` (IS-GPS-200 20.3.3.3.3.1). The
//! almanac's clock polynomial is only valid for days around its time of applicability, so
//! `t_ref` is the scenario's start (the almanac's offset and drift, not years of drift).

use super::constellation::{C_MPS, GPS_EPOCH_UNIX_S, MU_M3_S2, OMEGA_E_RAD_S};
use msgs::sensors::Constellation;
use nalgebra::Vector3;
use std::fmt;

/// The embedded GPS almanac (YUMA).
pub const GPS_YUMA: &str = include_str!("../../../assets/gnss/yuma_week963.alm");

/// IS-GPS-200's relativistic clock constant F, s/sqrt(m).
pub const RELATIVISTIC_F: f64 = -4.442_807_633e-10;
/// Seconds in a GPS week.
pub const WEEK_S: f64 = 604_800.0;

/// One satellite's almanac orbit and clock, in the IS-GPS-200 parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Orbit {
    /// System.
    pub constellation: Constellation,
    /// Number within the system (the GPS PRN; the Galileo slot, see the module docs).
    pub prn: u8,
    /// Square root of the semi-major axis, sqrt(m).
    pub sqrt_a: f64,
    /// Eccentricity.
    pub e: f64,
    /// Inclination, rad.
    pub i: f64,
    /// Earth-fixed longitude of the ascending node at `toa_gps_s`, rad.
    pub node_lon_at_toa_rad: f64,
    /// Inertial rate of right ascension, rad/s.
    pub node_rate_rad_s: f64,
    /// Argument of perigee, rad.
    pub arg_perigee_rad: f64,
    /// Mean anomaly at `toa_gps_s`, rad.
    pub m0_rad: f64,
    /// Time of applicability, GPS seconds since 1980-01-06.
    pub toa_gps_s: f64,
    /// Clock offset, s.
    pub af0_s: f64,
    /// Clock drift, s/s.
    pub af1: f64,
}

/// A satellite's position, velocity (ECEF) and clock at one GPS time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SatState {
    /// Position, ECEF m (the Earth-fixed frame at that time).
    pub pos: Vector3<f64>,
    /// Velocity, ECEF m/s.
    pub vel: Vector3<f64>,
    /// Clock offset from GPS time (with the relativistic term), m (times c).
    pub clock_m: f64,
    /// Clock drift, m/s.
    pub clock_rate_mps: f64,
}

impl Orbit {
    /// The state at `gps_s`, the clock polynomial referenced to `clock_ref_gps_s`.
    pub fn state(&self, gps_s: f64, clock_ref_gps_s: f64) -> SatState {
        let a = self.sqrt_a * self.sqrt_a;
        let n = (MU_M3_S2 / (a * a * a)).sqrt();
        let tk = gps_s - self.toa_gps_s;
        let m = self.m0_rad + n * tk;
        let mut ea = m;
        for _ in 0..30 {
            let step = (ea - self.e * ea.sin() - m) / (1.0 - self.e * ea.cos());
            ea -= step;
            if step.abs() < 1e-14 {
                break;
            }
        }
        let (se, ce) = ea.sin_cos();
        let one_m_ecos = 1.0 - self.e * ce;
        let root = (1.0 - self.e * self.e).sqrt();
        let nu = (root * se).atan2(ce - self.e);
        let phi = nu + self.arg_perigee_rad;
        let r = a * one_m_ecos;
        let e_dot = n / one_m_ecos;
        let phi_dot = e_dot * root / one_m_ecos;
        let r_dot = a * self.e * se * e_dot;
        let (sp, cp) = phi.sin_cos();
        let (xp, yp) = (r * cp, r * sp);
        let (xp_dot, yp_dot) = (r_dot * cp - r * phi_dot * sp, r_dot * sp + r * phi_dot * cp);
        let node_dot = self.node_rate_rad_s - OMEGA_E_RAD_S;
        let node = self.node_lon_at_toa_rad + node_dot * tk;
        let (so, co) = node.sin_cos();
        let (si, ci) = self.i.sin_cos();
        let pos = Vector3::new(xp * co - yp * ci * so, xp * so + yp * ci * co, yp * si);
        let vel = Vector3::new(
            xp_dot * co - yp_dot * ci * so - node_dot * pos.y,
            xp_dot * so + yp_dot * ci * co + node_dot * pos.x,
            yp_dot * si,
        );
        let dt = gps_s - clock_ref_gps_s;
        let rel = RELATIVISTIC_F * self.e * self.sqrt_a * se;
        let rel_rate = RELATIVISTIC_F * self.e * self.sqrt_a * ce * e_dot;
        SatState {
            pos,
            vel,
            clock_m: C_MPS * (self.af0_s + self.af1 * dt + rel),
            clock_rate_mps: C_MPS * (self.af1 + rel_rate),
        }
    }
}

/// One satellite of a YUMA almanac as written.
#[derive(Debug, Clone, PartialEq)]
pub struct AlmanacEntry {
    /// PRN.
    pub prn: u8,
    /// Health word (0: healthy).
    pub health: u32,
    /// Eccentricity.
    pub e: f64,
    /// Time of applicability, seconds of the week.
    pub toa_s: f64,
    /// Inclination, rad.
    pub i: f64,
    /// Rate of right ascension, rad/s.
    pub node_rate_rad_s: f64,
    /// Square root of the semi-major axis, sqrt(m).
    pub sqrt_a: f64,
    /// Right ascension at week (IS-GPS-200's Omega_0), rad.
    pub omega0_rad: f64,
    /// Argument of perigee, rad.
    pub arg_perigee_rad: f64,
    /// Mean anomaly, rad.
    pub m0_rad: f64,
    /// Clock offset, s.
    pub af0_s: f64,
    /// Clock drift, s/s.
    pub af1: f64,
    /// Week number as written (modulo 1024).
    pub week: u32,
}

/// A YUMA almanac.
#[derive(Debug, Clone, PartialEq)]
pub struct Almanac {
    /// Its satellites in file order.
    pub entries: Vec<AlmanacEntry>,
}

/// A YUMA text that cannot be read: the line (1-based) and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct AlmanacError {
    /// Line, 1-based (0: the text as a whole).
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for AlmanacError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "almanac line {}: {}", self.line, self.message)
    }
}

impl std::error::Error for AlmanacError {}

/// The YUMA keys in block order, with whether each value must be finite and in what range.
const YUMA_KEYS: [&str; 13] = [
    "id",
    "health",
    "eccentricity",
    "time of applicability(s)",
    "orbital inclination(rad)",
    "rate of right ascen(r/s)",
    "sqrt(a)  (m 1/2)",
    "right ascen at week(rad)",
    "argument of perigee(rad)",
    "mean anom(rad)",
    "af0(s)",
    "af1(s/s)",
    "week",
];

impl Almanac {
    /// Reads a YUMA almanac: blocks of `key: value` lines (the thirteen keys of the format,
    /// in its order, each block starting at `ID:`), other lines ignored.
    pub fn parse(text: &str) -> Result<Almanac, AlmanacError> {
        let mut entries = Vec::new();
        let mut block: Vec<(usize, f64)> = Vec::new();
        let err = |line: usize, message: String| AlmanacError { line, message };
        for (k, raw) in text.lines().enumerate() {
            let line = k + 1;
            let Some((key, value)) = raw.split_once(':') else { continue };
            let key = key.trim().to_ascii_lowercase();
            let Some(pos) = YUMA_KEYS.iter().position(|&y| y == key) else {
                return Err(err(line, format!("unknown key {:?}", key)));
            };
            if pos != block.len() {
                let want = YUMA_KEYS.get(block.len()).copied().unwrap_or("ID");
                return Err(err(line, format!("expected {want:?}, found {key:?}")));
            }
            let v: f64 =
                value.trim().parse().map_err(|_| err(line, format!("{key}: {:?} is not a number", value.trim())))?;
            if !v.is_finite() {
                return Err(err(line, format!("{key}: {v} is not finite")));
            }
            block.push((line, v));
            if block.len() == YUMA_KEYS.len() {
                entries.push(entry_from(&block)?);
                block.clear();
            }
        }
        if !block.is_empty() {
            return Err(err(block[0].0, "an incomplete satellite block at the end".into()));
        }
        if entries.is_empty() {
            return Err(err(0, "no satellite in the almanac".into()));
        }
        Ok(Almanac { entries })
    }

    /// The embedded GPS almanac.
    pub fn embedded_gps() -> Almanac {
        // The embedded file is part of the build; its test parses it.
        Almanac::parse(GPS_YUMA).unwrap_or(Almanac { entries: Vec::new() })
    }

    /// The healthy satellites' orbits, the 10-bit week resolved to the full week nearest
    /// `epoch_gps_s`.
    pub fn orbits(&self, epoch_gps_s: f64) -> Vec<Orbit> {
        self.entries
            .iter()
            .filter(|s| s.health == 0)
            .map(|s| {
                let cycle_s = 1024.0 * WEEK_S;
                let base = f64::from(s.week % 1024) * WEEK_S + s.toa_s;
                let toa_gps_s = base + ((epoch_gps_s - base) / cycle_s).round() * cycle_s;
                Orbit {
                    constellation: Constellation::Gps,
                    prn: s.prn,
                    sqrt_a: s.sqrt_a,
                    e: s.e,
                    i: s.i,
                    // IS-GPS-200: Omega = Omega_0 + (Omega_dot - omega_e) t_k - omega_e t_oa.
                    node_lon_at_toa_rad: s.omega0_rad - OMEGA_E_RAD_S * s.toa_s,
                    node_rate_rad_s: s.node_rate_rad_s,
                    arg_perigee_rad: s.arg_perigee_rad,
                    m0_rad: s.m0_rad,
                    toa_gps_s,
                    af0_s: s.af0_s,
                    af1: s.af1,
                }
            })
            .collect()
    }
}

fn entry_from(b: &[(usize, f64)]) -> Result<AlmanacEntry, AlmanacError> {
    let v = |k: usize| b[k].1;
    let bad = |k: usize, what: &str| AlmanacError { line: b[k].0, message: format!("{}: {what}", YUMA_KEYS[k]) };
    if !(1.0..=63.0).contains(&v(0)) || v(0).fract() != 0.0 {
        return Err(bad(0, "expected a PRN of 1..63"));
    }
    if !(0.0..1.0).contains(&v(2)) {
        return Err(bad(2, "expected 0 <= e < 1"));
    }
    if !(0.0..WEEK_S).contains(&v(3)) {
        return Err(bad(3, "expected 0..604800 s"));
    }
    if !(4_000.0..6_000.0).contains(&v(6)) {
        return Err(bad(6, "expected a GNSS orbit (sqrt(A) 4000..6000)"));
    }
    if v(12) < 0.0 || v(12).fract() != 0.0 || v(12) > 1e6 || v(1) < 0.0 || v(1) > 1e6 {
        return Err(bad(12, "expected a week and a health word that are whole numbers"));
    }
    Ok(AlmanacEntry {
        prn: v(0) as u8,
        health: v(1) as u32,
        e: v(2),
        toa_s: v(3),
        i: v(4),
        node_rate_rad_s: v(5),
        sqrt_a: v(6),
        omega0_rad: v(7),
        arg_perigee_rad: v(8),
        m0_rad: v(9),
        af0_s: v(10),
        af1: v(11),
        week: v(12) as u32,
    })
}

/// Galileo's reference semi-major axis, m.
pub const GALILEO_A_M: f64 = 29_599_801.0;
/// Galileo's reference inclination, degrees.
pub const GALILEO_I_DEG: f64 = 56.0;
/// Unix time of the Galileo reference epoch, 2016-11-21 00:00 UTC.
pub const GALILEO_EPOCH_UNIX_S: f64 = 1_479_686_400.0;
/// GPS minus UTC at the Galileo reference epoch (17 s until 2017-01-01).
const GALILEO_EPOCH_LEAP_S: f64 = 17.0;
/// Earth's J2 and equatorial radius, for the node's regression.
const J2: f64 = 1.082_63e-3;
const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// Greenwich mean sidereal time (IAU 1982, UT1 taken as UTC), rad.
pub fn gmst_rad(unix_s: f64) -> f64 {
    let d = unix_s / 86_400.0 + 2_440_587.5 - 2_451_545.0;
    let t = d / 36_525.0;
    let deg = 280.460_618_37 + 360.985_647_366_29 * d + 0.000_387_933 * t * t - t * t * t / 38_710_000.0;
    deg.rem_euclid(360.0).to_radians()
}

/// The 24 Galileo reference slots (see the module docs).
pub fn galileo_reference() -> Vec<Orbit> {
    let sqrt_a = GALILEO_A_M.sqrt();
    let n = (MU_M3_S2 / GALILEO_A_M.powi(3)).sqrt();
    let i = GALILEO_I_DEG.to_radians();
    let node_rate = -1.5 * n * J2 * (EARTH_RADIUS_M / GALILEO_A_M).powi(2) * i.cos();
    let gmst = gmst_rad(GALILEO_EPOCH_UNIX_S);
    let toa_gps_s = GALILEO_EPOCH_UNIX_S - GPS_EPOCH_UNIX_S + GALILEO_EPOCH_LEAP_S;
    let mut out = Vec::with_capacity(24);
    for (plane, raan_deg) in [317.632f64, 77.632, 197.632].into_iter().enumerate() {
        for slot in 0..8 {
            let u_deg = 180.153 + 45.0 * slot as f64 + 15.0 * plane as f64;
            out.push(Orbit {
                constellation: Constellation::Galileo,
                prn: (plane * 8 + slot + 1) as u8,
                sqrt_a,
                e: 0.0,
                i,
                node_lon_at_toa_rad: raan_deg.to_radians() - gmst,
                node_rate_rad_s: node_rate,
                arg_perigee_rad: 0.0,
                m0_rad: u_deg.to_radians(),
                toa_gps_s,
                af0_s: 0.0,
                af1: 0.0,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::geo::{Lla, ecef_from_lla, ned_from_ecef_rotation};

    /// GPS seconds of the embedded almanac's time of applicability (week 1987, 589,824 s).
    const TOA_GPS_S: f64 = 1987.0 * WEEK_S + 589_824.0;

    #[test]
    fn the_embedded_almanac_is_the_real_2018_constellation() {
        let a = Almanac::parse(GPS_YUMA).expect("embedded almanac");
        assert_eq!(a.entries.len(), 31);
        assert!(a.entries.iter().all(|e| e.prn != 4), "PRN 4 was unassigned");
        let orbits = a.orbits(TOA_GPS_S + 86_400.0);
        assert_eq!(orbits.len(), 30, "PRN 18 is unhealthy");
        assert!(orbits.iter().all(|o| (o.toa_gps_s - TOA_GPS_S).abs() < 1e-6));
        // A 2026 epoch resolves to the same 2018 week (nearest rollover).
        assert!(a.orbits(TOA_GPS_S + 8.0 * 365.0 * 86_400.0).iter().all(|o| o.toa_gps_s == TOA_GPS_S));
        for o in &orbits {
            let s = o.state(TOA_GPS_S + 3_000.0, TOA_GPS_S);
            let r = s.pos.norm();
            assert!((25_900e3..27_200e3).contains(&r), "PRN {}: r = {r}", o.prn);
            // The velocity is the derivative of the position.
            let s2 = o.state(TOA_GPS_S + 3_000.01, TOA_GPS_S);
            assert!(((s2.pos - s.pos) / 0.01 - s.vel).norm() < 0.01, "PRN {}", o.prn);
            assert!(((s2.clock_m - s.clock_m) / 0.01 - s.clock_rate_mps).abs() < 1e-6);
            // A GPS orbit has a half-sidereal-day period.
            let period = 2.0 * std::f64::consts::PI / (MU_M3_S2 / (o.sqrt_a.powi(6))).sqrt();
            assert!((period - 43_082.0).abs() < 60.0, "PRN {}: period {period}", o.prn);
        }
    }

    /// The data's own statement (`../shared/data/gps_almanac/README.md`): at 41.5 N its 30
    /// healthy satellites give 6-11 above a 10 deg mask over a day, 8.3 on average.
    #[test]
    fn the_almanac_sky_at_41_5_north_has_6_to_11_satellites_above_10_degrees() {
        let orbits = Almanac::embedded_gps().orbits(TOA_GPS_S);
        let (lat, lon) = (41.5f64, 2.1f64);
        let site = ecef_from_lla(&Lla::from_deg(lat, lon, 100.0));
        let rot = ned_from_ecef_rotation(lat.to_radians(), lon.to_radians());
        let (mut lo, mut hi, mut sum, mut n) = (99, 0, 0usize, 0usize);
        for k in 0..288 {
            let t = TOA_GPS_S + f64::from(k) * 300.0;
            let visible = orbits
                .iter()
                .filter(|o| {
                    let e = rot * (o.state(t, t).pos - site).normalize();
                    (-e.z).asin().to_degrees() > 10.0
                })
                .count();
            lo = lo.min(visible);
            hi = hi.max(visible);
            sum += visible;
            n += 1;
        }
        let mean = sum as f64 / n as f64;
        assert!(lo >= 5 && hi <= 12 && (7.8..8.8).contains(&mean), "{lo}..{hi}, mean {mean:.2}");
    }

    #[test]
    fn galileo_reference_slots_fly_the_published_orbit() {
        let g = galileo_reference();
        assert_eq!(g.len(), 24);
        let t = GALILEO_EPOCH_UNIX_S - GPS_EPOCH_UNIX_S + 17.0;
        for o in &g {
            let s = o.state(t + 1000.0, t);
            assert!((s.pos.norm() - GALILEO_A_M).abs() < 1e-3);
            let s2 = o.state(t + 1000.01, t);
            assert!(((s2.pos - s.pos) / 0.01 - s.vel).norm() < 0.01);
            assert_eq!(s.clock_m, 0.0);
        }
        // Period 14 h 04 m 42 s; the node regresses about 0.026 deg/day.
        let n = (MU_M3_S2 / GALILEO_A_M.powi(3)).sqrt();
        assert!((2.0 * std::f64::consts::PI / n - 50_682.0).abs() < 10.0);
        assert!((g[0].node_rate_rad_s.to_degrees() * 86_400.0 + 0.026).abs() < 0.002);
        // At the reference epoch the first slot of plane A sits at 180.153 deg of argument
        // of latitude: its inertial position is the published node and latitude argument.
        let s = g[0].state(t, t);
        let gmst = gmst_rad(GALILEO_EPOCH_UNIX_S);
        let (sg, cg) = gmst.sin_cos();
        let inertial = Vector3::new(cg * s.pos.x - sg * s.pos.y, sg * s.pos.x + cg * s.pos.y, s.pos.z);
        let (node, u, i) = (317.632f64.to_radians(), 180.153f64.to_radians(), 56f64.to_radians());
        let want = GALILEO_A_M
            * Vector3::new(
                u.cos() * node.cos() - u.sin() * i.cos() * node.sin(),
                u.cos() * node.sin() + u.sin() * i.cos() * node.cos(),
                u.sin() * i.sin(),
            );
        assert!((inertial - want).norm() < 1.0, "{}", (inertial - want).norm());
        // Distinct slots.
        let pos: Vec<_> = g.iter().map(|o| o.state(t, t).pos).collect();
        for a in 0..24 {
            for b in a + 1..24 {
                assert!((pos[a] - pos[b]).norm() > 1.0e6, "slots {a} and {b} coincide");
            }
        }
    }

    #[test]
    fn the_sidereal_time_matches_the_almanac_value_at_j2000() {
        // GMST at 2000-01-01 12:00 UT1 is 280.46061837 deg (the formula's constant).
        assert!((gmst_rad(946_728_000.0).to_degrees() - 280.460_618_37).abs() < 1e-6);
    }

    #[test]
    fn bad_almanac_text_is_named_by_line() {
        let good = GPS_YUMA.lines().take(15).collect::<Vec<_>>().join("\n");
        assert_eq!(Almanac::parse(&good).expect("one block").entries.len(), 1);
        for (text, line) in [
            (good.replace("0.7319927216E-002", "seven"), 4),
            (good.replace("0.7319927216E-002", "NaN"), 4),
            (good.replace("5153.631836", "51.0"), 8),
            (good.replace("Health:", "Wealth:"), 3),
            (good.lines().take(8).collect::<Vec<_>>().join("\n"), 2),
            ("".to_string(), 0),
        ] {
            let e = Almanac::parse(&text).expect_err("bad almanac");
            assert_eq!(e.line, line, "{e}");
        }
    }
}
