//! The CPU's per-pixel pass: sea and sky where no solid was drawn, vignetting, noise, fixed pattern, decoding the readback.

use super::*;
use crate::radiometry::{self};
use crate::render::{FrameUniform, SurfaceUniform};
use nalgebra::Vector3;

/// A decoded readback: final counts, instance ids, per-instance pixel counts and boxes.
pub(crate) struct Decoded {
    pub(crate) counts: Vec<u16>,
    pub(crate) instances: Vec<u16>,
    pub(crate) boxes: Vec<(u32, Option<[u32; 4]>)>,
}

/// Per-instance (pixels, x0, y0, x1, y1).
pub(crate) type BoxStats = Vec<(u32, u32, u32, u32, u32)>;

/// What the CPU adds to the renderer's noise-free signal, per pixel (the renderer writes
/// `offset + gain * L` in quarter counts; see `thermal.wgsl`): first the optics, the
/// point-spread function `psf` (a separable 5-tap kernel, [`psf_kernel`]) over the signal,
/// then `counts = offset + (blurred - offset) * (1 - v_col[x] - v_row[y]) + fpn_col[x] +
/// fpn_row[y] + sigma * n(x, y, seed)`, rounded to 14 bits (the detector's noise and
/// offsets come after the lens). Vignetting, `1 - strength * r^2` with r^2
/// normalised to 1 at the farthest image corner, splits into a column and a row term. The temporal
/// noise `n` is an Irwin-Hall sum of four 8-bit uniforms from one integer hash of pixel index
/// and frame seed, scaled to unit variance (mean 510, variance 4 (256^2 - 1) / 12 = 147.80^2).
/// Done here rather than in the fragment shader because llvmpipe pays ~0.5 ms a frame for the
/// fragment position alone, while this loop vectorises into the pass that decodes the
/// readback anyway.
pub(crate) struct PixelModel<'a> {
    pub(crate) fpn_columns: &'a [f32],
    pub(crate) fpn_rows: &'a [f32],
    pub(crate) vignetting_columns: &'a [f32],
    pub(crate) vignetting_rows: &'a [f32],
    pub(crate) offset: f32,
    pub(crate) noise_counts: f32,
    pub(crate) seed: u32,
    /// The point-spread function's taps at 0, 1 and 2 pixels (sum of all five: 1).
    pub(crate) psf: [f32; 3],
    /// Motion blur: `(dx, dy, weight)` taps (pixels, summing to one), none when the image
    /// moves less than a quarter pixel in the detector's time constant ([`motion_taps`]).
    pub(crate) motion: Option<Vec<[f32; 3]>>,
}

/// The motion blur of a microbolometer: each pixel's signal follows the scene through a
/// first-order lag (the detector's thermal time constant `tau_s`), so a frame holds an
/// exponentially weighted past, `I(u) = integral of exp(-s / tau) / tau * S(u + vel s) ds`
/// for an image moving at `vel` px/s. Taps every half pixel along the motion out to four
/// time constants (at most 16; the kernel is normalised), or `None` below a quarter pixel
/// of smear (`|vel| tau`).
pub fn motion_taps(vel_px_s: [f64; 2], tau_s: f64) -> Option<Vec<[f32; 3]>> {
    let speed = vel_px_s[0].hypot(vel_px_s[1]);
    let smear_px = speed * tau_s;
    if !(smear_px >= 0.25) {
        return None;
    }
    let n = ((4.0 * smear_px / 0.5).ceil() as usize).clamp(2, 16);
    let ds = 4.0 * tau_s / n as f64;
    let taps: Vec<[f64; 3]> = (0..n)
        .map(|k| {
            let (s0, s1) = (k as f64 * ds, (k + 1) as f64 * ds);
            let w = (-s0 / tau_s).exp() - (-s1 / tau_s).exp();
            let s = 0.5 * (s0 + s1);
            [vel_px_s[0] * s, vel_px_s[1] * s, w]
        })
        .collect();
    let sum: f64 = taps.iter().map(|t| t[2]).sum();
    Some(taps.iter().map(|t| [t[0] as f32, t[1] as f32, (t[2] / sum) as f32]).collect())
}

/// How fast the image moves at its centre, px/s, for a camera with intrinsics `k`: its
/// rotation, and its translation over what the optical axis meets (the water, or else the
/// ground plane at the origin's height; none when the axis is within 3 deg of the horizon).
/// A static point at depth `Z` on the axis moves in the camera frame as `-omega x p - v`.
pub(crate) fn image_velocity_px_s(k: &msgs::camera::Pinhole, pose: &CameraPose, water_z_m: Option<f64>) -> [f64; 2] {
    let w = pose.motion.omega_in_camera_rad_s;
    let axis = pose.ned_from_camera * Vector3::z();
    let depth = (water_z_m.unwrap_or(0.0) - pose.position_ned.z) / axis.z;
    let v = pose.ned_from_camera.inverse() * pose.motion.v_in_ned_mps;
    let (tx, ty) = if axis.z > 0.05 && depth > 0.5 { (v.x / depth, v.y / depth) } else { (0.0, 0.0) };
    [k.fx_px * (-w.y - tx), k.fy_px * (w.x - ty)]
}

/// The motion smear of one frame, its column tables worked out once for all its rows: per
/// tap, the fraction from each column's left sample towards the right one, and the runs of
/// columns `(first, end, first's left sample)` whose left samples are consecutive (the
/// image's inside: all but the clamped edges), read as slices, which the compiler vectorises.
pub(crate) struct Smear<'a> {
    taps: &'a [[f32; 3]],
    columns: Vec<(Vec<f32>, Vec<Run>)>,
}

/// Columns `first..end` whose left samples are consecutive from `first`'s.
type Run = (usize, usize, usize);

impl<'a> Smear<'a> {
    /// The smear by `taps` of frames `w` wide.
    pub(crate) fn new(taps: &'a [[f32; 3]], w: usize) -> Smear<'a> {
        let wm = (w - 1) as f32;
        let columns = taps
            .iter()
            .map(|&[dx, _, _]| {
                // The clamped coordinate is never negative, so truncation is its floor.
                let (x0s, fxs): (Vec<usize>, Vec<f32>) = (0..w)
                    .map(|x| {
                        let sx = (x as f32 + dx).clamp(0.0, wm);
                        let x0 = ((sx as u32) as f32).min(wm - 1.0).max(0.0);
                        (x0 as usize, sx - x0)
                    })
                    .unzip();
                let mut runs = Vec::new();
                let mut start = 0;
                for x in 1..=w {
                    if x == w || x0s[x] != x0s[x - 1] + 1 {
                        runs.push((start, x, x0s[start]));
                        start = x;
                    }
                }
                (fxs, runs)
            })
            .collect();
        Smear { taps, columns }
    }
}

/// Rows `y0..` of `src` (`w x h`, `w` as the smear's) smeared by the motion taps (bilinear,
/// clamped at the image's edges) into `out`. Each tap's sample is at `(x + dx, y + dy)`
/// clamped to the image, its column part depending on `x` and the tap only and its row
/// part on `y` and the tap only: both are worked out once (the columns once a frame,
/// [`Smear::new`], the rows once a row), not once per pixel and tap, and the taps are
/// summed per pixel in order, so the result is the per-pixel formula's to the bit
/// (`reference_smear` in the tests).
pub(crate) fn smear_rows(src: &[f32], w: usize, h: usize, y0: usize, smear: &Smear, out: &mut [f32]) {
    let hm = (h - 1) as f32;
    let mut acc = vec![0.0f32; w];
    for (k, row) in out.chunks_exact_mut(w).enumerate() {
        let y = (y0 + k) as f32;
        acc.fill(0.0);
        for (&[_, dy, wt], (fxs, runs)) in smear.taps.iter().zip(&smear.columns) {
            let sy = (y + dy).clamp(0.0, hm);
            let r0 = ((sy as u32) as f32).min(hm - 1.0).max(0.0);
            let fy = sy - r0;
            let (top_row, bottom_row) = (&src[r0 as usize * w..], &src[(r0 as usize + 1) * w..]);
            for &(a, b, base) in runs {
                let n = b - a;
                let (t0, t1) = (&top_row[base..base + n], &top_row[base + 1..base + 1 + n]);
                let (b0, b1) = (&bottom_row[base..base + n], &bottom_row[base + 1..base + 1 + n]);
                let rows = t0.iter().zip(t1).zip(b0.iter().zip(b1));
                for ((o, &fx), ((&t0, &t1), (&b0, &b1))) in acc[a..b].iter_mut().zip(&fxs[a..b]).zip(rows) {
                    let top = t0 + (t1 - t0) * fx;
                    let bottom = b0 + (b1 - b0) * fx;
                    *o += wt * (top + (bottom - top) * fy);
                }
            }
        }
        row.copy_from_slice(&acc);
    }
}

/// The thermal camera's point-spread function as a separable 5-tap kernel `[w0, w1, w2]`
/// (the taps at offsets 0, +-1, +-2 px): a Gaussian of `sigma_px` (the lens: diffraction and
/// aberrations) integrated over each one-pixel detector, i.e. the Gaussian convolved with
/// the pixel's box and sampled at the pixel centres, normalised to sum to one. The scene is
/// sampled at pixel centres (no supersampling: four times the fragments would break the
/// frame budget), so the kernel stands in for the detector's integration too.
pub fn psf_kernel(sigma_px: f64) -> [f32; 3] {
    if sigma_px <= 1e-3 {
        return [1.0, 0.0, 0.0];
    }
    let cdf = |x: f64| 0.5 * (1.0 + erf(x / (std::f64::consts::SQRT_2 * sigma_px)));
    let tap = |k: f64| cdf(k + 0.5) - cdf(k - 0.5);
    let [w0, w1, w2] = [tap(0.0), tap(1.0), tap(2.0)];
    let sum = w0 + 2.0 * (w1 + w2);
    [(w0 / sum) as f32, (w1 / sum) as f32, (w2 / sum) as f32]
}

/// The error function, to 1.2e-7 (Numerical Recipes' erfc Chebyshev fit).
pub(crate) fn erf(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98 + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * poly.exp();
    if x >= 0.0 { 1.0 - erfc } else { erfc - 1.0 }
}

/// Vignetting's column and row terms: `strength * ((x - cx) / fx)^2 / r2_corner` and the same
/// in y, where `r2_corner` is the farthest image corner's, so that the farthest corner loses
/// exactly `strength` of the signal.
pub(crate) fn vignetting_terms(c: &CameraCalibration, strength: f64) -> (Vec<f32>, Vec<f32>) {
    let msgs::camera::Pinhole { fx_px: fx, fy_px: fy, cx_px: cx, cy_px: cy, .. } = c.pinhole();
    let far = |c: f64, n: u32| c.abs().max((n as f64 - 1.0 - c).abs());
    let r2_corner = (far(cx, c.width_px) / fx).powi(2) + (far(cy, c.height_px) / fy).powi(2);
    let terms = |n: u32, c: f64, f: f64| -> Vec<f32> {
        (0..n).map(|i| (strength * ((i as f64 - c) / f).powi(2) / r2_corner) as f32).collect()
    };
    (terms(c.width_px, cx, fx), terms(c.height_px, cy, fy))
}

/// The sea and the sky of a thermal frame, shaded on the CPU wherever the rasteriser drew no
/// solid (its target is cleared to `u32::MAX`). The sky is a dome whose radiance runs from
/// the zenith's to near the air's at the horizon (the path through the air grows as
/// 1 / sin(elevation)): the horizon's weighted by (1 - sin(elevation))^4, the zenith's by the
/// rest. The sea is the water plane, unbounded: its emissivity follows Schlick's Fresnel
/// approximation on a wave-perturbed normal (two crossing wave trains, long and short, each
/// faded out where a pixel spans more than a fraction of its wavelength rather than aliased
/// into a moire), it reflects the sky at the mirrored ray's elevation, and the path to it
/// attenuates and adds the air's radiance. Rays are the pinhole's (the renderer's projection),
/// each pixel's through its centre. A camera at or below the water level sees only sky here
/// (cameras fly above the water; what lies under it is not drawn).
///
/// Why not on the rasteriser: llvmpipe spends ~0.75 ms on a full screen of fragments before
/// shading any, and the sea's shading doubles that; this loop, vectorised and split over the
/// two decode threads, takes a fraction of it. The arithmetic is f32 throughout and free of
/// library calls (`exp` and the waves' sine are polynomial, rounding by the 2^23 trick) so
/// that the compiler vectorises it.
pub(crate) struct Background {
    /// Ray (NED, not normalised) of pixel (x, y): `corner + x * step_x + y * step_y`.
    pub(crate) corner: [f32; 3],
    pub(crate) step_x: [f32; 3],
    pub(crate) step_y: [f32; 3],
    /// Camera position, NED m.
    pub(crate) camera: [f32; 3],
    /// Water below the camera: depth of its level under the camera (m, > 0), W(T_water),
    /// normal-incidence reflectance, wave slope sigma.
    pub(crate) water: Option<[f32; 4]>,
    /// Extinction 1/m, W(T_atm), W(sky zenith), W(sky horizon).
    pub(crate) atmosphere: [f32; 4],
    /// Offset counts, gain counts per radiance.
    pub(crate) response: [f32; 2],
    /// Time, s; fx (pixels).
    pub(crate) time_s: f32,
    pub(crate) fx: f32,
}

/// 1.5 * 2^23: adding and subtracting it rounds an f32 below 2^22 in magnitude to the
/// nearest integer; the sum's low mantissa bits are that integer.
pub(crate) const ROUND_MAGIC: f32 = 12_582_912.0;

/// `exp(x)` for x <= 0 (clamped at -80), to 1e-5 relative: 2^(x log2 e) split into an integer
/// power (built in the exponent bits) and a degree-5 polynomial for the fraction.
#[inline(always)]
pub(crate) fn exp_neg(x: f32) -> f32 {
    let y = x.max(-80.0) * std::f32::consts::LOG2_E;
    let shifted = y + ROUND_MAGIC;
    let r = shifted - ROUND_MAGIC;
    let f = y - r;
    let i = shifted.to_bits() as i32 - ROUND_MAGIC.to_bits() as i32;
    let p = 1.0
        + f * (std::f32::consts::LN_2
            + f * (0.240_226_5 + f * (0.055_504_11 + f * (0.009_618_129 + f * 0.001_333_355))));
    p * f32::from_bits(((i + 127) as u32) << 23)
}

/// A sine-like wave (parabolic segments, within 6 % of sin): `4 h (1 - |h|)` on the phase
/// wrapped to -1..1 half-turns.
#[inline(always)]
pub(crate) fn wave(x: f32) -> f32 {
    let u = x * 0.159_154_94;
    let h = 2.0 * (u - ((u + ROUND_MAGIC) - ROUND_MAGIC));
    4.0 * h * (1.0 - h.abs())
}

impl Background {
    pub(crate) fn new(
        c: &CameraCalibration,
        pose: &CameraPose,
        frame: &FrameUniform,
        scene: &Scene,
        surfaces: &[SurfaceUniform],
    ) -> Background {
        let r = pose.ned_from_camera.matrix();
        let msgs::camera::Pinhole { fx_px: fx, fy_px: fy, cx_px: cx, cy_px: cy, .. } = c.pinhole();
        let col = |i: usize| Vector3::new(r[(0, i)], r[(1, i)], r[(2, i)]);
        let corner = col(2) - col(0) * (cx / fx) - col(1) * (cy / fy);
        let step_x = col(0) / fx;
        let step_y = col(1) / fy;
        let f = |v: Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        let water = match (scene.water_z_m, scene.water_surface.and_then(|i| surfaces.get(i))) {
            (Some(z), Some(u)) if z > pose.position_ned.z => {
                Some([(z - pose.position_ned.z) as f32, u.thermal[0], 1.0 - u.thermal[1], frame.sea[0]])
            }
            _ => None,
        };
        Background {
            corner: f(corner),
            step_x: f(step_x),
            step_y: f(step_y),
            camera: f(pose.position_ned),
            water,
            atmosphere: frame.atmosphere,
            response: [frame.response[0], frame.response[1]],
            time_s: frame.camera[3],
            fx: fx as f32,
        }
    }

    /// Sky radiance along a unit direction's NED z.
    #[inline(always)]
    pub(crate) fn sky(&self, z: f32) -> f32 {
        let below = 1.0 - (-z).clamp(0.0, 1.0);
        let b2 = below * below;
        let [_, _, zenith, horizon] = self.atmosphere;
        zenith + (horizon - zenith) * (b2 * b2)
    }

    /// The background's counts (before vignetting, noise and fixed pattern) along row `y`.
    #[inline(always)]
    pub(crate) fn row(&self, y: usize, out: &mut [f32]) {
        let yf = y as f32;
        let base = [0, 1, 2].map(|i| self.corner[i] + yf * self.step_y[i]);
        let [sx, sy, sz] = self.step_x;
        let [k, w_atm, _, _] = self.atmosphere;
        let [offset, gain] = self.response;
        let (t, inv_fx) = (self.time_s, 1.0 / self.fx);
        let [cn, ce, _] = self.camera;
        // The ray's z is linear along the row: its ends tell whether the sea shows at all.
        let z_ends = [base[2], base[2] + sz * (out.len() as f32 - 1.0)];
        let sea = self.water.filter(|_| z_ends.iter().any(|&z| z > 0.0));
        for (x, o) in out.iter_mut().enumerate() {
            let xf = x as f32;
            let (dx, dy, dz) = (base[0] + xf * sx, base[1] + xf * sy, base[2] + xf * sz);
            let inv = 1.0 / (dx * dx + dy * dy + dz * dz).sqrt();
            let (ux, uy, uz) = (dx * inv, dy * inv, dz * inv);
            let mut radiance = self.sky(uz);
            if let Some([depth, w_water, r0, slope]) = sea {
                let inv_down = 1.0 / uz.max(1e-4);
                let d = depth * inv_down;
                let (pn, pe) = (cn + ux * d, ce + uy * d);
                // Metres of sea one pixel spans here, d / (fx max(uz, 0.05)); trains shorter
                // than a few pixels fade.
                let footprint = d * inv_down.min(20.0) * inv_fx;
                let long = (1.0 - footprint * (0.36 / 1.5)).clamp(0.0, 1.0);
                let short = (1.0 - footprint * (2.97 / 1.5)).clamp(0.0, 1.0);
                let w1 = long * wave(0.31 * pn + 0.17 * pe + 1.3 * t);
                let w3 = long * wave(0.23 * pe - 0.29 * pn + 1.1 * t);
                let gx = w1 + 0.3 * w3 + 0.45 * short * wave(2.3 * pn - 1.9 * pe + 3.7 * t);
                let gy = w3 - 0.3 * w1 + 0.45 * short * wave(2.7 * pe + 2.1 * pn + 4.1 * t);
                let (nx, ny) = (slope * gx, slope * gy);
                let n_inv = 1.0 / (nx * nx + ny * ny + 1.0).sqrt();
                let (nx, ny, nz) = (nx * n_inv, ny * n_inv, -n_inv);
                // The view vector is -u: cos of incidence, Schlick's reflectance.
                let u_n = ux * nx + uy * ny + uz * nz;
                let m = 1.0 - u_n.abs().min(1.0);
                let m2 = m * m;
                let eps = 1.0 - (r0 + (1.0 - r0) * m2 * m2 * m);
                // The mirrored ray, kept upward (a wave cannot reflect the sea itself here).
                let mirrored_z = -(uz - 2.0 * u_n * nz).abs();
                let leaving = eps * w_water + (1.0 - eps) * self.sky(mirrored_z);
                let tau = exp_neg(-k * d);
                let water = tau * leaving + (1.0 - tau) * w_atm;
                if uz > 0.0 {
                    radiance = water;
                }
            }
            *o = offset + gain * radiance;
        }
    }
}

/// A band of the decode: its first row, and its rows of row-blurred signal and instance ids.
pub(crate) type BandOut<'a> = (usize, &'a mut [f32], &'a mut [u16]);

/// Rows per band of the decode's sharing between two threads.
pub(crate) const BAND_ROWS: usize = 8;

/// The temporal-noise hash of one pixel: a unit-variance, zero-mean, near-Gaussian value.
#[inline(always)]
pub(crate) fn pixel_noise(index: u32, seed: u32) -> f32 {
    let mut h = index ^ seed;
    h = (h ^ (h >> 16)).wrapping_mul(0x7feb_352d);
    h = (h ^ (h >> 15)).wrapping_mul(0x846c_a68b);
    h ^= h >> 16;
    let pairs = (h & 0x00ff_00ff) + ((h >> 8) & 0x00ff_00ff);
    let sum4 = (pairs & 0xffff) + (pairs >> 16);
    ((sum4 as i32 - 510) as f32) * 0.006_765_8
}

/// Decodes rows `y0..` of the readback into the lens-blurred-along-rows signal `blurred_x`
/// (counts above `offset`, before vignetting, noise and fixed pattern) and `instances`
/// (which hold exactly those rows), and returns the instance statistics of those rows.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn decode_rows(
    bytes: &[u8],
    pitch: usize,
    w: usize,
    y0: usize,
    model: &PixelModel,
    background: &Background,
    n: usize,
    blurred_x: &mut [f32],
    instances: &mut [u16],
) -> BoxStats {
    let mut stats = vec![(0u32, u32::MAX, u32::MAX, 0u32, 0u32); n + 1];
    let offset = model.offset;
    let [k0, k1, k2] = model.psf;
    let mut words = vec![0u32; w];
    let mut sea_sky = vec![0.0f32; w];
    // The row's signal with two pixels of edge replicated each side, for the row blur.
    let mut padded = vec![0.0f32; w + 4];
    for (k, (out_b, out_i)) in blurred_x.chunks_exact_mut(w).zip(instances.chunks_exact_mut(w)).enumerate() {
        let y = y0 + k;
        let line = &bytes[y * pitch..y * pitch + w * 4];
        // The mapped rows are 256-byte aligned; copy when a backend hands over less.
        let line: &[u32] = match bytemuck::try_cast_slice(line) {
            Ok(aligned) => aligned,
            Err(_) => {
                for (word, px) in words.iter_mut().zip(line.chunks_exact(4)) {
                    *word = u32::from_le_bytes([px[0], px[1], px[2], px[3]]);
                }
                &words
            }
        };
        if line.iter().fold(false, |any, &word| any | (word == u32::MAX)) {
            background.row(y, &mut sea_sky);
        }
        // A branch-free loop over equal-length slices, which the compiler vectorises.
        let (line, bg) = (&line[..w], &sea_sky[..w]);
        let (signal, out_i) = (&mut padded[2..w + 2], &mut out_i[..w]);
        for x in 0..w {
            let word = u32::from_le(line[x]);
            // Selected by bit masks, which vectorise where a branch did not.
            let nothing_drawn = 0u32.wrapping_sub((word == u32::MAX) as u32);
            let drawn = (word & 0xffff) as i32 as f32 * 0.25;
            signal[x] = f32::from_bits((bg[x].to_bits() & nothing_drawn) | (drawn.to_bits() & !nothing_drawn)) - offset;
            // 0xffff (nothing drawn) becomes 0.
            out_i[x] = ((word >> 16) as u16).wrapping_add(1).saturating_sub(1);
        }
        let (first, last) = (padded[2], padded[w + 1]);
        padded[..2].fill(first);
        padded[w + 2..].fill(last);
        // Five equal-length shifted views: a loop the compiler vectorises.
        let (a, b, c, d, e) =
            (&padded[0..w], &padded[1..w + 1], &padded[2..w + 2], &padded[3..w + 3], &padded[4..w + 4]);
        let out_b = &mut out_b[..w];
        for x in 0..w {
            out_b[x] = k0 * c[x] + k1 * (b[x] + d[x]) + k2 * (a[x] + e[x]);
        }
        // Instances cover a small part of a frame: skip runs of 32 background pixels.
        for (b, block) in out_i.chunks(32).enumerate() {
            if block.iter().fold(0u16, |a, &id| a | id) == 0 {
                continue;
            }
            for (j, &id) in block.iter().enumerate() {
                if id != 0
                    && let Some(s) = stats.get_mut(id as usize)
                {
                    let (x, y) = ((b * 32 + j) as u32, y as u32);
                    s.0 += 1;
                    s.1 = s.1.min(x);
                    s.2 = s.2.min(y);
                    s.3 = s.3.max(x);
                    s.4 = s.4.max(y);
                }
            }
        }
    }
    stats
}

/// Rows `y0..` of the final counts from the whole frame's row-blurred signal `blurred_x`
/// (`w x h`): the column blur, then vignetting, temporal noise and fixed pattern, rounded
/// to 14 bits ([`PixelModel`]).
#[inline(always)]
pub(crate) fn finish_rows(blurred_x: &[f32], w: usize, h: usize, y0: usize, model: &PixelModel, counts: &mut [u16]) {
    let max = radiometry::MAX_COUNTS as f32;
    let sigma = model.noise_counts;
    let [k0, k1, k2] = model.psf;
    let row = |y: isize| {
        let y = y.clamp(0, h as isize - 1) as usize;
        &blurred_x[y * w..y * w + w]
    };
    for (k, out_c) in counts.chunks_exact_mut(w).enumerate() {
        let y = y0 + k;
        let yi = y as isize;
        let (r0, ra, rb, rc, rd) =
            (&row(yi)[..w], &row(yi - 1)[..w], &row(yi + 1)[..w], &row(yi - 2)[..w], &row(yi + 2)[..w]);
        let row_add = model.fpn_rows[y] + model.offset;
        let row_keep = 1.0 - model.vignetting_rows[y];
        let first = (y * w) as u32;
        let seed = model.seed;
        let (cols, vigs, out_c) = (&model.fpn_columns[..w], &model.vignetting_columns[..w], &mut out_c[..w]);
        for x in 0..w {
            let signal = k0 * r0[x] + k1 * (ra[x] + rb[x]) + k2 * (rc[x] + rd[x]);
            let noise = pixel_noise(first + x as u32, seed);
            let v = (signal * (row_keep - vigs[x]) + cols[x] + row_add + sigma * noise).max(0.0).min(max);
            // Rounded to the nearest count by the float adder ([`ROUND_MAGIC`]): the sum's low
            // 16 bits are the count (vectorises, unlike a saturating float-to-int conversion).
            out_c[x] = ((v + ROUND_MAGIC).to_bits() & 0xffff) as u16;
        }
    }
}

/// Bands `(first row, row-blurred signal, instances)` of the readback, decoded, and their
/// instances' statistics (inlined into [`decode`]'s dispatch to the CPU's widest vectors).
#[inline(always)]
pub(crate) fn decode_bands(
    bytes: &[u8],
    pitch: usize,
    w: usize,
    model: &PixelModel,
    background: &Background,
    n: usize,
    bands: Vec<BandOut>,
) -> BoxStats {
    let mut stats = vec![(0u32, u32::MAX, u32::MAX, 0u32, 0u32); n + 1];
    for (y0, b, i) in bands {
        let part = decode_rows(bytes, pitch, w, y0, model, background, n, b, i);
        for (s, p) in stats.iter_mut().zip(&part) {
            *s = (s.0 + p.0, s.1.min(p.1), s.2.min(p.2), s.3.max(p.3), s.4.max(p.4));
        }
    }
    stats
}

/// Bands `(first row, counts)` of the final frame from the row-blurred signal.
#[inline(always)]
pub(crate) fn finish_bands(blurred_x: &[f32], w: usize, h: usize, model: &PixelModel, bands: Vec<(usize, &mut [u16])>) {
    for (y0, c) in bands {
        finish_rows(blurred_x, w, h, y0, model, c);
    }
}

/// Two passes over the frame. The first decodes the readback: splits off the instance ids
/// and gathers their boxes, fills in the sea and sky ([`Background`]) where nothing was
/// drawn, and blurs each row by the point-spread function; the second blurs the columns and
/// applies vignetting, temporal noise and the fixed-pattern offsets ([`PixelModel`]) and
/// rounds to 14 bits. Bands of rows are shared between two threads; the result does not
/// depend on it.
pub(crate) fn decode(
    bytes: &[u8],
    pitch: usize,
    w: usize,
    h: usize,
    model: &PixelModel,
    background: &Background,
    n: usize,
) -> Decoded {
    // The row-blurred signal (and the motion smear) live in this thread's scratch buffers:
    // a fresh 1.3 MB a frame costs its page faults every frame.
    SCRATCH.with_borrow_mut(|[blurred_x, smeared]| {
        blurred_x.resize(w * h, 0.0);
        decode_with(bytes, pitch, w, h, model, background, n, blurred_x, smeared)
    })
}

thread_local! {
    static SCRATCH: std::cell::RefCell<[Vec<f32>; 2]> = const { std::cell::RefCell::new([Vec::new(), Vec::new()]) };
}

/// [`decode`] with its scratch buffers.
#[allow(clippy::too_many_arguments)]
fn decode_with(
    bytes: &[u8],
    pitch: usize,
    w: usize,
    h: usize,
    model: &PixelModel,
    background: &Background,
    n: usize,
    blurred_x: &mut [f32],
    smeared: &mut Vec<f32>,
) -> Decoded {
    let mut counts = vec![0u16; w * h];
    let mut instances = vec![0u16; w * h];
    // Bands of rows alternate between two of rayon's workers (the sky above the horizon
    // costs less than the sea below it, so halves would not balance; this thread waits,
    // leaving both cores to them). Each band is compiled for the CPU's widest vectors (AVX2
    // and FMA where it has them, SSE2 otherwise), picked at run time; the arithmetic is IEEE
    // per lane (no fused multiply-adds), so the frame is the same on every CPU.
    let arch = pulp::Arch::new();
    let (even, odd): (Vec<_>, Vec<_>) = blurred_x
        .chunks_mut(BAND_ROWS * w)
        .zip(instances.chunks_mut(BAND_ROWS * w))
        .enumerate()
        .map(|(band, (b, i))| (band * BAND_ROWS, b, i))
        .partition(|(y0, _, _)| (y0 / BAND_ROWS).is_multiple_of(2));
    let work = |bands: Vec<BandOut>| arch.dispatch(|| decode_bands(bytes, pitch, w, model, background, n, bands));
    let (mine, theirs) = rayon::join(|| work(even), || work(odd));
    // Motion blur commutes with the lens's blur: it smears the row-blurred signal.
    let moving = model.motion.as_deref().filter(|_| w > 1 && h > 1);
    if let Some(taps) = moving {
        smeared.resize(w * h, 0.0);
        let (even, odd): (Vec<_>, Vec<_>) = smeared
            .chunks_mut(BAND_ROWS * w)
            .enumerate()
            .map(|(band, o)| (band * BAND_ROWS, o))
            .partition(|(y0, _)| (y0 / BAND_ROWS).is_multiple_of(2));
        let src = &*blurred_x;
        let tables = Smear::new(taps, w);
        let smear = |bands: Vec<(usize, &mut [f32])>| {
            for (y0, o) in bands {
                smear_rows(src, w, h, y0, &tables, o);
            }
        };
        rayon::join(|| smear(even), || smear(odd));
    }
    let (even, odd): (Vec<_>, Vec<_>) = counts
        .chunks_mut(BAND_ROWS * w)
        .enumerate()
        .map(|(band, c)| (band * BAND_ROWS, c))
        .partition(|(y0, _)| (y0 / BAND_ROWS).is_multiple_of(2));
    let blurred: &[f32] = if moving.is_some() { smeared } else { blurred_x };
    let finish = |bands: Vec<(usize, &mut [u16])>| arch.dispatch(|| finish_bands(blurred, w, h, model, bands));
    rayon::join(|| finish(even), || finish(odd));
    let boxes = mine
        .iter()
        .zip(&theirs)
        .skip(1)
        .map(|(a, b)| {
            let px = a.0 + b.0;
            (
                px,
                (px > 0).then(|| {
                    let (x0, y0, x1, y1) = (a.1.min(b.1), a.2.min(b.2), a.3.max(b.3), a.4.max(b.4));
                    [x0, y0, x1 - x0 + 1, y1 - y0 + 1]
                }),
            )
        })
        .collect();
    Decoded { counts, instances, boxes }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The smear as one formula per pixel and tap (what `smear_rows` computes faster).
    fn reference_smear(src: &[f32], w: usize, h: usize, taps: &[[f32; 3]]) -> Vec<f32> {
        let (wm, hm) = ((w - 1) as f32, (h - 1) as f32);
        let mut out = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0f32;
                for &[dx, dy, wt] in taps {
                    let (sx, sy) = ((x as f32 + dx).clamp(0.0, wm), (y as f32 + dy).clamp(0.0, hm));
                    let (x0, y0) = (sx.floor().min(wm - 1.0).max(0.0), sy.floor().min(hm - 1.0).max(0.0));
                    let (fx, fy) = (sx - x0, sy - y0);
                    let i = y0 as usize * w + x0 as usize;
                    let top = src[i] + (src[i + 1] - src[i]) * fx;
                    let bottom = src[i + w] + (src[i + w + 1] - src[i + w]) * fx;
                    acc += wt * (top + (bottom - top) * fy);
                }
                out[y * w + x] = acc;
            }
        }
        out
    }

    /// Bit for bit the per-pixel formula, for smears every way (off the edges too), done in
    /// bands as the camera's workers do.
    #[test]
    fn the_smear_is_the_per_pixel_formula_to_the_bit() {
        let (w, h) = (37, 23);
        let mut x = 12345u32;
        let src: Vec<f32> = (0..w * h)
            .map(|_| {
                x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (x >> 8) as f32 / 4096.0
            })
            .collect();
        for vel in [[200.0, 0.0], [-350.0, 120.0], [30.0, -900.0], [-0.5, 2000.0]] {
            let taps = motion_taps(vel, 0.01).expect("a smear");
            let want = reference_smear(&src, w, h, &taps);
            let mut got = vec![0.0f32; w * h];
            let (top, bottom) = got.split_at_mut(9 * w);
            let smear = Smear::new(&taps, w);
            smear_rows(&src, w, h, 0, &smear, top);
            smear_rows(&src, w, h, 9, &smear, bottom);
            let same = want.iter().zip(&got).all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "velocity {vel:?}: {} pixels differ", want.iter().zip(&got).filter(|(a, b)| a != b).count());
        }
    }
}
