//! `sartwin replay RUN.mcap`: the copilot's navigation run again on a recording's sensor
//! messages, with the recorded configuration or a changed one, in a fraction of the
//! flight's time: how a navigation engineer tunes the filter's noise without
//! re-simulating.
//!
//! A run with `[copilot.nav]` records its copilot's wiring and configuration in an MCAP
//! metadata record ([`METADATA`]: the navigation keys, the wired sensors, their latencies,
//! the copilot's rate, the origin and the UTC of time zero). The replay reads the wired
//! sensors' deliveries (`/imu`, `/baro`, `/mag`, `/gnss/raw`, `/laser/down`: each logged
//! when its driver delivered it, with its time of validity inside), and hands them to a fresh
//! [`copilot::Navigator`] exactly as the runner did: at each copilot tick (`k / rate`),
//! what has been delivered by then, each wired sensor's latency added, in the order the
//! recording has them, then one update. With the recorded configuration its estimates are
//! the recorded `/copilot/nav` messages byte for byte (checked, and a test holds it to
//! that); with another they are what that filter would have said. It assumes the copilot's
//! period is a whole number of physics steps, as in every shipped scenario.
//!
//! Outputs (with `--out DIR`): `estimate.tum` in the world's frame and `replay.json` (the
//! configuration used, the comparison with the recording, the errors against the recorded
//! truth).

use anyhow::{Context, bail};
use copilot::nav::{NavConfig, Navigator};
use msgs::geo::{Lla, LocalFrame};
use msgs::nav::NavEstimate;
use msgs::sensors::{Delivery, SensorId, SensorMessage};
use msgs::state::TruthState;
use msgs::{SimDuration, SimTime};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::Serialize;
use std::collections::BTreeMap;

/// The metadata record's name.
pub const METADATA: &str = "sartwin.copilot";

/// The metadata pairs of a run of `s` with the navigation filter `nav`.
pub fn metadata(
    s: &crate::schema::Scenario,
    nav: &NavConfig,
    utc_start_s: u64,
) -> anyhow::Result<BTreeMap<String, String>> {
    let o = &s.world.origin;
    let mut meta = BTreeMap::from([
        ("scenario".to_string(), s.name.clone()),
        ("nav".to_string(), serde_json::to_string(nav)?),
        ("sensors".to_string(), serde_json::to_string(&s.copilot.sensors)?),
        ("latency_ms".to_string(), serde_json::to_string(&s.copilot.latency_ms)?),
        ("copilot_rate_hz".to_string(), serde_json::to_string(&s.run.copilot_rate_hz)?),
        ("origin".to_string(), serde_json::to_string(&[o.lat_deg, o.lon_deg, o.alt_m])?),
        ("utc_start_s".to_string(), utc_start_s.to_string()),
    ]);
    // Only when tilted: a nadir camera's recordings stay as they were.
    if let Some(p) = s.sensors.mapping.as_ref().and_then(|m| m.pitch_down_deg) {
        meta.insert("mapping_pitch_down_deg".to_string(), serde_json::to_string(&p)?);
    }
    Ok(meta)
}

/// What a recording says about its copilot.
#[derive(Debug, Clone, Serialize)]
pub struct Wiring {
    /// The scenario's name.
    pub scenario: String,
    /// The navigation configuration.
    pub nav: NavConfig,
    /// The sensors wired to the copilot.
    pub sensors: Vec<SensorId>,
    /// Their delivery latencies, ms.
    pub latency_ms: BTreeMap<SensorId, f64>,
    /// The copilot's rate, Hz.
    pub copilot_rate_hz: f64,
    /// The world's origin: latitude, longitude (degrees), height (m).
    pub origin: [f64; 3],
    /// UTC of time zero, s (log times are it plus simulated time).
    pub utc_start_s: u64,
    /// The mapping camera's mount when the scenario tilted it, deg below the horizontal.
    pub mapping_pitch_down_deg: Option<f64>,
}

fn wiring(m: &BTreeMap<String, String>) -> anyhow::Result<Wiring> {
    let get = |k: &str| m.get(k).with_context(|| format!("the {METADATA} metadata has no '{k}'"));
    Ok(Wiring {
        scenario: get("scenario")?.clone(),
        nav: serde_json::from_str(get("nav")?).context("its 'nav'")?,
        sensors: serde_json::from_str(get("sensors")?).context("its 'sensors'")?,
        latency_ms: serde_json::from_str(get("latency_ms")?).context("its 'latency_ms'")?,
        copilot_rate_hz: serde_json::from_str(get("copilot_rate_hz")?).context("its 'copilot_rate_hz'")?,
        origin: serde_json::from_str(get("origin")?).context("its 'origin'")?,
        utc_start_s: get("utc_start_s")?.parse().context("its 'utc_start_s'")?,
        mapping_pitch_down_deg: m
            .get("mapping_pitch_down_deg")
            .map(|v| serde_json::from_str(v).context("its 'mapping_pitch_down_deg'"))
            .transpose()?,
    })
}

/// A recording's messages the replay uses.
struct Recorded {
    wiring: Wiring,
    /// Deliveries of the wired sensors, in file order.
    deliveries: Vec<Delivery>,
    /// `/copilot/nav` payloads as recorded.
    estimates: Vec<Vec<u8>>,
    /// `/truth/pose` at its log times (simulated ns): position NED, attitude.
    truth: BTreeMap<u64, (Vector3<f64>, UnitQuaternion<f64>)>,
    /// The last log time of any message, simulated ns.
    end_ns: u64,
}

fn sensor_of(topic: &str) -> Option<SensorId> {
    Some(match topic {
        "/imu" => SensorId::Imu,
        "/baro" => SensorId::Baro,
        "/mag" => SensorId::Mag,
        "/gnss/raw" => SensorId::Gnss,
        "/laser/down" => SensorId::LaserDown,
        _ => return None,
    })
}

/// A recorded message as the copilot was fed it; `utc_ns` is the recording's start (log
/// times and stamps are it plus simulated time).
fn parse_message(sensor: SensorId, data: &[u8], utc_ns: u64) -> anyhow::Result<SensorMessage> {
    Ok(match sensor {
        SensorId::Imu => SensorMessage::Imu(serde_json::from_slice(data)?),
        SensorId::Baro => SensorMessage::Baro(serde_json::from_slice(data)?),
        SensorId::Mag => SensorMessage::Mag(serde_json::from_slice(data)?),
        SensorId::LaserDown => SensorMessage::Laser(laser_scan(data, utc_ns)?),
        _ => SensorMessage::Gnss(Box::new(serde_json::from_slice(data)?)),
    })
}

/// A `foxglove.LaserScan` back into the scan the copilot was fed: its stamp is the
/// sweep's time (the recording's deliveries carry no latency), its ranges the scan's (float32 values, exact), its angle step the one
/// whose last beam is the recorded end angle (the recorder wrote `start + step (n - 1)`;
/// the quotient is that step, or a neighbour of it by an ulp, tried here, so that a replay
/// sees the same beams to the bit). What the copilot does not use (the sweep's timing,
/// the valid range) is not recorded.
fn laser_scan(data: &[u8], utc_ns: u64) -> anyhow::Result<msgs::sensors::LaserScan> {
    let m: foxglove::messages::LaserScan = foxglove::Decode::decode(data).map_err(|e| anyhow::anyhow!("{e}"))?;
    let stamp = m.timestamp.map_or(0, |t| u64::from(t.sec()) * 1_000_000_000 + u64::from(t.nsec()));
    let n = m.ranges.len();
    let mut step = if n > 1 { (m.end_angle - m.start_angle) / (n - 1) as f64 } else { 0.0 };
    if n > 1 {
        let end_of = |s: f64| m.start_angle + s * (n - 1) as f64;
        let up = f64::from_bits(step.to_bits().wrapping_add(1));
        let down = f64::from_bits(step.to_bits().wrapping_sub(1));
        step = [step, down, up].into_iter().find(|s| end_of(*s) == m.end_angle).unwrap_or(step);
    }
    Ok(msgs::sensors::LaserScan {
        time: SimTime(stamp.saturating_sub(utc_ns)),
        frame_id: "down".into(),
        angle_min_rad: m.start_angle,
        angle_increment_rad: step,
        time_increment_s: 0.0,
        range_min_m: 0.0,
        range_max_m: f64::INFINITY,
        ranges_m: m.ranges.iter().map(|&r| r as f32).collect(),
        intensities: m.intensities.iter().map(|&i| i as f32).collect(),
    })
}

/// The wiring a recording's metadata holds.
pub(crate) fn wiring_of(bytes: &[u8], what: &str) -> anyhow::Result<Wiring> {
    if !bytes.starts_with(mcap::MAGIC) {
        bail!("{what}: not an MCAP file (it does not start with the MCAP magic)");
    }
    let mut meta = None;
    for record in mcap::read::LinearReader::new(bytes).with_context(|| format!("reading {what}"))? {
        if let mcap::records::Record::Metadata(m) = record.with_context(|| format!("reading {what}"))?
            && m.name == METADATA
        {
            meta = Some(m.metadata);
        }
    }
    let Some(meta) = meta else {
        bail!(
            "{what}: no {METADATA} metadata: the run had no [copilot.nav] (or was recovered, which keeps messages only)"
        )
    };
    wiring(&meta).with_context(|| format!("{what}: its {METADATA} metadata"))
}

/// The navigation configuration a recording was made with.
pub fn recorded_nav(bytes: &[u8], what: &str) -> anyhow::Result<NavConfig> {
    Ok(wiring_of(bytes, what)?.nav)
}

fn read(bytes: &[u8], what: &str) -> anyhow::Result<Recorded> {
    let wiring = wiring_of(bytes, what)?;
    let utc_ns = wiring.utc_start_s * 1_000_000_000;
    let mut rec = Recorded { wiring, deliveries: Vec::new(), estimates: Vec::new(), truth: BTreeMap::new(), end_ns: 0 };
    for m in mcap::read::MessageStream::new(bytes).with_context(|| format!("reading {what}"))? {
        let m = m.with_context(|| format!("reading {what}"))?;
        let t_ns = m.log_time.saturating_sub(utc_ns);
        rec.end_ns = rec.end_ns.max(t_ns);
        let topic = m.channel.topic.as_str();
        if topic == "/copilot/nav" {
            rec.estimates.push(m.data.into_owned());
        } else if topic == "/truth/pose" {
            let p: foxglove::messages::PoseInFrame = foxglove::Decode::decode(m.data.as_ref())
                .map_err(|e| anyhow::anyhow!("{what}: /truth/pose at {t_ns} ns: {e}"))?;
            if let Some(pose) = p.pose
                && let (Some(pos), Some(q)) = (pose.position, pose.orientation)
            {
                let q = UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z));
                rec.truth.insert(t_ns, (Vector3::new(pos.x, pos.y, pos.z), q));
            }
        } else if let Some(sensor) = sensor_of(topic).filter(|s| rec.wiring.sensors.contains(s)) {
            let message = parse_message(sensor, &m.data, utc_ns)
                .with_context(|| format!("{what}: {topic} at {:.3} s", t_ns as f64 * 1e-9))?;
            rec.deliveries.push(Delivery { sensor, delivered_at: SimTime(t_ns), message });
        }
    }
    Ok(rec)
}

/// What a replay produced.
#[derive(Debug, Clone, Serialize)]
pub struct Replayed {
    /// The configuration the filter ran with.
    pub nav: NavConfig,
    /// Whether it is the recorded one.
    pub recorded_configuration: bool,
    /// Estimates produced.
    pub estimates: usize,
    /// Estimates the recording holds.
    pub recorded_estimates: usize,
    /// How many leading estimates are byte-identical to the recorded ones.
    pub identical: usize,
    /// Where the first estimate that differs from the recording's holds, s (none: none do).
    pub first_difference_s: Option<f64>,
    /// Horizontal position RMSE against the recorded truth (at the truth's samples), m.
    pub horizontal_rmse_m: f64,
    /// Vertical position RMSE, m.
    pub vertical_rmse_m: f64,
    /// Estimates compared with the truth.
    pub compared: usize,
    /// The recording's origin: latitude, longitude (degrees), height (m).
    pub origin: [f64; 3],
    /// The navigation figures against the recorded truth, as a run's `summary.json` `nav`
    /// has them (the truth's velocity: the recorded positions differenced over their
    /// neighbours, 20 ms apart in the shipped scenarios), with the replayed status table.
    pub summary: crate::navstats::NavSummary,
    /// The estimates, in order (not in replay.json).
    #[serde(skip)]
    pub series: Vec<NavEstimate>,
    /// Every estimate against the truth (not in replay.json; `nav.csv` with `--out`).
    #[serde(skip)]
    pub rows: Vec<crate::navstats::NavRow>,
    /// Wall time reading and parsing the recording, and running the filter, s (for the
    /// bench; not in replay.json).
    #[serde(skip)]
    pub wall_s: (f64, f64),
}

/// Replays `bytes` (a recording named `what` in messages), with `nav` instead of the
/// recorded navigation configuration when given.
pub fn replay(bytes: &[u8], what: &str, nav: Option<NavConfig>) -> anyhow::Result<Replayed> {
    let started = std::time::Instant::now();
    let rec = read(bytes, what)?;
    let read_s = started.elapsed().as_secs_f64();
    let w = &rec.wiring;
    let cfg = nav.unwrap_or_else(|| w.nav.clone());
    let recorded_configuration = cfg == w.nav;
    let mut navigator = Navigator::new(cfg.clone(), &w.sensors);
    let period = SimDuration::from_rate_hz(w.copilot_rate_hz);
    let latency = |s: SensorId| SimDuration::from_secs_f64(w.latency_ms.get(&s).copied().unwrap_or(0.0) / 1000.0);
    let mut inbox: Vec<Delivery> = Vec::new();
    let mut next = 0;
    let mut out = Vec::new();
    let mut t = SimTime::ZERO;
    while t.as_nanos() <= rec.end_ns {
        while next < rec.deliveries.len() && rec.deliveries[next].delivered_at <= t {
            let mut d = rec.deliveries[next].clone();
            d.delivered_at += latency(d.sensor);
            inbox.push(d);
            next += 1;
        }
        let mut later = Vec::new();
        for d in inbox.drain(..) {
            if d.delivered_at <= t { navigator.feed(&d) } else { later.push(d) }
        }
        inbox = later;
        navigator.update(t);
        if let Some(e) = navigator.estimate() {
            out.push(e);
        }
        t += period;
    }
    let filter_s = started.elapsed().as_secs_f64() - read_s;
    let identical =
        out.iter().zip(&rec.estimates).take_while(|(e, r)| serde_json::to_vec(e).is_ok_and(|b| &b == *r)).count();
    let first_difference_s = out.get(identical).map(|e| e.time.as_secs_f64());
    if std::env::var_os("SARTWIN_REPLAY_DEBUG").is_some()
        && let (Some(e), Some(r)) = (out.get(identical), rec.estimates.get(identical))
    {
        eprintln!("replayed {}\nrecorded {}", serde_json::to_string(e).unwrap_or_default(), String::from_utf8_lossy(r));
    }
    let frame = LocalFrame::new(Lla::from_deg(w.origin[0], w.origin[1], w.origin[2]));
    let mut stats = crate::navstats::NavStats::new(frame);
    for e in &out {
        if let Some(truth) = truth_at(&rec.truth, e.time) {
            stats.estimate(e, &truth, None);
        }
    }
    let end = SimTime(rec.end_ns);
    let nav_summary = crate::navstats::NavSummary {
        sensor_table: Some(navigator.status_table(end)),
        ..stats.summary(None, navigator.too_late)
    };
    Ok(Replayed {
        nav: cfg,
        recorded_configuration,
        estimates: out.len(),
        recorded_estimates: rec.estimates.len(),
        identical,
        first_difference_s,
        horizontal_rmse_m: nav_summary.horizontal_rmse_m,
        vertical_rmse_m: nav_summary.vertical_rmse_m,
        compared: nav_summary.estimates as usize,
        origin: w.origin,
        series: out,
        rows: stats.rows.to_vec(),
        summary: nav_summary,
        wall_s: (read_s, filter_s),
    })
}

/// The truth at `t` when the recording has a pose there: its position and attitude, and
/// the velocity from the poses before and after.
fn truth_at(truth: &BTreeMap<u64, (Vector3<f64>, UnitQuaternion<f64>)>, t: SimTime) -> Option<TruthState> {
    let ns = t.as_nanos();
    let (p, q) = truth.get(&ns)?;
    let before = truth.range(..ns).next_back();
    let after = truth.range(ns + 1..).next();
    let v = match (before, after) {
        (Some((t0, (p0, _))), Some((t1, (p1, _)))) => (p1 - p0) / ((t1 - t0) as f64 * 1e-9),
        (None, Some((t1, (p1, _)))) => (p1 - p) / ((t1 - ns) as f64 * 1e-9),
        (Some((t0, (p0, _))), None) => (p - p0) / ((ns - t0) as f64 * 1e-9),
        (None, None) => Vector3::zeros(),
    };
    Some(TruthState {
        time: t,
        p_in_ned: *p,
        v_in_ned: v,
        ned_from_body: *q,
        omega_in_body_rad_s: Vector3::zeros(),
        specific_force_in_body_mps2: Vector3::zeros(),
        battery: Default::default(),
        on_ground: false,
        collisions: 0,
    })
}

/// Writes `estimate.tum` (world frame, at the origin of the recording), `nav.csv` and
/// `replay.json` into `dir`.
pub fn write_outputs(dir: &std::path::Path, r: &Replayed) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let frame = LocalFrame::new(Lla::from_deg(r.origin[0], r.origin[1], r.origin[2]));
    let mut w = crate::outputs::TumWriter::create_named(dir, "estimate.tum")?;
    for e in &r.series {
        w.push(&crate::runner::estimate_sample(e, &frame));
    }
    w.finish()?;
    crate::navstats::write_csv(dir, &r.rows)?;
    let path = dir.join("replay.json");
    std::fs::write(&path, serde_json::to_vec_pretty(r)?).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Encode as _;

    fn encoded(start: f64, end: f64, ranges: Vec<f64>) -> Vec<u8> {
        let msg = foxglove::messages::LaserScan {
            timestamp: crate::recording::stamp(5_000_000_123),
            frame_id: "base_link".into(),
            pose: None,
            start_angle: start,
            end_angle: end,
            ranges,
            intensities: Vec::new(),
        };
        let mut buf = Vec::new();
        msg.encode(&mut buf).expect("encodes");
        buf
    }

    /// A recorded scan comes back with the recorder's step to the bit, its time less the
    /// recording's start; a degenerate one (end equal to start) and an empty one decode
    /// without a panic; bytes that are not a scan are an error.
    #[test]
    fn a_recorded_down_scan_decodes_to_the_scan_the_copilot_was_fed() {
        let (fov, beams) = (270f64.to_radians(), 1081usize);
        let step = fov / (beams - 1) as f64;
        let start = -fov / 2.0;
        let end = start + step * (beams - 1) as f64;
        let scan = laser_scan(&encoded(start, end, vec![2.5; beams]), 1_000_000_000).expect("decodes");
        assert_eq!((scan.angle_increment_rad, scan.angle_min_rad, scan.ranges_m.len()), (step, start, beams));
        assert_eq!(scan.time, SimTime(4_000_000_123));
        assert!(scan.ranges_m.iter().all(|&r| r == 2.5));
        let flat = laser_scan(&encoded(0.5, 0.5, vec![1.0; 5]), 0).expect("decodes");
        assert_eq!(flat.angle_increment_rad, 0.0);
        assert!(laser_scan(&encoded(0.0, 0.0, Vec::new()), 0).expect("decodes").ranges_m.is_empty());
        assert!(laser_scan(b"\xff\xff\xff not a scan", 0).is_err());
    }
}
