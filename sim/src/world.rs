//! Static world geometry on Rapier colliders: a ground slab, free boxes, buildings with
//! walls, roof, interior rooms and door openings, and a water plane.
//!
//! Every collider carries a material name (its `user_data` indexes [`World::materials`]) so
//! that sensor models can look up surface properties. World coordinates are NED metres at
//! the scenario origin; heights in the spec are metres *up* (positive), converted here.

use nalgebra::Vector3;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

/// An outer wall of a building, in the building's frame before yaw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Wall {
    /// The wall at +x (north before yaw).
    North,
    /// The wall at -x.
    South,
    /// The wall at +y (east before yaw).
    East,
    /// The wall at -y.
    West,
}

impl Wall {
    /// Its name ("north", ...).
    pub fn name(self) -> &'static str {
        match self {
            Wall::North => "north",
            Wall::South => "south",
            Wall::East => "east",
            Wall::West => "west",
        }
    }
}

/// A door opening in a building's outer wall (`doors = [{ wall = "south", ... }]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Door {
    /// Which outer wall.
    pub wall: Wall,
    /// Offset of the door's centre from the wall's centre, m.
    #[serde(default)]
    pub offset_m: f64,
    /// Opening width, m.
    pub width_m: f64,
    /// Opening height, m.
    pub height_m: f64,
}

fn default_wall_thickness_m() -> f64 {
    0.3
}
fn one_room() -> u32 {
    1
}
fn default_building_material() -> String {
    "concrete".into()
}

/// A building (a scenario's `[[world.buildings]]`): four walls, a roof slab, `rooms` rooms
/// along its length separated by interior walls with a door each, and door openings in the
/// outer walls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Building {
    /// Footprint centre north, east, m.
    pub center_ne_m: [f64; 2],
    /// Footprint length (along north before yaw) and width, m.
    pub size_m: [f64; 2],
    /// Height of the roof top above the ground, m.
    pub height_m: f64,
    /// Yaw, degrees clockwise from north.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Wall and roof thickness, m.
    #[serde(default = "default_wall_thickness_m")]
    pub wall_thickness_m: f64,
    /// Number of rooms along the length (1 = one open hall).
    #[serde(default = "one_room")]
    pub rooms: u32,
    /// Door openings in the outer walls.
    #[serde(default)]
    pub doors: Vec<Door>,
    /// Material name (one of the shipped materials).
    #[serde(default = "default_building_material")]
    pub material: String,
}

/// A solid box (a scenario's `[[world.boxes]]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Block {
    /// Centre north, east, up, m.
    pub center_neu_m: [f64; 3],
    /// Size along north, east, up, m, before yaw.
    pub size_m: [f64; 3],
    /// Rotation about the vertical, degrees clockwise from north.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Material name.
    #[serde(default = "default_building_material")]
    pub material: String,
}

/// A prism extruded from a footprint polygon (a scenario's `[[world.extrusions]]`, a
/// triangle-mesh collider): city blocks, irregular buildings, rubble heaps, and, raised
/// off the ground by `base_m`, a tree's crown or a canopy. The footprint may be concave
/// but must not cross itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Extrusion {
    /// Footprint vertices north, east, m, in order (either winding).
    pub footprint_ne_m: Vec<[f64; 2]>,
    /// Height of the bottom above the ground, m (0, the default: standing on it).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub base_m: f64,
    /// Height of the top above the ground, m.
    pub height_m: f64,
    /// Material name.
    #[serde(default = "default_building_material")]
    pub material: String,
}

/// Serde's test for a default of zero (left out of a written scenario).
fn is_zero(x: &f64) -> bool {
    *x == 0.0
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
    Box(Block),
    /// A building.
    Building(Building),
    /// An extruded footprint.
    Extrusion(Extrusion),
    /// Terrain as a height grid (Rapier heightfield), counted as ground. `heights_m` is
    /// row-major, `rows` rows along east and `cols` columns along north, centred on the
    /// origin, `cell_m` apart; heights are metres up.
    Terrain {
        /// Heights, metres up, row-major (row = east index, column = north index).
        heights_m: Vec<f64>,
        /// Rows (east samples).
        rows: usize,
        /// Columns (north samples).
        cols: usize,
        /// Grid spacing (m).
        cell_m: f64,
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
    /// The terrain grid, when there is one.
    pub terrain: Option<TerrainGrid>,
    /// The extruded footprints, for recording and the GNSS's reflections.
    pub extrusions: Vec<Extrusion>,
    ground: Vec<ColliderHandle>,
    /// The static triangles, for planar scans ([`World::cast_fan_m`]).
    pub(crate) triangles: crate::fan::TriangleGrid,
}

/// Ray casts against the static colliders (see [`World::ray_caster`]).
pub struct RayCaster<'a> {
    qp: QueryPipeline<'a>,
}

impl RayCaster<'_> {
    /// Like [`World::cast_ray_m`].
    pub fn cast_m(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, max_m: f64) -> Option<f64> {
        let ray = Ray::new(crate::v3(*origin), crate::v3(*dir));
        self.qp.cast_ray(&ray, max_m as f32, true).map(|(_, toi)| toi as f64)
    }

    /// Like [`World::cast_ray_normal_m`].
    pub fn cast_normal_m(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, max_m: f64) -> Option<(f64, Vector3<f64>)> {
        let ray = Ray::new(crate::v3(*origin), crate::v3(*dir));
        self.qp.cast_ray_and_get_normal(&ray, max_m as f32, true).map(|(_, hit)| {
            let n = hit.normal;
            (hit.time_of_impact as f64, Vector3::new(n.x as f64, n.y as f64, n.z as f64))
        })
    }
}

/// One static collider as a triangle mesh (see [`World::surface_meshes`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceMesh {
    /// Material name.
    pub material: String,
    /// Vertices, NED metres.
    pub positions_ned: Vec<[f32; 3]>,
    /// Triangles as vertex indices (outward winding as parry builds them).
    pub triangles: Vec<[u32; 3]>,
    /// The collider is ground (the ground slab or terrain).
    pub ground: bool,
}

impl SurfaceMesh {
    /// Unit outward normal per triangle when the mesh is closed and consistently wound (a
    /// solid), else `None` for every triangle (an open surface has no outside).
    pub fn outward_normals(&self) -> Vec<Option<Vector3<f64>>> {
        let verts: Vec<Vector3<f64>> = self.positions_ned.iter().map(|p| Vector3::from(*p).cast::<f64>()).collect();
        let sense = crate::fan::closed_mesh_sense(&verts, &self.triangles);
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| verts[i as usize]);
                sense.and_then(|s| ((b - a).cross(&(c - a)) * s).try_normalize(1e-12))
            })
            .collect()
    }
}

/// A terrain height grid (see [`Shape::Terrain`]).
#[derive(Debug, Clone, PartialEq)]
pub struct TerrainGrid {
    /// Heights, metres up, row-major (row = east index, column = north index).
    pub heights_m: Vec<f64>,
    /// Rows (east samples).
    pub rows: usize,
    /// Columns (north samples).
    pub cols: usize,
    /// Grid spacing, m.
    pub cell_m: f64,
}

impl TerrainGrid {
    /// Height of the surface (m, up) at a north/east point, interpolated as Rapier's
    /// triangles do (bilinear is within centimetres of them on smooth terrain); 0 outside.
    pub fn height_m(&self, north_m: f64, east_m: f64) -> f64 {
        let half_n = (self.cols - 1) as f64 * self.cell_m / 2.0;
        let half_e = (self.rows - 1) as f64 * self.cell_m / 2.0;
        let (u, v) = ((north_m + half_n) / self.cell_m, (east_m + half_e) / self.cell_m);
        if !(u >= 0.0 && v >= 0.0 && u <= (self.cols - 1) as f64 && v <= (self.rows - 1) as f64) {
            return 0.0;
        }
        let (j, i) = ((u.floor() as usize).min(self.cols - 2), (v.floor() as usize).min(self.rows - 2));
        let (fu, fv) = (u - j as f64, v - i as f64);
        let h = |i: usize, j: usize| self.heights_m[i * self.cols + j];
        h(i, j) * (1.0 - fu) * (1.0 - fv)
            + h(i, j + 1) * fu * (1.0 - fv)
            + h(i + 1, j) * (1.0 - fu) * fv
            + h(i + 1, j + 1) * fu * fv
    }
}

/// Why a world spec cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {why}", match index { Some(i) => format!("world.shapes[{i}]"), None => "world".to_string() })]
pub struct WorldError {
    /// Index of the shape, or `None` for the world as a whole.
    pub index: Option<usize>,
    /// What is wrong.
    pub why: String,
}

/// How far from the origin any part of a shape may be (north, east or down), m: a second
/// wall behind the scenario validator's tighter limits, so that no spec can ask for a grid
/// or a mesh sized by an absurd coordinate.
pub const MAX_COORDINATE_M: f64 = 100_000.0;
/// The most rooms of one building.
pub const MAX_ROOMS: u32 = 1_000;
/// The most footprint vertices of one extrusion.
pub const MAX_FOOTPRINT_VERTICES: usize = 100_000;
/// The most terrain samples (rows x cols).
pub const MAX_TERRAIN_SAMPLES: usize = 16 << 20;

/// Every number finite and within [`MAX_COORDINATE_M`] of zero.
fn bounded(xs: impl IntoIterator<Item = f64>) -> bool {
    xs.into_iter().all(|x| x.abs() <= MAX_COORDINATE_M)
}

/// The reach of a shape (centre plus half its diagonal) is within [`MAX_COORDINATE_M`].
fn shape_in_bounds(shape: &Shape) -> Result<(), String> {
    let ok = match shape {
        Shape::Ground { half_size_m, .. } => bounded([*half_size_m]),
        Shape::Box(Block { center_neu_m, size_m, .. }) => {
            let r = size_m[0].hypot(size_m[1]).hypot(size_m[2]) / 2.0;
            bounded(center_neu_m.iter().map(|c| c.abs() + r))
        }
        Shape::Building(Building { center_ne_m, size_m, height_m, .. }) => {
            let r = size_m[0].hypot(size_m[1]) / 2.0;
            bounded(center_ne_m.iter().map(|c| c.abs() + r).chain([*height_m]))
        }
        Shape::Water { level_m } => bounded([*level_m]),
        Shape::Extrusion(Extrusion { footprint_ne_m, base_m, height_m, .. }) => {
            footprint_ne_m.len() <= MAX_FOOTPRINT_VERTICES
                && bounded(footprint_ne_m.iter().flatten().copied().chain([*base_m, *height_m]))
        }
        Shape::Terrain { rows, cols, cell_m, .. } => {
            rows.checked_mul(*cols).is_some_and(|n| n <= MAX_TERRAIN_SAMPLES)
                && bounded([*rows.max(cols) as f64 * cell_m])
        }
    };
    if ok {
        Ok(())
    } else {
        Err(format!(
            "reaches beyond {MAX_COORDINATE_M} m of the origin, is not finite, or has more than \
             {MAX_FOOTPRINT_VERTICES} vertices or {MAX_TERRAIN_SAMPLES} terrain samples"
        ))
    }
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
            terrain: None,
            extrusions: Vec::new(),
            ground: Vec::new(),
            triangles: Default::default(),
        };
        for (index, shape) in spec.shapes.iter().enumerate() {
            let err = |why: String| WorldError { index: Some(index), why };
            shape_in_bounds(shape).map_err(err)?;
            match shape {
                Shape::Ground { half_size_m, material } => {
                    if half_size_m.is_nan() || *half_size_m <= 0.0 {
                        return Err(err(format!("ground half_size_m must be positive, got {half_size_m}")));
                    }
                    let h = w.add_box(
                        Vector3::new(0.0, 0.0, 1.0),
                        Vector3::new(*half_size_m, *half_size_m, 1.0),
                        0.0,
                        material,
                    );
                    w.ground.push(h);
                }
                Shape::Box(Block { center_neu_m, size_m, yaw_deg, material }) => {
                    if size_m.iter().any(|s| s.is_nan() || *s <= 0.0) {
                        return Err(err(format!("box size_m must be positive, got {size_m:?}")));
                    }
                    let c = Vector3::new(center_neu_m[0], center_neu_m[1], -center_neu_m[2]);
                    let he = Vector3::new(size_m[0], size_m[1], size_m[2]) / 2.0;
                    w.add_box(c, he, yaw_deg.to_radians(), material);
                }
                Shape::Building(Building {
                    center_ne_m,
                    size_m,
                    height_m,
                    yaw_deg,
                    wall_thickness_m,
                    rooms,
                    doors,
                    material,
                }) => {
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
                Shape::Extrusion(x) => {
                    w.add_extrusion(x).map_err(err)?;
                }
                Shape::Terrain { heights_m, rows, cols, cell_m, material } => {
                    if *rows < 2 || *cols < 2 || heights_m.len() != rows * cols || cell_m.is_nan() || *cell_m <= 0.0 {
                        return Err(err(format!(
                            "terrain needs rows, cols >= 2, rows * cols heights and a positive cell; got {rows} x {cols}, {} heights, cell {cell_m}",
                            heights_m.len()
                        )));
                    }
                    if heights_m.iter().any(|h| !h.is_finite()) {
                        return Err(err("terrain heights must be finite".into()));
                    }
                    let m = w.material_index(material);
                    // Parry's heightfield is Y-up with columns along x and rows along z;
                    // rotating -90 deg about x maps x -> north, z -> east, y -> up.
                    // Parry's Array2 is column-major: element (i, j) at i + j * rows.
                    let mut data = vec![0.0f32; rows * cols];
                    for i in 0..*rows {
                        for j in 0..*cols {
                            data[i + j * rows] = heights_m[i * cols + j] as f32;
                        }
                    }
                    let hf = rapier3d::parry::utils::Array2::new(*rows, *cols, data);
                    let scale =
                        Vector::new(((*cols - 1) as f64 * cell_m) as f32, 1.0, ((*rows - 1) as f64 * cell_m) as f32);
                    let c = ColliderBuilder::heightfield(hf, scale)
                        .rotation(Vector::new(-std::f32::consts::FRAC_PI_2, 0.0, 0.0))
                        .friction(0.8)
                        .user_data(m)
                        .build();
                    let h = w.physics.colliders.insert(c);
                    w.ground.push(h);
                    w.terrain =
                        Some(TerrainGrid { heights_m: heights_m.clone(), rows: *rows, cols: *cols, cell_m: *cell_m });
                }
            }
        }
        // Fill the broad phase so that scene queries work before the first step.
        w.physics.detect_collisions(&(), &());
        w.triangles =
            crate::fan::TriangleGrid::new(&w.surface_meshes()).map_err(|why| WorldError { index: None, why })?;
        Ok(w)
    }

    /// Height (m, up) of the highest static surface below `from_up_m` at a north/east
    /// point, by a ray cast straight down through the colliders; `None` over the void.
    pub fn surface_height_m(&self, north_m: f64, east_m: f64, from_up_m: f64) -> Option<f64> {
        self.surface_at_m(north_m, east_m, from_up_m).map(|(h, _)| h)
    }

    /// Like [`World::surface_height_m`], with the surface's material.
    pub fn surface_at_m(&self, north_m: f64, east_m: f64, from_up_m: f64) -> Option<(f64, &str)> {
        let ray = Ray::new(Vector::new(north_m as f32, east_m as f32, -from_up_m as f32), Vector::new(0.0, 0.0, 1.0));
        let filter = QueryFilter::exclude_dynamic();
        let hit = |ray: &Ray| {
            self.physics.cast_ray(ray, 1.0e5, true, filter).map(|(h, toi)| {
                let material = self.physics.colliders.get(h).and_then(|c| self.materials.get(c.user_data as usize));
                (from_up_m - toi as f64, material.map_or("default", |m| m.as_str()))
            })
        };
        // Parry's heightfield can miss a ray that passes exactly through a grid vertex: try
        // again a millimetre away before calling it void.
        hit(&ray).or_else(|| {
            let nudged = Ray::new(Vector::new(north_m as f32 + 1e-3, east_m as f32 + 1e-3, -from_up_m as f32), ray.dir);
            hit(&nudged)
        })
    }

    /// Distance (m) along a ray from `origin` (NED) in direction `dir` (unit, NED) to the
    /// first static surface within `max_m`.
    pub fn cast_ray_m(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, max_m: f64) -> Option<f64> {
        let ray = Ray::new(crate::v3(*origin), crate::v3(*dir));
        self.physics.cast_ray(&ray, max_m as f32, true, QueryFilter::exclude_dynamic()).map(|(_, toi)| toi as f64)
    }

    /// The first static surface along a ray, like [`World::cast_ray_m`], with the surface's
    /// unit normal at the hit (facing the ray's origin): what specular reflections need.
    pub fn cast_ray_normal_m(
        &self,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        max_m: f64,
    ) -> Option<(f64, Vector3<f64>)> {
        self.ray_caster().cast_normal_m(origin, dir, max_m)
    }

    /// Like [`World::cast_ray_m`] for many directions from one origin, with one query
    /// pipeline for all of them.
    pub fn cast_rays_m(
        &self,
        origin: &Vector3<f64>,
        dirs: impl Iterator<Item = Vector3<f64>>,
        max_m: f64,
    ) -> Vec<Option<f64>> {
        let caster = self.ray_caster();
        dirs.map(|d| caster.cast_m(origin, &d, max_m)).collect()
    }

    /// One query pipeline over the static colliders for many rays from anywhere (what a
    /// camera's occlusion checks need: building it once per frame, not once per ray).
    pub fn ray_caster(&self) -> RayCaster<'_> {
        RayCaster { qp: self.physics.query_pipeline_with_filter(QueryFilter::exclude_dynamic()) }
    }

    /// Ranges (m) of a planar fan of beams from `origin` (NED), the fan's x and y axes being
    /// `ned_from_fan` applied to x and y, to the first static surface within `max_m`; what a
    /// 2D scanning laser measures. The same surfaces as [`World::cast_rays_m`], computed by
    /// cutting the scan plane with the world's triangles (see [`crate::fan`]), many times
    /// faster for a thousand beams.
    pub fn cast_fan_m(
        &self,
        fan: &crate::fan::Fan,
        origin: &Vector3<f64>,
        ned_from_fan: &nalgebra::UnitQuaternion<f64>,
        max_m: f64,
    ) -> Vec<Option<f64>> {
        self.triangles.cast_fan(fan, origin, ned_from_fan, max_m)
    }

    /// Like [`World::cast_fan_m`], with each beam's surface normal and material (what a
    /// laser's return strength depends on).
    pub fn cast_fan_hits(
        &self,
        fan: &crate::fan::Fan,
        origin: &Vector3<f64>,
        ned_from_fan: &nalgebra::UnitQuaternion<f64>,
        max_m: f64,
    ) -> crate::fan::FanHits<'_> {
        self.triangles.cast_fan_hits(fan, origin, ned_from_fan, max_m)
    }

    /// The material names [`crate::fan::FanHits::surface`] indexes.
    pub fn fan_materials(&self) -> &[String] {
        &self.triangles.material_names
    }

    /// A coarse depth map of the static world from a pinhole camera, one sample every
    /// `cell_px` pixels, of the surfaces within `max_m`: for culling points that are certainly
    /// hidden before exact ray casts (see [`crate::depth`]).
    pub fn depth_map(&self, cam: &crate::depth::DepthCamera, cell_px: u32, max_m: f64) -> crate::depth::DepthMap {
        self.triangles.depth_map(cam, cell_px, max_m)
    }

    /// The static colliders as triangle meshes in NED metres, one per collider in collider
    /// order (deterministic), each with its material name: what a renderer draws. Water has no
    /// collider and is not included (see [`World::water_level_z_m`]).
    pub fn surface_meshes(&self) -> Vec<SurfaceMesh> {
        let mut out = Vec::new();
        for (h, c) in self.physics.colliders.iter() {
            if c.parent().is_some() {
                continue;
            }
            let shape = c.shape();
            let (verts, triangles) = if let Some(b) = shape.as_cuboid() {
                b.to_trimesh()
            } else if let Some(t) = shape.as_trimesh() {
                (t.vertices().to_vec(), t.indices().to_vec())
            } else if let Some(h) = shape.as_heightfield() {
                h.to_trimesh()
            } else {
                continue;
            };
            let pose = c.position();
            let positions_ned = verts
                .iter()
                .map(|v| {
                    let p = pose.transform_point(*v);
                    [p.x, p.y, p.z]
                })
                .collect();
            let material = self.materials.get(c.user_data as usize).cloned().unwrap_or_else(|| "default".to_string());
            out.push(SurfaceMesh { material, positions_ned, triangles, ground: self.ground.contains(&h) });
        }
        out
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

    fn add_extrusion(&mut self, x: &Extrusion) -> Result<(), String> {
        let (footprint, base, height) = (&x.footprint_ne_m, x.base_m, x.height_m);
        let n = footprint.len();
        if n < 3 {
            return Err(format!("an extrusion needs at least 3 footprint vertices, got {n}"));
        }
        if height.is_nan() || height <= 0.0 || footprint.iter().flatten().any(|x| !x.is_finite()) {
            return Err(format!("extrusion height must be positive and vertices finite, got height {height}"));
        }
        if !(0.0..height).contains(&base) {
            return Err(format!("extrusion base must be from 0 to below its height {height}, got {base}"));
        }
        let tris = triangulate(footprint)
            .ok_or_else(|| "the footprint polygon crosses itself or is degenerate".to_string())?;
        let mut vertices = Vec::with_capacity(2 * n);
        for p in footprint {
            vertices.push(Vector::new(p[0] as f32, p[1] as f32, -base as f32));
        }
        for p in footprint {
            vertices.push(Vector::new(p[0] as f32, p[1] as f32, -height as f32));
        }
        let mut indices: Vec<[u32; 3]> = Vec::new();
        for t in &tris {
            indices.push([t[0] as u32, t[2] as u32, t[1] as u32]); // bottom
            indices.push([(t[0] + n) as u32, (t[1] + n) as u32, (t[2] + n) as u32]); // top
        }
        for i in 0..n {
            let j = (i + 1) % n;
            indices.push([i as u32, j as u32, (j + n) as u32]);
            indices.push([i as u32, (j + n) as u32, (i + n) as u32]);
        }
        let m = self.material_index(&x.material);
        let c = ColliderBuilder::trimesh(vertices, indices)
            .map_err(|e| format!("triangle mesh: {e:?}"))?
            .friction(0.8)
            .user_data(m)
            .build();
        self.physics.colliders.insert(c);
        self.extrusions.push(x.clone());
        Ok(())
    }

    fn add_box(&mut self, center: Vector3<f64>, half: Vector3<f64>, yaw_rad: f64, material: &str) -> ColliderHandle {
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
            return Err(format!("building size {len} x {wid} x {height} m must exceed twice its wall thickness {t} m"));
        }
        if !(1..=MAX_ROOMS).contains(&rooms) {
            return Err(format!("building rooms must be 1..{MAX_ROOMS}, got {rooms}"));
        }
        let (s, c) = yaw.sin_cos();
        let to_world =
            |x: f64, y: f64, up: f64| Vector3::new(center_ne[0] + c * x - s * y, center_ne[1] + s * x + c * y, -up);
        // A wall piece in the building frame: along x (axis 0) or y (axis 1).
        let mut pieces: Vec<(f64, f64, f64, f64, f64, f64)> = Vec::new(); // cx, cy, cz_up, hx, hy, hz
        let wall_height = height - t;
        let wall = |along_x: bool, fixed: f64, from: f64, to: f64, gaps: &[(f64, f64, f64)], pieces: &mut Vec<_>| {
            // gaps: (centre, width, height) along the wall.
            let mut cuts: Vec<(f64, f64, f64)> = gaps.to_vec();
            cuts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut start = from;
            let emit = |a: f64, b: f64, z0: f64, z1: f64, pieces: &mut Vec<(f64, f64, f64, f64, f64, f64)>| {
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
                emit(a.max(from), b.min(to), gh.min(wall_height), wall_height, pieces);
                start = b.max(start);
            }
            emit(start, to, 0.0, wall_height, pieces);
        };
        let gaps_for = |wall: Wall, span: f64| -> Result<Vec<(f64, f64, f64)>, String> {
            let name = wall.name();
            let mut v = Vec::new();
            for d in doors.iter().filter(|d| d.wall == wall) {
                if !(d.width_m > 0.0 && d.height_m > 0.0) || d.offset_m.abs() + d.width_m / 2.0 > span / 2.0 - t {
                    return Err(format!(
                        "door on the {name} wall (offset {} m, width {} m) does not fit the wall",
                        d.offset_m, d.width_m
                    ));
                }
                v.push((d.offset_m, d.width_m, d.height_m));
            }
            Ok(v)
        };
        let (hl, hw) = (len / 2.0, wid / 2.0);
        let gn = gaps_for(Wall::North, wid)?;
        let gs = gaps_for(Wall::South, wid)?;
        let ge = gaps_for(Wall::East, len)?;
        let gw = gaps_for(Wall::West, len)?;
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
            self.add_box(to_world(cx, cy, cz), Vector3::new(hx, hy, hz), yaw, material);
        }
        Ok(())
    }
}

/// Ear-clipping triangulation of a simple polygon (either winding); `None` when it fails
/// (self-crossing or degenerate).
pub fn triangulate(poly: &[[f64; 2]]) -> Option<Vec<[usize; 3]>> {
    let n = poly.len();
    let twice_area: f64 = (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    if twice_area.abs() < 1e-9 {
        return None;
    }
    let sign = twice_area.signum();
    let cross = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    let mut idx: Vec<usize> = (0..n).collect();
    let mut out = Vec::new();
    while idx.len() > 3 {
        let m = idx.len();
        let ear = (0..m).find(|&k| {
            let (ia, ib, ic) = (idx[(k + m - 1) % m], idx[k], idx[(k + 1) % m]);
            let (a, b, c) = (poly[ia], poly[ib], poly[ic]);
            if cross(a, b, c) * sign <= 1e-12 {
                return false; // reflex or flat corner
            }
            !idx.iter().any(|&q| {
                let p = poly[q];
                q != ia
                    && q != ib
                    && q != ic
                    && cross(a, b, p) * sign >= 0.0
                    && cross(b, c, p) * sign >= 0.0
                    && cross(c, a, p) * sign >= 0.0
            })
        })?;
        out.push([idx[(ear + m - 1) % m], idx[ear], idx[(ear + 1) % m]]);
        idx.remove(ear);
    }
    out.push([idx[0], idx[1], idx[2]]);
    // A self-crossing polygon can still be clipped: its ears then cover more than its area.
    let covered: f64 = out.iter().map(|t| cross(poly[t[0]], poly[t[1]], poly[t[2]]).abs()).sum();
    if (covered - twice_area.abs()).abs() > 1e-6 * twice_area.abs().max(1.0) {
        return None;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(n: f64, e: f64, size: f64) -> Shape {
        Shape::Box(Block { center_neu_m: [n, e, 1.0], size_m: [size; 3], yaw_deg: 0.0, material: "concrete".into() })
    }

    /// The second wall: whatever a spec says, building it sizes nothing from an absurd
    /// number (these once asked for 62 GB, overflowed a capacity, or hung).
    #[test]
    fn a_spec_too_large_to_build_is_an_error_not_an_allocation() {
        for (shapes, says) in [
            (vec![cube(0.0, 0.0, 1.0), cube(0.0, 0.0, 1e19)], "world.shapes[1]: reaches beyond"),
            (vec![cube(1e30, 0.0, 1.0)], "world.shapes[0]: reaches beyond"),
            (vec![cube(f64::NAN, 0.0, 1.0)], "world.shapes[0]: reaches beyond"),
            (vec![cube(0.0, 0.0, 1.0), cube(90_000.0, 90_000.0, 1.0)], "world: the surfaces span more than"),
        ] {
            let err = World::build(&WorldSpec { shapes }, 9.8).err().expect("refused");
            assert!(err.to_string().starts_with(says), "{err}");
        }
        let rooms = Shape::Building(Building {
            center_ne_m: [0.0, 0.0],
            size_m: [10.0, 10.0],
            height_m: 3.0,
            yaw_deg: 0.0,
            wall_thickness_m: 0.2,
            rooms: 100_000,
            doors: vec![],
            material: "concrete".into(),
        });
        let err = World::build(&WorldSpec { shapes: vec![rooms] }, 9.8).err().expect("refused");
        assert!(err.to_string().contains("rooms must be 1..1000"), "{err}");
        // Two boxes 8 km apart still build.
        assert!(World::build(&WorldSpec { shapes: vec![cube(0.0, 0.0, 1.0), cube(8000.0, 0.0, 1.0)] }, 9.8).is_ok());
    }

    #[test]
    fn triangulates_a_concave_l_shape_into_n_minus_2_triangles() {
        let l = [[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [4.0, 4.0], [4.0, 10.0], [0.0, 10.0]];
        let t = triangulate(&l).expect("simple polygon");
        assert_eq!(t.len(), 4);
        let mut rev = l;
        rev.reverse();
        assert_eq!(triangulate(&rev).map(|t| t.len()), Some(4));
        assert!(triangulate(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).is_none(), "degenerate");
        assert!(triangulate(&[[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]]).is_none(), "bow tie");
    }

    #[test]
    fn rapier_heightfield_matches_the_grid_orientation() {
        // A plane tilted up towards the north-east: h = 0.1 n + 0.3 e.
        let (rows, cols, cell) = (21usize, 31usize, 2.0);
        let mut h = Vec::new();
        for i in 0..rows {
            for j in 0..cols {
                let (n, e) = (j as f64 * cell - 30.0, i as f64 * cell - 20.0);
                h.push(0.1 * n + 0.3 * e);
            }
        }
        let spec = WorldSpec {
            shapes: vec![Shape::Terrain { heights_m: h, rows, cols, cell_m: cell, material: "soil".into() }],
        };
        let w = World::build(&spec, 9.8).expect("world");
        let grid = w.terrain.clone().expect("grid");
        for &(n, e) in &[(0.0, 0.0), (20.0, -10.0), (-25.0, 15.0), (7.3, 3.1)] {
            let want = 0.1 * n + 0.3 * e;
            let ray = w.surface_height_m(n, e, 100.0).unwrap_or_else(|| panic!("no hit at ({n}, {e})"));
            assert!((ray - want).abs() < 1e-3, "ray at ({n}, {e}): {ray} vs {want}");
            assert!((grid.height_m(n, e) - want).abs() < 1e-9);
        }
    }

    #[test]
    fn an_extruded_l_building_stops_rays_on_its_roof_but_not_in_its_notch() {
        let l = vec![[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [4.0, 4.0], [4.0, 10.0], [0.0, 10.0]];
        let spec = WorldSpec {
            shapes: vec![
                Shape::Ground { half_size_m: 50.0, material: "grass".into() },
                Shape::Extrusion(Extrusion {
                    footprint_ne_m: l,
                    base_m: 0.0,
                    height_m: 12.0,
                    material: "concrete".into(),
                }),
            ],
        };
        let w = World::build(&spec, 9.8).expect("world");
        assert!((w.surface_height_m(2.0, 2.0, 50.0).expect("roof") - 12.0).abs() < 1e-3);
        assert!(w.surface_height_m(8.0, 8.0, 50.0).expect("ground").abs() < 1e-3, "the notch of the L is open");
    }

    /// A tree's crown: a 16-gon raised 3 m off the ground, 3 m deep. From above, rays stop
    /// on its top; level rays under it pass, and through it, stop on its side; from below,
    /// on its bottom.
    #[test]
    fn a_raised_extrusion_has_a_top_a_bottom_and_room_under_it() {
        let crown: Vec<[f64; 2]> = (0..16)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 16.0;
                [2.0 * a.cos(), 2.0 * a.sin()]
            })
            .collect();
        let spec = WorldSpec {
            shapes: vec![
                Shape::Ground { half_size_m: 50.0, material: "grass".into() },
                Shape::Extrusion(Extrusion {
                    footprint_ne_m: crown,
                    base_m: 3.0,
                    height_m: 6.0,
                    material: "foliage".into(),
                }),
            ],
        };
        let w = World::build(&spec, 9.8).expect("world");
        assert!((w.surface_height_m(0.5, -0.5, 50.0).expect("crown") - 6.0).abs() < 1e-3);
        assert!(w.surface_height_m(2.5, 0.0, 50.0).expect("ground").abs() < 1e-3, "beside the crown");
        let rays = w.ray_caster();
        let east = Vector3::new(0.0, 1.0, 0.0);
        assert_eq!(rays.cast_m(&Vector3::new(0.0, -10.0, -1.5), &east, 30.0), None, "under the crown");
        let side = rays.cast_m(&Vector3::new(0.0, -10.0, -4.5), &east, 30.0).expect("its side");
        assert!((side - 8.0).abs() < 0.05, "{side}");
        let up = rays.cast_m(&Vector3::new(0.0, 0.0, -1.0), &Vector3::new(0.0, 0.0, -1.0), 30.0).expect("its bottom");
        assert!((up - 2.0).abs() < 1e-3, "{up}");
    }

    #[test]
    fn terrain_height_interpolates_and_is_zero_outside() {
        let g = TerrainGrid { heights_m: vec![0.0, 2.0, 4.0, 6.0], rows: 2, cols: 2, cell_m: 10.0 };
        assert!((g.height_m(0.0, 0.0) - 3.0).abs() < 1e-12);
        assert!((g.height_m(5.0, -5.0) - 2.0).abs() < 1e-12);
        assert_eq!(g.height_m(100.0, 0.0), 0.0);
    }
}
