//! The hover scenario records its IMU, barometer and magnetometer, and what they recorded
//! agrees with the flight: rates, specific force on the ground and in hover (from the
//! applied and contact forces), the barometric climb and the field strength.

use sartwin_tests::{fly, mcap_messages, run_dir};

fn field(v: &serde_json::Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default()
}

#[test]
fn hover_recording_has_imu_baro_and_mag_that_agree_with_the_flight() {
    let (d, _) = fly("hover", None, "hover_sensors");
    let msgs = mcap_messages(&run_dir("hover_sensors").join("run.mcap"));
    let parse = |topic: &str| -> Vec<(f64, serde_json::Value)> {
        msgs.iter()
            .filter(|m| m.0 == topic)
            .map(|m| {
                (
                    m.1 as f64 * 1e-9,
                    serde_json::from_slice(&m.2).expect("json"),
                )
            })
            .collect()
    };
    let imu = parse("/imu");
    let baro = parse("/baro");
    let mag = parse("/mag");
    let t0 = imu.first().expect("imu samples").0 - 0.005;
    // 200 Hz IMU, 50 Hz baro and mag, over the whole run.
    let expect = |rate: f64| (d.sim_time_s * rate) as i64;
    assert!(
        (imu.len() as i64 - expect(200.0)).abs() <= 2,
        "{} imu samples in {} s",
        imu.len(),
        d.sim_time_s
    );
    assert!(
        (baro.len() as i64 - expect(50.0)).abs() <= 2
            && (mag.len() as i64 - expect(50.0)).abs() <= 2
    );
    assert_eq!(d.sensor_samples.get("imu").copied(), Some(imu.len() as u64));

    let mean = |v: &[(f64, serde_json::Value)], key: &str, i: usize, from: f64, to: f64| -> f64 {
        let xs: Vec<f64> = v
            .iter()
            .filter(|(t, _)| *t - t0 >= from && *t - t0 <= to)
            .map(|(_, m)| field(m, key)[i])
            .collect();
        xs.iter().sum::<f64>() / xs.len() as f64
    };
    // On the ground before arming the accelerometer reads the ground's push: about -g on z.
    let g = 9.80;
    let fz_ground = mean(&imu, "accel_mps2", 2, 0.05, 0.5);
    assert!((fz_ground + g).abs() < 0.7, "on the ground: {fz_ground}");
    // In hover, thrust replaces the ground: still about -g, and the gyro reads only its bias.
    let fz_hover = mean(&imu, "accel_mps2", 2, 20.0, 45.0);
    assert!((fz_hover + g).abs() < 0.7, "in hover: {fz_hover}");
    assert!(
        (fz_hover - fz_ground).abs() < 0.1,
        "the same bias on the ground and in hover"
    );
    for axis in 0..3 {
        assert!(mean(&imu, "gyro_rad_s", axis, 20.0, 45.0).abs() < 0.04);
    }
    // delta-theta is the mean rate times the interval.
    let s = &imu[100].1;
    let dt = s["dt_s"].as_f64().expect("dt");
    assert!((field(s, "delta_theta_rad")[0] - field(s, "gyro_rad_s")[0] * dt).abs() < 1e-12);
    // The barometer sees the 10 m climb.
    let p_ground = baro
        .iter()
        .filter(|(t, _)| *t - t0 < 0.5)
        .map(|(_, m)| m["pressure_pa"].as_f64().unwrap_or(0.0))
        .sum::<f64>()
        / baro.iter().filter(|(t, _)| *t - t0 < 0.5).count() as f64;
    let hover: Vec<f64> = baro
        .iter()
        .filter(|(t, _)| *t - t0 > 20.0 && *t - t0 < 45.0)
        .map(|(_, m)| m["pressure_pa"].as_f64().unwrap_or(0.0))
        .collect();
    let p_hover = hover.iter().sum::<f64>() / hover.len() as f64;
    let climb = msgs::sensors::isa_altitude_m(p_hover) - msgs::sensors::isa_altitude_m(p_ground);
    assert!((climb - 10.0).abs() < 0.5, "baro climb {climb:.2} m");
    // The magnetometer measures the configured 45 uT field.
    let b = field(&mag[10].1, "field_ut");
    let norm = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
    assert!((norm - 45.0).abs() < 1.5, "|B| = {norm}");
}
