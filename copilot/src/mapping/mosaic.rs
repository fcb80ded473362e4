//! Mosaicing (thesis 4.4) and the map's georeferencing (4.5): every image is projected onto
//! an imaginary flat ground through its camera pose, and the overlaps are blended.
//!
//! The map is built north-aligned from the start, on a regular latitude-longitude grid
//! (WGS84, square pixels of `gsd_m` at the map's centre): the thesis rotates its map to
//! north after stitching in Bundler's arbitrary frame; here the poses are already in the
//! world's frame (the geotags, refined by the adjustment), so each map pixel's ground point
//! is known and the image pixel that saw it is found by projecting that point into each
//! image through the camera's lens (inverse warping: no holes, no resampling twice). The
//! grid's north-east offsets use the meridian and prime-vertical radii at the map's origin
//! (a local linearisation: under 1 cm across a few hundred metres).
//!
//! Blending: each image's pixel is weighted by the square of its distance to the image's
//! nearest edge (feathering), so seams fall where neighbouring images are equally far from
//! their edges and no image's border shows, and by the square of the camera's height over
//! its range to the point (its pixels' ground size, relatively): where an oblique image
//! overlaps a nearer or a nadir one, the finer pixels win. An oblique image maps the
//! ground up to [`MAX_GROUND_RANGE_AGL`] times the camera's height away (rays about 14 deg
//! below the horizon): farther, and above the horizon, there is nothing a map can use.

use super::Camera;
use super::georef::Affine;
use msgs::geo::{Lla, LocalFrame, WGS84_A_M, WGS84_E2};
use nalgebra::Vector3;

/// A north-aligned grid of map pixels in latitude and longitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoGrid {
    /// Latitude of the top edge, deg.
    pub north_deg: f64,
    /// Longitude of the left edge, deg.
    pub west_deg: f64,
    /// A pixel's height, deg of latitude.
    pub dlat_deg: f64,
    /// A pixel's width, deg of longitude.
    pub dlon_deg: f64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

impl GeoGrid {
    /// Latitude of the bottom edge, deg.
    pub fn south_deg(&self) -> f64 {
        self.north_deg - self.dlat_deg * self.height as f64
    }

    /// Longitude of the right edge, deg.
    pub fn east_deg(&self) -> f64 {
        self.west_deg + self.dlon_deg * self.width as f64
    }

    /// The pixel (column, row, fractional; `(0.5, 0.5)` the top-left pixel's centre) of a
    /// point.
    pub fn pixel(&self, lat_deg: f64, lon_deg: f64) -> [f64; 2] {
        [(lon_deg - self.west_deg) / self.dlon_deg, (self.north_deg - lat_deg) / self.dlat_deg]
    }

    /// The point at a pixel position (as [`GeoGrid::pixel`] gives it), deg.
    pub fn lat_lon(&self, px: [f64; 2]) -> [f64; 2] {
        [self.north_deg - px[1] * self.dlat_deg, self.west_deg + px[0] * self.dlon_deg]
    }
}

/// Metres per degree of latitude and of longitude at a latitude (WGS84 meridian and
/// prime-vertical radii).
pub fn metres_per_deg(lat_deg: f64) -> [f64; 2] {
    let s = lat_deg.to_radians().sin();
    let w = 1.0 - WGS84_E2 * s * s;
    let meridian = WGS84_A_M * (1.0 - WGS84_E2) / w.powf(1.5);
    let prime = WGS84_A_M / w.sqrt();
    [meridian.to_radians(), (prime * lat_deg.to_radians().cos()).to_radians()]
}

/// One image as the mosaic uses it: its pixels and its camera pose in the map's local NED
/// frame.
pub struct View<'a> {
    /// Row-major RGB.
    pub rgb: &'a [u8],
    /// Camera position, local NED, m.
    pub position_ned_m: Vector3<f64>,
    /// `camera_from_ned`.
    pub camera_from_ned: nalgebra::Matrix3<f64>,
}

/// The blended map: RGBA (alpha 0 where no image saw the ground) on its grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Mosaic {
    /// Where each pixel lies.
    pub grid: GeoGrid,
    /// Row-major RGBA.
    pub rgba: Vec<u8>,
}

impl Mosaic {
    /// Fraction of the grid's pixels that some image covers.
    pub fn coverage(&self) -> f64 {
        let covered = self.rgba.chunks_exact(4).filter(|p| p[3] > 0).count();
        covered as f64 / (self.grid.width * self.grid.height).max(1) as f64
    }
}

/// The farthest ground point an image maps, horizontally, in camera heights over the plane.
pub const MAX_GROUND_RANGE_AGL: f64 = 4.0;

/// Where a ray from a camera at `position` lands on the plane `plane_down_m`, north-east,
/// clipped to [`MAX_GROUND_RANGE_AGL`] (a ray that misses the plane, or meets it farther,
/// gives the point at that distance in its direction); `None` when the camera is not above
/// the plane or the ray is vertical upwards.
fn ground_point(position: &Vector3<f64>, dir: &Vector3<f64>, plane_down_m: f64) -> Option<[f64; 2]> {
    let agl = plane_down_m - position.z;
    if !(agl > 0.0) {
        return None;
    }
    let limit = MAX_GROUND_RANGE_AGL * agl;
    let horizontal = dir.xy().norm();
    if dir.z > 1e-6 && agl / dir.z * horizontal <= limit {
        let t = agl / dir.z;
        return Some([position.x + t * dir.x, position.y + t * dir.y]);
    }
    (horizontal > 1e-9).then(|| [position.x + dir.x / horizontal * limit, position.y + dir.y / horizontal * limit])
}

/// Where a view's image border lands on the plane `plane_down_m` (local NED), sampled along
/// the edges and clipped to [`MAX_GROUND_RANGE_AGL`]; `None` when the camera is not above
/// the plane.
pub fn footprint(cam: &Camera, v: &View<'_>, plane_down_m: f64) -> Option<Vec<[f64; 2]>> {
    let (w, h) = (f64::from(cam.pinhole.width_px) - 1.0, f64::from(cam.pinhole.height_px) - 1.0);
    let mut border = Vec::new();
    for k in 0..=8 {
        let f = f64::from(k) / 8.0;
        border.extend([[f * w, 0.0], [w, f * h], [(1.0 - f) * w, h], [0.0, (1.0 - f) * h]]);
    }
    let ned_from_camera = v.camera_from_ned.transpose();
    border
        .iter()
        .map(|px| {
            ground_point(&v.position_ned_m, &(ned_from_camera * cam.distortion.ray(&cam.pinhole, *px)), plane_down_m)
        })
        .collect()
}

/// The grid that holds every footprint, with square pixels of `gsd_m`.
pub fn grid_around(frame: &LocalFrame, footprints: &[Vec<[f64; 2]>], gsd_m: f64) -> Option<GeoGrid> {
    let pts = footprints.iter().flatten();
    let (mut n0, mut n1, mut e0, mut e1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in pts {
        n0 = n0.min(p[0]);
        n1 = n1.max(p[0]);
        e0 = e0.min(p[1]);
        e1 = e1.max(p[1]);
    }
    if !(n1 > n0 && e1 > e0 && gsd_m > 0.0) {
        return None;
    }
    let o = frame.origin();
    let [m_lat, m_lon] = metres_per_deg(o.lat_deg());
    let (width, height) = (((e1 - e0) / gsd_m).ceil() as usize, ((n1 - n0) / gsd_m).ceil() as usize);
    Some(GeoGrid {
        north_deg: o.lat_deg() + n1 / m_lat,
        west_deg: o.lon_deg() + e0 / m_lon,
        dlat_deg: gsd_m / m_lat,
        dlon_deg: gsd_m / m_lon,
        width,
        height,
    })
}

/// Bilinear RGB at an image position, `None` outside.
fn sample(rgb: &[u8], w: usize, h: usize, u: f64, v: f64) -> Option<[f32; 3]> {
    if !(u >= 0.0 && v >= 0.0 && u <= (w - 1) as f64 && v <= (h - 1) as f64) {
        return None;
    }
    let (x0, y0) = ((u as usize).min(w - 2), (v as usize).min(h - 2));
    let (fx, fy) = ((u - x0 as f64) as f32, (v - y0 as f64) as f32);
    let px = |x: usize, y: usize, c: usize| f32::from(rgb[(y * w + x) * 3 + c]);
    let mut out = [0.0; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let top = px(x0, y0, c) * (1.0 - fx) + px(x0 + 1, y0, c) * fx;
        let bottom = px(x0, y0 + 1, c) * (1.0 - fx) + px(x0 + 1, y0 + 1, c) * fx;
        *o = top * (1.0 - fy) + bottom * fy;
    }
    Some(out)
}

/// The blend's weight of an image's pixel `edge_px` from the image's nearest edge that sees
/// a ground point at `range_m` from a camera `agl_m` above the plane.
pub fn weight(edge_px: f64, agl_m: f64, range_m: f64) -> f64 {
    let edge = edge_px + 0.5;
    edge * edge * (agl_m / range_m).powi(2)
}

/// The mosaic of `views` on `grid` over the plane `plane_down_m` (local NED of `frame`);
/// with `to_world` (the control points' Eq. 4.5, from the plane's north-east in `frame` to
/// the world's), each map pixel shows the plane's point that it maps to the pixel's place.
pub fn blend(
    cam: &Camera,
    frame: &LocalFrame,
    views: &[View<'_>],
    plane_down_m: f64,
    grid: GeoGrid,
    to_world: Option<&Affine>,
) -> Mosaic {
    let from_world = to_world.and_then(Affine::inverse);
    let o = frame.origin();
    let [m_lat, m_lon] = metres_per_deg(o.lat_deg());
    let north_of_row: Vec<f64> =
        (0..grid.height).map(|r| (grid.lat_lon([0.0, r as f64 + 0.5])[0] - o.lat_deg()) * m_lat).collect();
    let east_of_col: Vec<f64> =
        (0..grid.width).map(|c| (grid.lat_lon([c as f64 + 0.5, 0.0])[1] - o.lon_deg()) * m_lon).collect();
    let (w, h) = (cam.pinhole.width_px as usize, cam.pinhole.height_px as usize);
    let mut acc = vec![[0.0f32; 4]; grid.width * grid.height];
    let (gsd_n, gsd_e) = (grid.dlat_deg * m_lat, grid.dlon_deg * m_lon);
    for v in views {
        let Some(mut fp) = footprint(cam, v, plane_down_m) else { continue };
        if let Some(f) = to_world {
            fp.iter_mut().for_each(|p| *p = f.apply(*p));
        }
        let agl = plane_down_m - v.position_ned_m.z;
        let limit2 = (MAX_GROUND_RANGE_AGL * agl).powi(2);
        let rows = fp.iter().map(|p| ((north_of_row[0] - p[0]) / gsd_n).round() as i64);
        let cols = fp.iter().map(|p| ((p[1] - east_of_col[0]) / gsd_e).round() as i64);
        let (r0, r1) = (rows.clone().min().unwrap_or(0).max(0), rows.max().unwrap_or(-1).min(grid.height as i64 - 1));
        let (c0, c1) = (cols.clone().min().unwrap_or(0).max(0), cols.max().unwrap_or(-1).min(grid.width as i64 - 1));
        for r in r0..=r1 {
            let n = north_of_row[r as usize];
            for c in c0..=c1 {
                let at = [n, east_of_col[c as usize]];
                let [pn, pe] = from_world.as_ref().map_or(at, |f| f.apply(at));
                let p = Vector3::new(pn, pe, plane_down_m) - v.position_ned_m;
                if p.xy().norm_squared() > limit2 {
                    continue;
                }
                let Some([u, vv]) = cam.distortion.project(&cam.pinhole, &(v.camera_from_ned * p), 0.1) else {
                    continue;
                };
                let Some(rgb) = sample(v.rgb, w, h, u, vv) else { continue };
                let edge = u.min(vv).min((w - 1) as f64 - u).min((h - 1) as f64 - vv);
                let wt = weight(edge, agl, p.norm()) as f32;
                let a = &mut acc[r as usize * grid.width + c as usize];
                for k in 0..3 {
                    a[k] += wt * rgb[k];
                }
                a[3] += wt;
            }
        }
    }
    let mut rgba = Vec::with_capacity(acc.len() * 4);
    for a in &acc {
        if a[3] > 0.0 {
            rgba.extend([(a[0] / a[3]).round() as u8, (a[1] / a[3]).round() as u8, (a[2] / a[3]).round() as u8, 255]);
        } else {
            rgba.extend([0, 0, 0, 0]);
        }
    }
    Mosaic { grid, rgba }
}

/// A point's local NED north and east in `frame` by the same linearisation as the grid.
pub fn north_east(frame: &LocalFrame, p: &Lla) -> [f64; 2] {
    let o = frame.origin();
    let [m_lat, m_lon] = metres_per_deg(o.lat_deg());
    [(p.lat_deg() - o.lat_deg()) * m_lat, (p.lon_deg() - o.lon_deg()) * m_lon]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metres_per_degree_match_the_geodetic_frame() {
        // The linearisation against the exact local frame, 150 m away.
        let frame = LocalFrame::new(Lla::from_deg(50.2245, 5.3440, 240.0));
        let [m_lat, m_lon] = metres_per_deg(50.2245);
        for (n, e) in [(150.0, 0.0), (0.0, -150.0), (100.0, 120.0)] {
            let p = frame.lla_from_ned(&Vector3::new(n, e, 0.0));
            let back = [(p.lat_deg() - 50.2245) * m_lat, (p.lon_deg() - 5.3440) * m_lon];
            assert!((back[0] - n).abs() < 0.01 && (back[1] - e).abs() < 0.01, "{back:?} for {n}, {e}");
        }
    }
}
