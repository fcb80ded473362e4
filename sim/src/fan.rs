//! Planar fans of rays (what a 2D scanning laser casts) against the static world.
//!
//! Every beam of a 2D scanner lies in one plane through the scanner. Instead of casting a
//! thousand rays through Rapier's BVH, the plane is cut with each static triangle near the
//! scanner once, which gives a 2D segment, and the segment is drawn into the beams whose
//! angles it spans, keeping the nearest range per beam (a one-dimensional depth buffer). The
//! surfaces are the colliders' own (cuboids, trimeshes and heightfields as triangles, see
//! [`crate::World::surface_meshes`]), in f64, so ranges agree with ray casts to well under a
//! millimetre; the exceptions are beams that graze an edge exactly, which either method may
//! call a hit or a miss. A triangle lying in the scan plane itself is not seen (a beam
//! sliding along a face has no defined range).
//!
//! Triangles are bucketed on a north-east grid so that a scan only looks at those within its
//! range; triangles larger than a few cells (a ground slab) are always looked at.

use nalgebra::{UnitQuaternion, Vector3};
use std::collections::HashMap;

/// Grid cell size, m.
const CELL_M: f64 = 8.0;
/// Triangles whose footprint spans more cells than this go to the always-tested list.
const MAX_CELLS_PER_TRIANGLE: i64 = 64;
/// The most cells of the dense grid (4 bytes each): 64 MB, a world of about 32 km square.
pub const MAX_GRID_CELLS: usize = 16 << 20;

/// The beams of a fan: angles `angle_min + i * increment` in the fan's x-y plane, measured
/// from its x axis towards its y axis.
#[derive(Debug, Clone)]
pub struct Fan {
    angle_min: f64,
    increment: f64,
    dirs: Vec<[f64; 2]>,
}

impl Fan {
    /// `beams` beams from `angle_min_rad`, `increment_rad` apart (increment > 0, the whole
    /// fan within one turn).
    pub fn new(angle_min_rad: f64, increment_rad: f64, beams: usize) -> Fan {
        let dirs = (0..beams)
            .map(|i| {
                let (s, c) = (angle_min_rad + i as f64 * increment_rad).sin_cos();
                [c, s]
            })
            .collect();
        Fan { angle_min: angle_min_rad, increment: increment_rad, dirs }
    }
    /// Number of beams.
    pub fn len(&self) -> usize {
        self.dirs.len()
    }
    /// True for a fan without beams.
    pub fn is_empty(&self) -> bool {
        self.dirs.is_empty()
    }
    /// Each beam's direction in the fan's plane: (cos, sin) of its angle.
    pub fn dirs(&self) -> &[[f64; 2]] {
        &self.dirs
    }
}

/// The static triangles of a world, bucketed for planar queries.
#[derive(Debug, Clone, Default)]
pub(crate) struct TriangleGrid {
    pub(crate) tris: Vec<[Vector3<f64>; 3]>,
    /// Unit normal of each triangle (by its winding).
    pub(crate) normal: Vec<Vector3<f64>>,
    /// Material (index into `material_names`) of each triangle's collider.
    pub(crate) material: Vec<u32>,
    pub(crate) material_names: Vec<String>,
    /// Outward unit normal of triangles on closed, consistently wound meshes: a ray
    /// from outside first meets such a solid on a face turned towards it, so faces turned away
    /// are skipped. `None` on open meshes (terrain), which are drawn from both sides.
    pub(crate) outward: Vec<Option<Vector3<f64>>>,
    /// Cell (north, east index) of the grid's first cell, and cells along north and east.
    origin_cell: (i64, i64),
    dims: (usize, usize),
    /// Triangles of cell `c` (row-major, north index major): `items[starts[c]..starts[c + 1]]`.
    starts: Vec<u32>,
    items: Vec<u32>,
    large: Vec<u32>,
}

fn cell_of(x: f64) -> i64 {
    (x / CELL_M).floor() as i64
}

/// Cells from `lo` to `hi` inclusive, `None` on overflow.
fn span(lo: i64, hi: i64) -> Option<i64> {
    hi.checked_sub(lo)?.checked_add(1)
}

/// For a closed mesh whose every edge is shared by two triangles wound consistently: +1 when
/// the winding's normals point outwards (positive enclosed volume), -1 when inwards; `None`
/// for an open or inconsistently wound mesh.
pub(crate) fn closed_mesh_sense(verts: &[Vector3<f64>], idx: &[[u32; 3]]) -> Option<f64> {
    let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
    for t in idx {
        for e in 0..3 {
            *edges.entry((t[e], t[(e + 1) % 3])).or_default() += 1;
        }
    }
    let closed = !idx.is_empty() && edges.iter().all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1));
    if !closed {
        return None;
    }
    let volume6: f64 = idx
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| verts[i as usize]);
            a.dot(&b.cross(&c))
        })
        .sum();
    (volume6.abs() > 1e-9).then(|| volume6.signum())
}

fn cross2(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

impl TriangleGrid {
    /// Buckets the triangles of the world's surface meshes; an error when the occupied cells
    /// span more than [`MAX_GRID_CELLS`] (sizes are computed with checked arithmetic, so no
    /// coordinate can overflow them into a small or a wrapped allocation).
    pub(crate) fn new(meshes: &[crate::SurfaceMesh]) -> Result<TriangleGrid, String> {
        let mut tris = Vec::new();
        let mut outward = Vec::new();
        let mut material = Vec::new();
        let mut material_names: Vec<String> = Vec::new();
        for m in meshes {
            outward.extend(m.outward_normals());
            let id = match material_names.iter().position(|n| *n == m.material) {
                Some(i) => i,
                None => {
                    material_names.push(m.material.clone());
                    material_names.len() - 1
                }
            };
            material.extend(std::iter::repeat_n(id as u32, m.triangles.len()));
            tris.extend(
                m.triangles.iter().map(|t| t.map(|i| Vector3::from(m.positions_ned[i as usize]).cast::<f64>())),
            );
        }
        let normal = tris
            .iter()
            .map(|t: &[Vector3<f64>; 3]| {
                let n = (t[1] - t[0]).cross(&(t[2] - t[0]));
                let len = n.norm();
                if len > 0.0 { n / len } else { Vector3::z() }
            })
            .collect();
        if tris.len() > u32::MAX as usize {
            return Err(format!("{} triangles: at most {}", tris.len(), u32::MAX));
        }
        let mut cells: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        let mut large = Vec::new();
        for (k, t) in tris.iter().enumerate() {
            let (lo_n, hi_n) = (t[0].x.min(t[1].x).min(t[2].x), t[0].x.max(t[1].x).max(t[2].x));
            let (lo_e, hi_e) = (t[0].y.min(t[1].y).min(t[2].y), t[0].y.max(t[1].y).max(t[2].y));
            let (i0, i1, j0, j1) = (cell_of(lo_n), cell_of(hi_n), cell_of(lo_e), cell_of(hi_e));
            let cells_of_triangle = span(i0, i1).and_then(|a| a.checked_mul(span(j0, j1)?));
            if cells_of_triangle.is_none_or(|n| n > MAX_CELLS_PER_TRIANGLE) {
                large.push(k as u32);
                continue;
            }
            for i in i0..=i1 {
                for j in j0..=j1 {
                    cells.entry((i, j)).or_default().push(k as u32);
                }
            }
        }
        // Dense (compressed rows) over the occupied cells' bounds: a lookup is an index.
        let i_min = cells.keys().map(|c| c.0).min().unwrap_or(0);
        let j_min = cells.keys().map(|c| c.1).min().unwrap_or(0);
        let extent =
            |lo: i64, hi: Option<i64>| hi.map_or(Some(0), |hi| span(lo, hi)).and_then(|n| usize::try_from(n).ok());
        let ni = extent(i_min, cells.keys().map(|c| c.0).max());
        let nj = extent(j_min, cells.keys().map(|c| c.1).max());
        let (ni, nj) = match (ni, nj) {
            (Some(ni), Some(nj)) if ni.checked_mul(nj).is_some_and(|n| n <= MAX_GRID_CELLS) => (ni, nj),
            _ => {
                return Err(format!(
                    "the surfaces span more than {MAX_GRID_CELLS} cells of {CELL_M} m: a world too large for the laser's grid"
                ));
            }
        };
        let mut starts = Vec::with_capacity(ni * nj + 1);
        let mut items = Vec::new();
        starts.push(0);
        for i in 0..ni as i64 {
            for j in 0..nj as i64 {
                if let Some(c) = cells.get(&(i + i_min, j + j_min)) {
                    items.extend_from_slice(c);
                }
                starts.push(items.len() as u32);
            }
        }
        Ok(TriangleGrid {
            tris,
            normal,
            material,
            material_names,
            outward,
            origin_cell: (i_min, j_min),
            dims: (ni, nj),
            starts,
            items,
            large,
        })
    }

    /// Indices of the triangles that may lie within `r` (horizontally) of `o`, once each.
    pub(crate) fn near(&self, o: &Vector3<f64>, r: f64) -> Vec<u32> {
        let mut out = self.large.clone();
        let mut seen = vec![0u64; self.tris.len().div_ceil(64)];
        let (ni, nj) = (self.dims.0 as i64, self.dims.1 as i64);
        let (i0, i1) =
            ((cell_of(o.x - r) - self.origin_cell.0).max(0), (cell_of(o.x + r) - self.origin_cell.0).min(ni - 1));
        let (j0, j1) =
            ((cell_of(o.y - r) - self.origin_cell.1).max(0), (cell_of(o.y + r) - self.origin_cell.1).min(nj - 1));
        for i in i0..=i1 {
            for j in j0..=j1 {
                let c = (i * nj + j) as usize;
                for &k in &self.items[self.starts[c] as usize..self.starts[c + 1] as usize] {
                    let (w, bit) = (k as usize / 64, 1u64 << (k % 64));
                    if seen[w] & bit == 0 {
                        seen[w] |= bit;
                        out.push(k);
                    }
                }
            }
        }
        out
    }

    /// Ranges of the fan's beams from `origin`, the fan's x and y axes in NED being
    /// `ned_from_fan` applied to x and y; `None` where a beam hits nothing within `max_m`.
    pub(crate) fn cast_fan(
        &self,
        fan: &Fan,
        origin: &Vector3<f64>,
        ned_from_fan: &UnitQuaternion<f64>,
        max_m: f64,
    ) -> Vec<Option<f64>> {
        let (best, _) = self.cast_fan_triangles(fan, origin, ned_from_fan, max_m);
        best.into_iter().map(|r| (r <= max_m).then_some(r)).collect()
    }

    /// Like [`TriangleGrid::cast_fan`], with what each beam hit (see [`FanHits`]).
    pub(crate) fn cast_fan_hits(
        &self,
        fan: &Fan,
        origin: &Vector3<f64>,
        ned_from_fan: &UnitQuaternion<f64>,
        max_m: f64,
    ) -> FanHits<'_> {
        let (ranges, tris) = self.cast_fan_triangles(fan, origin, ned_from_fan, max_m);
        FanHits { ranges, tris, max_m, grid: self }
    }

    /// The nearest range per beam (infinite for none) and the triangle it lies on.
    fn cast_fan_triangles(
        &self,
        fan: &Fan,
        origin: &Vector3<f64>,
        ned_from_fan: &UnitQuaternion<f64>,
        max_m: f64,
    ) -> (Vec<f64>, Vec<u32>) {
        let n_beams = fan.dirs.len();
        let mut best = vec![f64::INFINITY; n_beams];
        let mut best_tri = vec![0u32; n_beams];
        let ax = ned_from_fan * Vector3::x();
        let ay = ned_from_fan * Vector3::y();
        let normal = ned_from_fan * Vector3::z();
        const EPS: f64 = 1e-9;
        let turn = std::f64::consts::TAU;
        for k in self.near(origin, max_m) {
            let t = &self.tris[k as usize];
            let rel = [t[0] - origin, t[1] - origin, t[2] - origin];
            if self.outward[k as usize].is_some_and(|n| n.dot(&rel[0]) >= 0.0) {
                continue;
            }
            let d = [rel[0].dot(&normal), rel[1].dot(&normal), rel[2].dot(&normal)];
            if (d[0] > EPS && d[1] > EPS && d[2] > EPS) || (d[0] < -EPS && d[1] < -EPS && d[2] < -EPS) {
                continue;
            }
            // The points where the plane cuts the triangle's edges (or passes through a vertex).
            let mut pts: [[f64; 2]; 3] = [[0.0; 2]; 3];
            let mut np = 0;
            let to2 = |p: &Vector3<f64>| [p.dot(&ax), p.dot(&ay)];
            for e in 0..3 {
                let (a, b) = (e, (e + 1) % 3);
                if d[a].abs() <= EPS {
                    if np < 3 {
                        pts[np] = to2(&rel[a]);
                        np += 1;
                    }
                } else if (d[a] > 0.0) != (d[b] > 0.0) && d[b].abs() > EPS && np < 3 {
                    let p = rel[a] + (rel[b] - rel[a]) * (d[a] / (d[a] - d[b]));
                    pts[np] = to2(&p);
                    np += 1;
                }
            }
            if np < 2 {
                continue;
            }
            // The segment: the two points farthest apart (three only when a vertex is on the plane).
            let (mut a, mut b) = (pts[0], pts[1]);
            if np == 3 {
                let dist = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                for (i, j) in [(0, 2), (1, 2)] {
                    if dist(pts[i], pts[j]) > dist(a, b) {
                        (a, b) = (pts[i], pts[j]);
                    }
                }
            }
            let e = [b[0] - a[0], b[1] - a[1]];
            let side = cross2(a, e);
            // The segment passes through the scanner (or is a point): no defined range.
            if side.abs() < 1e-12 {
                continue;
            }
            // Nearest point of the segment beyond the range: nothing to draw.
            let e2 = e[0] * e[0] + e[1] * e[1];
            let s_near = (-(a[0] * e[0] + a[1] * e[1]) / e2).clamp(0.0, 1.0);
            let near = [a[0] + s_near * e[0], a[1] + s_near * e[1]];
            if near[0] * near[0] + near[1] * near[1] > max_m * max_m {
                continue;
            }
            // Order the ends counter-clockwise; the segment spans `span` (< pi) from `start`.
            if side < 0.0 {
                std::mem::swap(&mut a, &mut b);
            }
            let start = a[1].atan2(a[0]);
            let span = (b[1].atan2(b[0]) - start).rem_euclid(turn);
            let s0 = (start - fan.angle_min).rem_euclid(turn);
            let e = [b[0] - a[0], b[1] - a[1]];
            let ae = cross2(a, e);
            let mut draw = |lo: f64, hi: f64| {
                let i0 = ((lo - 1e-9) / fan.increment).ceil().max(0.0) as usize;
                let i1 = ((hi + 1e-9) / fan.increment).floor();
                if i1 < 0.0 {
                    return;
                }
                let i1 = (i1 as usize).min(n_beams.saturating_sub(1));
                if i0 > i1 {
                    return;
                }
                for ((&dir, best), tri) in fan.dirs[i0..=i1].iter().zip(&mut best[i0..=i1]).zip(&mut best_tri[i0..=i1])
                {
                    let de = cross2(dir, e);
                    if de.abs() < 1e-15 {
                        continue;
                    }
                    let r = ae / de;
                    let s = cross2(a, dir) / de;
                    if r > EPS && (-1e-9..=1.0 + 1e-9).contains(&s) && r < *best {
                        *best = r;
                        *tri = k;
                    }
                }
            };
            if n_beams > 0 {
                draw(s0, s0 + span);
                if s0 + span > turn {
                    draw(0.0, s0 + span - turn);
                }
            }
        }
        (best, best_tri)
    }
}

/// What the beams of a fan hit: each beam's range and the surface there.
pub struct FanHits<'a> {
    ranges: Vec<f64>,
    tris: Vec<u32>,
    max_m: f64,
    grid: &'a TriangleGrid,
}

impl FanHits<'_> {
    /// Number of beams.
    pub fn len(&self) -> usize {
        self.ranges.len()
    }
    /// True for a fan without beams.
    pub fn is_empty(&self) -> bool {
        self.ranges.is_empty()
    }
    /// Beam `i`'s range, m; `None` where it hit nothing within the range.
    pub fn range_m(&self, i: usize) -> Option<f64> {
        let r = self.ranges[i];
        (r <= self.max_m).then_some(r)
    }
    /// The surface beam `i` hit (when it hit one): its unit normal, by the triangle's
    /// winding (either side: turn it towards the beam), and its material, an index into
    /// [`crate::World::fan_materials`].
    pub fn surface(&self, i: usize) -> (Vector3<f64>, u32) {
        let k = self.tris[i] as usize;
        (self.grid.normal[k], self.grid.material[k])
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::world::{Block, Building, Door, Extrusion, Shape, Wall, World, WorldSpec};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub(crate) fn mixed_world() -> World {
        // A hall with rooms and doors, a yawed box, an L-shaped extrusion and rolling terrain.
        let (rows, cols, cell) = (41usize, 41usize, 2.5);
        let heights_m = (0..rows * cols)
            .map(|k| 0.8 * ((k / cols) as f64 * 0.3).sin() + 0.5 * ((k % cols) as f64 * 0.2).cos())
            .collect();
        let spec = WorldSpec {
            shapes: vec![
                Shape::Terrain { heights_m, rows, cols, cell_m: cell, material: "soil".into() },
                Shape::Building(Building {
                    center_ne_m: [5.0, 0.0],
                    size_m: [30.0, 16.0],
                    height_m: 8.0,
                    yaw_deg: 0.0,
                    wall_thickness_m: 0.3,
                    rooms: 2,
                    doors: vec![Door { wall: Wall::South, offset_m: 0.0, width_m: 2.0, height_m: 2.5 }],
                    material: "concrete".into(),
                }),
                Shape::Box(Block {
                    center_neu_m: [-20.0, 12.0, 3.0],
                    size_m: [4.0, 6.0, 6.0],
                    yaw_deg: 30.0,
                    material: "metal".into(),
                }),
                Shape::Extrusion(Extrusion {
                    footprint_ne_m: vec![
                        [-30.0, -30.0],
                        [-20.0, -30.0],
                        [-20.0, -26.0],
                        [-26.0, -26.0],
                        [-26.0, -20.0],
                        [-30.0, -20.0],
                    ],
                    base_m: 0.0,
                    height_m: 10.0,
                    material: "brick".into(),
                }),
            ],
        };
        World::build(&spec, 9.8).expect("world")
    }

    /// The fan gives the ranges Rapier's ray casts give, beam by beam, from random poses
    /// inside and outside the hall, level and tilted, for a 270 deg and a full-turn fan.
    #[test]
    fn fan_ranges_match_rapier_ray_casts() {
        let w = mixed_world();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut beams, mut agree, mut hits) = (0usize, 0usize, 0usize);
        for (fov_deg, n) in [(270.0f64, 1081usize), (360.0, 720)] {
            let fov = fov_deg.to_radians();
            let inc = if fov_deg == 360.0 { fov / n as f64 } else { fov / (n - 1) as f64 };
            let fan = Fan::new(-fov / 2.0, inc, n);
            for pose in 0..40 {
                let origin = Vector3::new(
                    rng.random_range(-25.0..25.0),
                    rng.random_range(-25.0..25.0),
                    -rng.random_range(0.5..9.0),
                );
                let tilt = if pose % 2 == 0 { 0.0 } else { 0.4 };
                let q = UnitQuaternion::from_euler_angles(
                    rng.random_range(-tilt..=tilt),
                    rng.random_range(-tilt..=tilt) + if pose % 5 == 0 { -1.5 } else { 0.0 },
                    rng.random_range(-3.0..3.0),
                );
                let got = w.cast_fan_m(&fan, &origin, &q, 30.0);
                let dirs = (0..n).map(|i| {
                    let (s, c) = (-fov / 2.0 + i as f64 * inc).sin_cos();
                    q * Vector3::new(c, s, 0.0)
                });
                let want = w.cast_rays_m(&origin, dirs, 30.0);
                // A scanner inside a solid (Rapier answers 0 for every beam) is not a place
                // the vehicle can be; the fan would see the solid's inner faces.
                if want.contains(&Some(0.0)) {
                    continue;
                }
                assert_eq!(got.len(), n);
                for (g, r) in got.iter().zip(&want) {
                    beams += 1;
                    hits += usize::from(r.is_some());
                    let same = match (g, r) {
                        (Some(a), Some(b)) => (a - b).abs() < 2e-3,
                        (None, None) => true,
                        _ => false,
                    };
                    agree += usize::from(same);
                }
            }
        }
        assert!(beams > 60_000, "most poses are outside solids: {beams} beams");
        assert!(hits > beams / 2, "the poses see the geometry: {hits} hits of {beams}");
        // Edge-grazing beams may differ; anything more is a bug.
        assert!(agree as f64 >= 0.999 * beams as f64, "{} of {beams} beams differ", beams - agree);
    }

    /// Boxes, buildings and extrusions are closed meshes whose faces are culled when turned
    /// away; terrain is open and drawn from both sides.
    #[test]
    fn closed_meshes_get_outward_normals_and_terrain_none() {
        let w = mixed_world();
        let g = &w.triangles;
        let closed = g.outward.iter().filter(|n| n.is_some()).count();
        let terrain = 2 * 40 * 40;
        assert_eq!(g.outward.len() - closed, terrain, "only the terrain is open");
        // Outward: the yawed box's faces point away from its centre.
        let centre = Vector3::new(-20.0, 12.0, -3.0);
        let mut checked = 0;
        for (t, n) in g.tris.iter().zip(&g.outward) {
            let c = (t[0] + t[1] + t[2]) / 3.0;
            if let Some(n) = n
                && (c - centre).norm() < 4.7
            {
                assert!(n.dot(&(c - centre)) > 0.0, "inward normal at {c:?}");
                checked += 1;
            }
        }
        assert_eq!(checked, 12, "the box's 12 triangles");
    }

    #[test]
    fn nothing_in_range_and_the_beam_order() {
        // One wall 5 m north, a fan of three beams along -y, x and +y (west, north, east): only
        // the middle one, along x, sees it, at 5 m.
        let spec = WorldSpec {
            shapes: vec![Shape::Box(Block {
                center_neu_m: [5.5, 0.0, 0.0],
                size_m: [1.0, 4.0, 10.0],
                yaw_deg: 0.0,
                material: "concrete".into(),
            })],
        };
        let w = World::build(&spec, 9.8).expect("world");
        let fan = Fan::new(-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2, 3);
        let r = w.cast_fan_m(&fan, &Vector3::zeros(), &UnitQuaternion::identity(), 30.0);
        assert_eq!(r[0], None);
        assert!((r[1].expect("wall") - 5.0).abs() < 1e-6, "{r:?}");
        assert_eq!(r[2], None);
        assert_eq!(w.cast_fan_m(&fan, &Vector3::zeros(), &UnitQuaternion::identity(), 4.0)[1], None, "beyond max");
        assert!(!fan.is_empty() && fan.len() == 3);
    }
}
