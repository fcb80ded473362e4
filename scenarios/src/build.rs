//! Turns a validated [`Scenario`] into simulation objects: world, vehicle, wind, battery,
//! the autopilot's parameters and the mission items.

use crate::schema::{MissionEnd, MissionSpec, Scenario};
use msgs::geo::{Lla, LocalFrame};
use msgs::mission::MissionItem;
use nalgebra::Vector3;
use sim::{BatteryParams, QuadParams, Shape, WindParams, WorldSpec};

use msgs::seed::stream_seed;

/// The scenario's origin.
pub fn origin(s: &Scenario) -> Lla {
    Lla::from_deg(s.world.origin.lat_deg, s.world.origin.lon_deg, s.world.origin.alt_m)
}

/// Heights of the generated terrain: `rows x cols` samples `cell_m` apart, a sum of four
/// seeded sinusoids of about `wavelength_m`, scaled to `amplitude_m` and shifted so the
/// centre is at 0 m. An error for more than [`MAX_TERRAIN_SIDE`] samples a side.
pub fn terrain_heights(t: &crate::schema::TerrainSpec, seed: u64) -> Result<(Vec<f64>, usize), String> {
    let cells = (2.0 * t.half_size_m / t.cell_m).round();
    if !(cells >= 1.0 && cells < MAX_TERRAIN_SIDE as f64) {
        return Err(format!(
            "world.terrain: {} m at {} m cells: 1 to {} cells a side",
            2.0 * t.half_size_m,
            t.cell_m,
            MAX_TERRAIN_SIDE - 1
        ));
    }
    let n = cells as usize + 1;
    let mut waves = Vec::new();
    let mut x = stream_seed(seed, "terrain");
    let mut next = || {
        x = stream_seed(x, "terrain/next");
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..4 {
        let dir = next() * std::f64::consts::TAU;
        let lambda = t.wavelength_m * (0.6 + 0.8 * next());
        let phase = next() * std::f64::consts::TAU;
        waves.push((dir.cos(), dir.sin(), std::f64::consts::TAU / lambda, phase));
    }
    let f = |north: f64, east: f64| {
        waves.iter().map(|(c, s, k, p)| ((north * c + east * s) * k + p).sin()).sum::<f64>() / 4.0
    };
    let centre = f(0.0, 0.0);
    let half = (n - 1) as f64 * t.cell_m / 2.0;
    let mut h = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let (north, east) = (j as f64 * t.cell_m - half, i as f64 * t.cell_m - half);
            h.push(t.amplitude_m * (f(north, east) - centre));
        }
    }
    Ok((h, n))
}

/// The most terrain samples a side (the validator allows 2001).
pub const MAX_TERRAIN_SIDE: usize = 4096;

/// The scenario's world, with gravity `gravity_mps2` (`seed` shapes the generated terrain).
pub fn world(s: &Scenario, seed: u64, gravity_mps2: f64) -> Result<sim::World, String> {
    sim::World::build(&world_spec(s, seed)?, gravity_mps2).map_err(|e| e.to_string())
}

/// The sim's world spec (`seed` shapes the generated terrain).
pub fn world_spec(s: &Scenario, seed: u64) -> Result<WorldSpec, String> {
    let mut shapes = Vec::new();
    if let Some(t) = &s.world.terrain {
        let (heights_m, n) = terrain_heights(t, seed)?;
        shapes.push(Shape::Terrain { heights_m, rows: n, cols: n, cell_m: t.cell_m, material: t.material.clone() });
    } else if s.world.ground_half_size_m > 0.0 {
        shapes
            .push(Shape::Ground { half_size_m: s.world.ground_half_size_m, material: s.world.ground_material.clone() });
    }
    shapes.extend(s.world.buildings.iter().cloned().map(Shape::Building));
    shapes.extend(s.world.boxes.iter().cloned().map(Shape::Box));
    shapes.extend(s.world.extrusions.iter().cloned().map(Shape::Extrusion));
    if let Some(level_m) = s.world.water_level_m {
        shapes.push(Shape::Water { level_m });
    }
    Ok(WorldSpec { shapes })
}

/// Vehicle parameters.
pub fn quad_params(s: &Scenario) -> QuadParams {
    let mut q = QuadParams::default();
    if let Some(m) = s.vehicle.mass_kg {
        q.inertia_kg_m2 *= m / q.mass_kg;
        q.mass_kg = m;
    }
    q
}

/// Battery parameters.
pub fn battery_params(s: &Scenario) -> BatteryParams {
    let mut b = BatteryParams::default();
    if let Some(c) = s.vehicle.battery_capacity_mah {
        b.capacity_mah = c;
    }
    if let Some(c) = s.vehicle.battery_charge_frac {
        b.initial_charge_frac = c;
    }
    b
}

/// Wind parameters: `from_deg` is where the wind comes from, so the air moves the other way.
pub fn wind_params(s: &Scenario) -> WindParams {
    let to = (s.wind.from_deg + 180.0).to_radians();
    WindParams {
        mean_in_ned_mps: Vector3::new(to.cos(), to.sin(), 0.0) * s.wind.speed_mps,
        gust_sigma_horizontal_mps: s.wind.gust_sigma_mps,
        gust_sigma_vertical_mps: s.wind.gust_sigma_mps * 0.5,
        length_scale_m: s.wind.length_scale_m,
    }
}

/// A planned waypoint: where it is (NED, relative to the origin) and its item.
#[derive(Debug, Clone)]
pub struct PlannedWaypoint {
    /// Target position, NED m (altitude relative to `home_z`).
    pub p_in_ned: Vector3<f64>,
    /// Index into the mission items (1-based wire seq).
    pub seq: u16,
}

/// Mission items from the spec, plus where each waypoint is for evaluation. `home` is the
/// vehicle's start position (NED). An error for a lawnmower [`lawnmower`] refuses or more
/// items than a MAVLink mission holds.
pub fn mission(
    m: &MissionSpec,
    frame: &LocalFrame,
    home: &Vector3<f64>,
) -> Result<(Vec<MissionItem>, Vec<PlannedWaypoint>), String> {
    let mut items = Vec::new();
    let mut planned = Vec::new();
    if m.takeoff_alt_m > 0.0 {
        items.push(MissionItem::takeoff(m.takeoff_alt_m as f32));
    }
    if m.speed_mps > 0.0 {
        items.push(MissionItem::change_speed(m.speed_mps as f32));
    }
    let mut push_wp = |items: &mut Vec<MissionItem>, n: f64, e: f64, alt: f64, hold: f64, acc: f64| {
        let lla = frame.lla_from_ned(&Vector3::new(n, e, 0.0));
        items.push(MissionItem::waypoint(lla.lat_e7(), lla.lon_e7(), alt as f32, hold as f32, acc as f32));
        // Evaluate against where the autopilot will aim: the e7-rounded position.
        let back = frame.ned_from_lla(&msgs::geo::Lla::from_deg(
            lla.lat_e7() as f64 * 1e-7,
            lla.lon_e7() as f64 * 1e-7,
            frame.origin().alt_m,
        ));
        planned.push(PlannedWaypoint { p_in_ned: Vector3::new(back.x, back.y, home.z - alt), seq: items.len() as u16 });
    };
    for wp in &m.waypoints {
        let (n, e) = match (wp.ne_m, wp.lat_deg, wp.lon_deg) {
            (Some(ne), _, _) => (ne[0], ne[1]),
            (None, Some(lat), Some(lon)) => {
                let p = frame.ned_from_lla(&Lla::from_deg(lat, lon, frame.origin().alt_m));
                (p.x, p.y)
            }
            _ => continue,
        };
        if wp.speed_mps > 0.0 {
            items.push(MissionItem::change_speed(wp.speed_mps as f32));
        }
        push_wp(&mut items, n, e, wp.alt_m, wp.hold_s, wp.acceptance_m);
    }
    if let Some(lm) = &m.lawnmower {
        for p in copilot::mission::lawnmower(&lm.polygon_ne_m, lm.spacing_m, lm.angle_deg)
            .map_err(|e| format!("mission.lawnmower: {e}"))?
        {
            push_wp(&mut items, p[0], p[1], lm.alt_m, 0.0, 0.0);
        }
    }
    match m.end {
        MissionEnd::Rtl => items.push(MissionItem::return_to_launch()),
        MissionEnd::Land => items.push(MissionItem::land(0, 0)),
        MissionEnd::Hold => {}
    }
    // Item 0 is home on the wire: the rest must number within a u16.
    if items.len() >= usize::from(u16::MAX) {
        return Err(format!("{} mission items: at most {}", items.len(), u16::MAX - 1));
    }
    Ok((items, planned))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::WaypointSpec;
    use msgs::mission::{CMD_DO_CHANGE_SPEED, CMD_NAV_WAYPOINT};

    /// A waypoint's `speed_mps` is a DO_CHANGE_SPEED just before it, and the planned
    /// waypoints still name their own items.
    #[test]
    fn a_waypoint_speed_is_a_change_of_speed_before_it() {
        let wp = |n: f64, speed_mps: f64| WaypointSpec {
            ne_m: Some([n, 0.0]),
            lat_deg: None,
            lon_deg: None,
            alt_m: 20.0,
            hold_s: 0.0,
            acceptance_m: 0.0,
            speed_mps,
        };
        let m = MissionSpec { speed_mps: 10.0, waypoints: vec![wp(10.0, 0.0), wp(20.0, 3.0)], ..Default::default() };
        let frame = LocalFrame::new(Lla::from_deg(50.0, 5.0, 200.0));
        let (items, planned) = mission(&m, &frame, &Vector3::zeros()).expect("a mission");
        let commands: Vec<u16> = items.iter().map(|i| i.command).collect();
        let speeds: Vec<f32> = items.iter().filter(|i| i.command == CMD_DO_CHANGE_SPEED).map(|i| i.params[1]).collect();
        assert_eq!(commands[1..5], [CMD_DO_CHANGE_SPEED, CMD_NAV_WAYPOINT, CMD_DO_CHANGE_SPEED, CMD_NAV_WAYPOINT]);
        assert_eq!(speeds, [10.0, 3.0]);
        // Item 0 is home on the wire: a planned waypoint's seq is its index + 1.
        let seqs: Vec<u16> = planned.iter().map(|p| p.seq).collect();
        assert_eq!(seqs, [3, 5]);
        assert!(seqs.iter().all(|&s| items[s as usize - 1].command == CMD_NAV_WAYPOINT));
    }
}
