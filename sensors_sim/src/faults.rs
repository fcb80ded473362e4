//! Sensor faults, injected by the scenario's timed events: unplug and re-plug (the stream
//! stops and resumes, thesis 3.1's plug-and-play), random dropouts, bias steps, stuck
//! values, added latency with jitter, IMU saturation bursts, GNSS jamming (C/N0 falls,
//! optionally only inside a zone) and GNSS spoofing (the fix is dragged by an offset that
//! ramps up). Faults act on a sensor's output, never on its internal noise stream, so a
//! fault does not change the noise a sensor produces outside it.

use serde::{Deserialize, Serialize};

/// One fault (the `fault = { type = "...", ... }` of a `sensor_fault` event).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum FaultSpec {
    /// The sensor is unplugged: no output until the fault ends.
    Unplug,
    /// Each sample is lost with this probability.
    Dropout {
        /// Probability of losing a sample, 0..1.
        probability: f64,
    },
    /// A constant is added to the output: IMU `channel` "gyro" (rad/s) or "accel" (m/s^2),
    /// baro (`value[0]` Pa), mag (uT).
    BiasStep {
        /// The step, per axis.
        value: [f64; 3],
        /// For the IMU: "gyro" or "accel".
        #[serde(default)]
        channel: Option<String>,
    },
    /// The output freezes at its last value (timestamps go on).
    Stuck,
    /// Output is delivered late: `latency_ms` plus up to `jitter_ms` either way, in order.
    Latency {
        /// Mean added delay, ms.
        latency_ms: f64,
        /// Uniform jitter half-width, ms.
        #[serde(default)]
        jitter_ms: f64,
    },
    /// The IMU reads full scale on every axis (an impact or a vibration burst).
    Saturation,
    /// GNSS: C/N0 falls by `cn0_drop_db`, everywhere or only within `radius_m` of
    /// `center_ne_m` (falling off linearly to the edge).
    Jamming {
        /// C/N0 reduction at the centre, dB.
        cn0_drop_db: f64,
        /// Zone centre north, east, m.
        #[serde(default)]
        center_ne_m: Option<[f64; 2]>,
        /// Zone radius, m.
        #[serde(default)]
        radius_m: Option<f64>,
    },
    /// GNSS: the fix is pulled by `offset_ne_m` (plus `offset_up_m`), reached after
    /// `ramp_s` and held.
    Spoofing {
        /// Horizontal offset north, east, m.
        offset_ne_m: [f64; 2],
        /// Vertical offset, m.
        #[serde(default)]
        offset_up_m: f64,
        /// Time to reach the full offset, s.
        #[serde(default)]
        ramp_s: f64,
    },
}

/// Sensors a fault can name.
pub const SENSORS: [&str; 7] = ["imu", "baro", "mag", "gnss", "laser_forward", "laser_down", "stereo"];

impl FaultSpec {
    /// Checks the fault's values and that it applies to `sensor`; returns what is wrong.
    pub fn validate(&self, sensor: &str) -> Result<(), String> {
        if !SENSORS.contains(&sensor) {
            return Err(format!("sensor '{sensor}' is not one of {}", SENSORS.join(", ")));
        }
        match self {
            FaultSpec::Dropout { probability } if !(0.0..=1.0).contains(probability) => {
                Err(format!("probability must be 0..1, got {probability}"))
            }
            FaultSpec::BiasStep { value, channel } => {
                if value.iter().any(|v| !v.is_finite()) {
                    return Err("bias value must be finite".into());
                }
                match (sensor, channel.as_deref()) {
                    ("imu", Some("gyro") | Some("accel")) => Ok(()),
                    ("imu", _) => Err("an IMU bias step needs channel = \"gyro\" or \"accel\"".into()),
                    ("baro" | "mag", None) => Ok(()),
                    ("baro" | "mag", Some(c)) => Err(format!("channel '{c}' applies to the IMU only")),
                    _ => Err(format!("a bias step does not apply to {sensor}")),
                }
            }
            FaultSpec::Latency { latency_ms, jitter_ms }
                if !(*latency_ms >= 0.0 && *jitter_ms >= 0.0 && jitter_ms <= latency_ms) =>
            {
                Err(format!("expected 0 <= jitter_ms <= latency_ms, got {latency_ms} and {jitter_ms}"))
            }
            FaultSpec::Saturation if sensor != "imu" => Err("saturation applies to the IMU".into()),
            FaultSpec::Jamming { cn0_drop_db, radius_m, center_ne_m } => {
                if sensor != "gnss" {
                    return Err("jamming applies to gnss".into());
                }
                if !(0.0..=60.0).contains(cn0_drop_db) {
                    return Err(format!("cn0_drop_db must be 0..60, got {cn0_drop_db}"));
                }
                if radius_m.is_some() != center_ne_m.is_some() || radius_m.is_some_and(|r| !(r > 0.0)) {
                    return Err("a jamming zone needs both center_ne_m and a positive radius_m".into());
                }
                Ok(())
            }
            FaultSpec::Spoofing { ramp_s, offset_ne_m, offset_up_m } => {
                if sensor != "gnss" {
                    return Err("spoofing applies to gnss".into());
                }
                if !(*ramp_s >= 0.0) || offset_ne_m.iter().chain([offset_up_m]).any(|v| !v.is_finite()) {
                    return Err("spoofing needs finite offsets and ramp_s >= 0".into());
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// The jamming C/N0 drop at a north/east position, dB.
    pub fn jamming_db_at(&self, north_m: f64, east_m: f64) -> f64 {
        match self {
            FaultSpec::Jamming { cn0_drop_db, center_ne_m: Some(c), radius_m: Some(r) } => {
                let d = ((north_m - c[0]).powi(2) + (east_m - c[1]).powi(2)).sqrt();
                cn0_drop_db * (1.0 - d / r).max(0.0)
            }
            FaultSpec::Jamming { cn0_drop_db, .. } => *cn0_drop_db,
            _ => 0.0,
        }
    }

    /// The spoofing offset (north, east, down) `since_s` after the fault began, m.
    pub fn spoof_offset_ned_m(&self, since_s: f64) -> [f64; 3] {
        match self {
            FaultSpec::Spoofing { offset_ne_m, offset_up_m, ramp_s } => {
                let k = if *ramp_s > 0.0 { (since_s / ramp_s).clamp(0.0, 1.0) } else { 1.0 };
                [offset_ne_m[0] * k, offset_ne_m[1] * k, -offset_up_m * k]
            }
            _ => [0.0; 3],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_names_what_is_wrong() {
        assert!(FaultSpec::Saturation.validate("gnss").is_err());
        assert!(FaultSpec::Unplug.validate("sonar").is_err());
        assert!(FaultSpec::BiasStep { value: [0.1, 0.0, 0.0], channel: None }.validate("imu").is_err());
        assert!(FaultSpec::BiasStep { value: [0.1, 0.0, 0.0], channel: Some("gyro".into()) }.validate("imu").is_ok());
        assert!(
            FaultSpec::Jamming { cn0_drop_db: 20.0, center_ne_m: Some([0.0, 0.0]), radius_m: None }
                .validate("gnss")
                .is_err()
        );
    }

    #[test]
    fn jamming_zones_fall_off_and_spoofing_ramps() {
        let j = FaultSpec::Jamming { cn0_drop_db: 30.0, center_ne_m: Some([0.0, 0.0]), radius_m: Some(100.0) };
        assert_eq!(j.jamming_db_at(0.0, 0.0), 30.0);
        assert!((j.jamming_db_at(50.0, 0.0) - 15.0).abs() < 1e-9);
        assert_eq!(j.jamming_db_at(0.0, 200.0), 0.0);
        let s = FaultSpec::Spoofing { offset_ne_m: [40.0, 0.0], offset_up_m: 10.0, ramp_s: 20.0 };
        assert_eq!(s.spoof_offset_ned_m(10.0), [20.0, 0.0, -5.0]);
        assert_eq!(s.spoof_offset_ned_m(99.0), [40.0, 0.0, -10.0]);
    }
}
