//! Static world geometry on Rapier colliders: a ground slab, free boxes, buildings with
//! walls, roof, interior rooms and door openings, and a water plane.
//!
//! Every collider carries a material name (its `user_data` indexes [`World::materials`]) so
//! that sensor models can look up surface properties. World coordinates are NED metres at
//! the scenario origin; heights in the spec are metres *up* (positive), converted here.

use nalgebra::Vector3;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

/// A door opening in a building wall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Door {
    /// Which outer wall: "north", "south", "east" or "west" (building frame before yaw).
    pub wall: String,
    /// Offset of the door's centre from the wall's centre, m.
    pub offset_m: f64,
    /// Opening width, m.
    pub width_m: f64,
    /// Opening height, m.
    pub height_m: f64,
}

/// One piece of static geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    /// A flat ground slab whose top is at height 0, `half_size_m` each way from the origin.
    Ground {
        /// Half the side length, m.
        half_size_m: f64,
        /// Material name.
        material: String,
    },
    /// A solid box.
    Box {
        /// Centre north, east, up (m).
        center_neu_m: [f64; 3],
        /// Size along north, east, up (m) before yaw.
        size_m: [f64; 3],
        /// Rotation about the vertical, degrees clockwise from north.
        yaw_deg: f64,
        /// Material name.
        material: String,
    },
    /// A building: four walls, a roof slab, `rooms` rooms along its length separated by
    /// interior walls with a door each, and door openings in the outer walls.
    Building {
        /// Footprint centre north, east (m).
        center_ne_m: [f64; 2],
        /// Footprint length (along north before yaw) and width (m).
        size_m: [f64; 2],
        /// Height of the roof top above the ground (m).
        height_m: f64,
        /// Yaw, degrees clockwise from north.
        yaw_deg: f64,
        /// Wall and roof thickness (m).
        wall_thickness_m: f64,
        /// Number of rooms along the length (1 = one open hall).
        rooms: u32,
        /// Door openings in the outer walls.
        doors: Vec<Door>,
        /// Material name.
        material: String,
    },
    /// A water surface at a height above the origin (m). The vehicle touching it is ditched.
    Water {
        /// Height of the water surface (m, up).
        level_m: f64,
    },
}

/// The specification of a world: shapes and gravity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct WorldSpec {
    /// Geometry.
    pub shapes: Vec<Shape>,
}

/// A box as placed in the world (for recording and visualisation).
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedBox {
    /// Centre, NED m.
    pub center_in_ned: Vector3<f64>,
    /// Half extents along the box's own axes, m.
    pub half_extents_m: Vector3<f64>,
    /// Yaw of the box about NED z, radians.
    pub yaw_rad: f64,
    /// Material name.
    pub material: String,
}

/// Static geometry with its Rapier sets (the vehicle's body is added by [`crate::Sim`]).
pub struct World {
    /// Rapier's world (bodies, colliders, pipelines).
    pub physics: PhysicsWorld,
    /// Material name per collider `user_data`.
    pub materials: Vec<String>,
    /// Every box placed, in creation order.
    pub boxes: Vec<PlacedBox>,
    /// Water level as NED z (down), when there is water.
    pub water_level_z_m: Option<f64>,
    /// Gravity magnitude, m/s^2.
    pub gravity_mps2: f64,
    ground: Vec<ColliderHandle>,
}

/// Why a world spec cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("world.shapes[{index}]: {why}")]
pub struct WorldError {
    /// Index of the shape.
    pub index: usize,
    /// What is wrong.
    pub why: String,
}

impl World {
    /// Builds the colliders of a spec, with gravity `gravity_mps2` (from the origin's normal
    /// gravity).
    pub fn build(spec: &WorldSpec, gravity_mps2: f64) -> Result<World, WorldError> {
        let mut w = World {
            physics: PhysicsWorld::new(),
            materials: Vec::new(),
            boxes: Vec::new(),
            water_level_z_m: None,
            gravity_mps2,
            ground: Vec::new(),
        };
        for (index, shape) in spec.shapes.iter().enumerate() {
            let err = |why: String| WorldError { index, why };
            match shape {
                Shape::Ground {
                    half_size_m,
                    material,
                } => {
                    if half_size_m.is_nan() || *half_size_m <= 0.0 {
                        return Err(err(format!(
                            "ground half_size_m must be positive, got {half_size_m}"
                        )));
                    }
                    let h = w.add_box(
                        Vector3::new(0.0, 0.0, 1.0),
                        Vector3::new(*half_size_m, *half_size_m, 1.0),
                        0.0,
                        material,
                    );
                    w.ground.push(h);
                }
                Shape::Box {
                    center_neu_m,
                    size_m,
                    yaw_deg,
                    material,
                } => {
                    if size_m.iter().any(|s| s.is_nan() || *s <= 0.0) {
                        return Err(err(format!("box size_m must be positive, got {size_m:?}")));
                    }
                    let c = Vector3::new(center_neu_m[0], center_neu_m[1], -center_neu_m[2]);
                    let he = Vector3::new(size_m[0], size_m[1], size_m[2]) / 2.0;
                    w.add_box(c, he, yaw_deg.to_radians(), material);
                }
                Shape::Building {
                    center_ne_m,
                    size_m,
                    height_m,
                    yaw_deg,
                    wall_thickness_m,
                    rooms,
                    doors,
                    material,
                } => {
                    w.add_building(
                        *center_ne_m,
                        *size_m,
                        *height_m,
                        yaw_deg.to_radians(),
                        *wall_thickness_m,
                        *rooms,
                        doors,
                        material,
                    )
                    .map_err(err)?;
                }
                Shape::Water { level_m } => {
                    w.water_level_z_m = Some(-level_m);
                }
            }
        }
        Ok(w)
    }

    /// True for colliders that are ground (contacts with them are not collisions).
    pub fn is_ground(&self, h: ColliderHandle) -> bool {
        self.ground.contains(&h)
    }

    fn material_index(&mut self, material: &str) -> u128 {
        if let Some(i) = self.materials.iter().position(|m| m == material) {
            return i as u128;
        }
        self.materials.push(material.to_string());
        (self.materials.len() - 1) as u128
    }

    fn add_box(
        &mut self,
        center: Vector3<f64>,
        half: Vector3<f64>,
        yaw_rad: f64,
        material: &str,
    ) -> ColliderHandle {
        let m = self.material_index(material);
        let c = ColliderBuilder::cuboid(half.x as f32, half.y as f32, half.z as f32)
            .translation(crate::v3(center))
            .rotation(Vector::new(0.0, 0.0, yaw_rad as f32))
            .friction(0.8)
            .user_data(m)
            .build();
        self.boxes.push(PlacedBox {
            center_in_ned: center,
            half_extents_m: half,
            yaw_rad,
            material: material.to_string(),
        });
        self.physics.colliders.insert(c)
    }

    #[allow(clippy::too_many_arguments)]
    fn add_building(
        &mut self,
        center_ne: [f64; 2],
        size: [f64; 2],
        height: f64,
        yaw: f64,
        t: f64,
        rooms: u32,
        doors: &[Door],
        material: &str,
    ) -> Result<(), String> {
        let [len, wid] = size;
        if !(len > 2.0 * t && wid > 2.0 * t && height > t && t > 0.0) {
            return Err(format!(
                "building size {len} x {wid} x {height} m must exceed twice its wall thickness {t} m"
            ));
        }
        if rooms == 0 {
            return Err("building rooms must be at least 1".into());
        }
        let (s, c) = yaw.sin_cos();
        let to_world = |x: f64, y: f64, up: f64| {
            Vector3::new(
                center_ne[0] + c * x - s * y,
                center_ne[1] + s * x + c * y,
                -up,
            )
        };
        // A wall piece in the building frame: along x (axis 0) or y (axis 1).
        let mut pieces: Vec<(f64, f64, f64, f64, f64, f64)> = Vec::new(); // cx, cy, cz_up, hx, hy, hz
        let wall_height = height - t;
        let wall = |along_x: bool,
                    fixed: f64,
                    from: f64,
                    to: f64,
                    gaps: &[(f64, f64, f64)],
                    pieces: &mut Vec<_>| {
            // gaps: (centre, width, height) along the wall.
            let mut cuts: Vec<(f64, f64, f64)> = gaps.to_vec();
            cuts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut start = from;
            let emit = |a: f64,
                        b: f64,
                        z0: f64,
                        z1: f64,
                        pieces: &mut Vec<(f64, f64, f64, f64, f64, f64)>| {
                if b - a > 1e-3 && z1 - z0 > 1e-3 {
                    let mid = (a + b) / 2.0;
                    let (cx, cy, hx, hy) = if along_x {
                        (mid, fixed, (b - a) / 2.0, t / 2.0)
                    } else {
                        (fixed, mid, t / 2.0, (b - a) / 2.0)
                    };
                    pieces.push((cx, cy, (z0 + z1) / 2.0, hx, hy, (z1 - z0) / 2.0));
                }
            };
            for (gc, gw, gh) in cuts {
                let (a, b) = (gc - gw / 2.0, gc + gw / 2.0);
                emit(start, a.max(start), 0.0, wall_height, pieces);
                emit(
                    a.max(from),
                    b.min(to),
                    gh.min(wall_height),
                    wall_height,
                    pieces,
                );
                start = b.max(start);
            }
            emit(start, to, 0.0, wall_height, pieces);
        };
        let gaps_for = |name: &str, span: f64| -> Result<Vec<(f64, f64, f64)>, String> {
            let mut v = Vec::new();
            for d in doors.iter().filter(|d| d.wall == name) {
                if !(d.width_m > 0.0 && d.height_m > 0.0)
                    || d.offset_m.abs() + d.width_m / 2.0 > span / 2.0 - t
                {
                    return Err(format!(
                        "door on the {name} wall (offset {} m, width {} m) does not fit the wall",
                        d.offset_m, d.width_m
                    ));
                }
                v.push((d.offset_m, d.width_m, d.height_m));
            }
            Ok(v)
        };
        for d in doors {
            if !["north", "south", "east", "west"].contains(&d.wall.as_str()) {
                return Err(format!(
                    "door wall '{}' is not one of north, south, east, west",
                    d.wall
                ));
            }
        }
        let (hl, hw) = (len / 2.0, wid / 2.0);
        let gn = gaps_for("north", wid)?;
        let gs = gaps_for("south", wid)?;
        let ge = gaps_for("east", len)?;
        let gw = gaps_for("west", len)?;
        // North/south walls span y across the full width; east/west walls fit between them.
        wall(false, hl - t / 2.0, -hw, hw, &gn, &mut pieces);
        wall(false, -hl + t / 2.0, -hw, hw, &gs, &mut pieces);
        wall(true, hw - t / 2.0, -hl + t, hl - t, &ge, &mut pieces);
        wall(true, -hw + t / 2.0, -hl + t, hl - t, &gw, &mut pieces);
        // Interior partitions with a centred door (1 m x 2.1 m).
        for k in 1..rooms {
            let x = -hl + len * k as f64 / rooms as f64;
            wall(false, x, -hw + t, hw - t, &[(0.0, 1.0, 2.1)], &mut pieces);
        }
        // Roof slab.
        pieces.push((0.0, 0.0, height - t / 2.0, hl, hw, t / 2.0));
        for (cx, cy, cz, hx, hy, hz) in pieces {
            self.add_box(
                to_world(cx, cy, cz),
                Vector3::new(hx, hy, hz),
                yaw,
                material,
            );
        }
        Ok(())
    }
}
