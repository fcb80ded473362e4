//! Bundle adjustment (thesis 4.3, Eq. 4.4): the cameras' poses and the matched points'
//! 3D positions refined together by minimising the reprojection error, with the geotags as
//! priors.
//!
//! The thesis runs Bundler, whose reconstruction lives in an arbitrary frame that
//! georeferencing (4.5) must later tie to the world. Here the geotags enter the adjustment
//! as priors (each camera's position with the estimate's covariance, its attitude with the
//! estimate's sigmas, each floored: an overconfident estimate must not freeze the
//! adjustment), so the reconstruction is solved in the world's frame directly and the
//! gauge (where the block sits, how it is turned and scaled) is the geotags' average.
//!
//! **Method.** Sparse Levenberg-Marquardt on the normal equations with the Schur complement
//! on the points: every point's 3x3 block is inverted and eliminated, the reduced camera
//! system (6 unknowns per camera: a small rotation in NED and the position) is solved by
//! Cholesky, and the points are back-substituted. The reduced system is stored dense, so
//! a step costs about (6N)^3/3 flops for N cameras (a few hundred milliseconds at 300
//! images). The loss is Huber's (`huber_px`), by iteratively reweighted least squares:
//! a mismatch that passed verification costs linearly, not quadratically. Observations are
//! the undistorted keypoints (ideal pinhole pixels), the lens being the calibration's.
//!
//! Points start where their first view's ray meets the ground plane (nadir mapping: a good
//! start; points on roofs then move up), averaged over their views.

use super::CameraPose;
use msgs::camera::Pinhole;
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, SMatrix, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// The adjustment's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdjustParams {
    /// Off: the map uses the geotags as they are.
    pub enabled: bool,
    /// Levenberg-Marquardt iterations at most.
    pub iterations: usize,
    /// Huber's threshold on the reprojection error, px.
    pub huber_px: f64,
    /// Observations farther than this after the adjustment are outliers (not counted in
    /// the inlier RMSE), px.
    pub outlier_px: f64,
    /// The geotag position's sigma at least, m (per axis).
    pub min_position_sigma_m: f64,
    /// The geotag attitude's sigma at least, deg (per axis).
    pub min_attitude_sigma_deg: f64,
    /// Points used at most (the tracks seen by most images first).
    pub max_points: usize,
}

impl Default for AdjustParams {
    fn default() -> AdjustParams {
        AdjustParams {
            enabled: true,
            iterations: 15,
            huber_px: 2.0,
            outlier_px: 6.0,
            min_position_sigma_m: 0.3,
            min_attitude_sigma_deg: 0.2,
            max_points: 40_000,
        }
    }
}

impl AdjustParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        if !(self.huber_px > 0.0 && self.outlier_px >= self.huber_px && self.outlier_px < 1000.0) {
            return Some("huber_px must be positive and outlier_px at least huber_px".into());
        }
        if !(self.min_position_sigma_m > 0.0 && self.min_attitude_sigma_deg > 0.0) {
            return Some("min_position_sigma_m and min_attitude_sigma_deg must be positive".into());
        }
        if self.iterations > 200 || !(10..=10_000_000).contains(&self.max_points) {
            return Some("iterations must be at most 200 and max_points 10..=10000000".into());
        }
        None
    }
}

/// A camera's prior (its geotag) with its standard deviations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    /// The geotag's camera pose.
    pub pose: CameraPose,
    /// Position sigmas, NED, m.
    pub sigma_position_m: Vector3<f64>,
    /// Attitude sigmas (small NED rotations), rad.
    pub sigma_attitude_rad: Vector3<f64>,
}

/// One point seen by one camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Camera index.
    pub camera: usize,
    /// Point index.
    pub point: usize,
    /// Undistorted pixel.
    pub px: [f64; 2],
}

/// The adjustment's unknowns and data.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// The intrinsics (of the undistorted pixels).
    pub pinhole: Pinhole,
    /// Cameras (start: their priors).
    pub cameras: Vec<CameraPose>,
    /// Priors, one per camera.
    pub priors: Vec<Prior>,
    /// Points, local NED, m.
    pub points: Vec<Vector3<f64>>,
    /// Observations, sorted by point.
    pub observations: Vec<Observation>,
}

/// What the adjustment did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Report {
    /// Cameras adjusted.
    pub cameras: usize,
    /// Points adjusted.
    pub points: usize,
    /// Observations.
    pub observations: usize,
    /// Iterations run.
    pub iterations: usize,
    /// Reprojection RMSE of all observations before, px.
    pub rmse_before_px: f64,
    /// Reprojection RMSE of the inliers (within `outlier_px`) after, px.
    pub rmse_after_px: f64,
    /// Fraction of observations within `outlier_px` after.
    pub inlier_fraction: f64,
    /// RMS of the cameras' moves from their geotags, m.
    pub rms_camera_shift_m: f64,
}

/// A step's increments: per camera (a small NED rotation, then the position) and per point.
type Increment = (Vec<[f64; 6]>, Vec<Vector3<f64>>);

/// The camera-frame point and the projection's Jacobian with respect to it.
fn project(k: &Pinhole, cam: &CameraPose, x: &Vector3<f64>) -> Option<(Vector2<f64>, Vector3<f64>)> {
    let pc = cam.camera_from_ned * (x - cam.position_ned_m);
    (pc.z > 0.1).then(|| (Vector2::new(k.fx_px * pc.x / pc.z + k.cx_px, k.fy_px * pc.y / pc.z + k.cy_px), pc))
}

/// Huber's weight and cost of a residual of norm `r`.
fn huber(r: f64, delta: f64) -> (f64, f64) {
    if r <= delta { (1.0, 0.5 * r * r) } else { (delta / r, delta * (r - 0.5 * delta)) }
}

/// The small NED rotation that takes `b` to `a` (both `camera_from_ned`).
fn attitude_error(a: &Matrix3<f64>, b: &Matrix3<f64>) -> Vector3<f64> {
    let d = a.transpose() * b;
    Rotation3::from_matrix_unchecked(d).scaled_axis()
}

impl Problem {
    /// The robust cost (reprojection and priors).
    fn cost(&self, p: &AdjustParams) -> f64 {
        let mut c = 0.0;
        for o in &self.observations {
            if let Some((uv, _)) = project(&self.pinhole, &self.cameras[o.camera], &self.points[o.point]) {
                c += huber((uv - Vector2::from(o.px)).norm(), p.huber_px).1;
            }
        }
        for (cam, prior) in self.cameras.iter().zip(&self.priors) {
            let dp = (cam.position_ned_m - prior.pose.position_ned_m).component_div(&prior.sigma_position_m);
            let da = attitude_error(&cam.camera_from_ned, &prior.pose.camera_from_ned)
                .component_div(&prior.sigma_attitude_rad);
            c += 0.5 * (dp.norm_squared() + da.norm_squared());
        }
        c
    }

    /// Reprojection errors of every observation (`None` behind the camera), px.
    pub fn residuals(&self) -> Vec<Option<f64>> {
        self.observations
            .iter()
            .map(|o| {
                project(&self.pinhole, &self.cameras[o.camera], &self.points[o.point])
                    .map(|(uv, _)| (uv - Vector2::from(o.px)).norm())
            })
            .collect()
    }

    /// One damped Gauss-Newton step with damping `lambda`: the cameras' and points'
    /// increments, `None` when the reduced system is not positive definite.
    fn step(&self, p: &AdjustParams, lambda: f64) -> Option<Increment> {
        let n = self.cameras.len();
        let k = &self.pinhole;
        let mut u = vec![SMatrix::<f64, 6, 6>::zeros(); n];
        let mut gc = vec![SMatrix::<f64, 6, 1>::zeros(); n];
        // Priors: r = (x - x0) / sigma, J = I / sigma (small-angle for the attitude).
        for (i, (cam, prior)) in self.cameras.iter().zip(&self.priors).enumerate() {
            let da = attitude_error(&cam.camera_from_ned, &prior.pose.camera_from_ned);
            let dp = cam.position_ned_m - prior.pose.position_ned_m;
            for a in 0..3 {
                let (wa, wp) = (prior.sigma_attitude_rad[a].powi(-2), prior.sigma_position_m[a].powi(-2));
                u[i][(a, a)] += wa;
                u[i][(a + 3, a + 3)] += wp;
                gc[i][a] -= wa * da[a];
                gc[i][a + 3] -= wp * dp[a];
            }
        }
        let mut s = DMatrix::<f64>::zeros(6 * n, 6 * n);
        let mut rhs = DVector::<f64>::zeros(6 * n);
        let mut point_solves = Vec::with_capacity(self.points.len());
        let mut start = 0;
        while start < self.observations.len() {
            let j = self.observations[start].point;
            let end = start + self.observations[start..].iter().take_while(|o| o.point == j).count();
            let mut v = Matrix3::<f64>::zeros();
            let mut gp = Vector3::<f64>::zeros();
            let mut ws: Vec<(usize, SMatrix<f64, 6, 3>)> = Vec::with_capacity(end - start);
            for o in &self.observations[start..end] {
                let cam = &self.cameras[o.camera];
                let Some((uv, pc)) = project(k, cam, &self.points[j]) else { continue };
                let r = uv - Vector2::from(o.px);
                let (w, _) = huber(r.norm(), p.huber_px);
                let jproj = SMatrix::<f64, 2, 3>::new(
                    k.fx_px / pc.z,
                    0.0,
                    -k.fx_px * pc.x / (pc.z * pc.z),
                    0.0,
                    k.fy_px / pc.z,
                    -k.fy_px * pc.y / (pc.z * pc.z),
                );
                let jx = jproj * cam.camera_from_ned;
                let d = self.points[j] - cam.position_ned_m;
                let mut jc = SMatrix::<f64, 2, 6>::zeros();
                jc.fixed_view_mut::<2, 3>(0, 0).copy_from(&(jx * d.cross_matrix()));
                jc.fixed_view_mut::<2, 3>(0, 3).copy_from(&(-jx));
                u[o.camera] += w * jc.transpose() * jc;
                gc[o.camera] -= w * jc.transpose() * r;
                v += w * jx.transpose() * jx;
                gp -= w * jx.transpose() * r;
                ws.push((o.camera, w * jc.transpose() * jx));
            }
            let damped = v + Matrix3::from_diagonal(&(v.diagonal() * lambda + Vector3::repeat(1e-9)));
            let vinv = damped.try_inverse().unwrap_or_else(Matrix3::zeros);
            // Eliminate the point: S -= W V^-1 W^T, rhs -= W V^-1 g_p.
            for (a, wa) in &ws {
                let wv = wa * vinv;
                let mut r = rhs.fixed_rows_mut::<6>(6 * a);
                r -= wv * gp;
                for (b, wb) in &ws {
                    let block = wv * wb.transpose();
                    let mut view = s.fixed_view_mut::<6, 6>(6 * a, 6 * b);
                    view -= block;
                }
            }
            point_solves.push((j, vinv, gp, ws));
            start = end;
        }
        for i in 0..n {
            let damped = u[i] + SMatrix::<f64, 6, 6>::from_diagonal(&(u[i].diagonal() * lambda));
            let mut view = s.fixed_view_mut::<6, 6>(6 * i, 6 * i);
            view += damped;
            let mut r = rhs.fixed_rows_mut::<6>(6 * i);
            r += gc[i];
        }
        let dc = s.cholesky()?.solve(&rhs);
        let mut dx = vec![Vector3::zeros(); self.points.len()];
        for (j, vinv, gp, ws) in point_solves {
            let mut g = gp;
            for (a, wa) in &ws {
                g -= wa.transpose() * dc.fixed_rows::<6>(6 * a);
            }
            dx[j] = vinv * g;
        }
        let cams = (0..n).map(|i| std::array::from_fn(|r| dc[6 * i + r])).collect();
        Some((cams, dx))
    }

    /// The problem moved by an increment.
    fn moved(&self, dc: &[[f64; 6]], dx: &[Vector3<f64>]) -> Problem {
        let mut out = self.clone();
        for (cam, d) in out.cameras.iter_mut().zip(dc) {
            // ned_from_camera' = exp(dtheta) ned_from_camera.
            let turn = Rotation3::new(Vector3::new(d[0], d[1], d[2]));
            cam.camera_from_ned = (turn.matrix() * cam.camera_from_ned.transpose()).transpose();
            cam.position_ned_m += Vector3::new(d[3], d[4], d[5]);
        }
        for (x, d) in out.points.iter_mut().zip(dx) {
            *x += d;
        }
        out
    }
}

/// Adjusts `problem` in place.
pub fn adjust(problem: &mut Problem, p: &AdjustParams) -> Report {
    let rms = |v: &[Option<f64>], cap: f64| {
        let kept: Vec<f64> = v.iter().flatten().copied().filter(|r| *r <= cap).collect();
        ((kept.iter().map(|r| r * r).sum::<f64>() / kept.len().max(1) as f64).sqrt(), kept.len())
    };
    let (rmse_before_px, _) = rms(&problem.residuals(), f64::INFINITY);
    let (mut lambda, mut cost, mut iterations) = (1e-3, problem.cost(p), 0);
    while iterations < p.iterations {
        iterations += 1;
        let Some((dc, dx)) = problem.step(p, lambda) else {
            lambda *= 10.0;
            continue;
        };
        let next = problem.moved(&dc, &dx);
        let c = next.cost(p);
        if c < cost {
            let gain = (cost - c) / cost.max(1e-12);
            *problem = next;
            cost = c;
            lambda = (lambda / 3.0).max(1e-9);
            if gain < 1e-6 {
                break;
            }
        } else {
            lambda *= 4.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    let residuals = problem.residuals();
    let (rmse_after_px, inliers) = rms(&residuals, p.outlier_px);
    let shift: f64 = problem
        .cameras
        .iter()
        .zip(&problem.priors)
        .map(|(c, q)| (c.position_ned_m - q.pose.position_ned_m).norm_squared())
        .sum();
    Report {
        cameras: problem.cameras.len(),
        points: problem.points.len(),
        observations: problem.observations.len(),
        iterations,
        rmse_before_px,
        rmse_after_px,
        inlier_fraction: inliers as f64 / residuals.len().max(1) as f64,
        rms_camera_shift_m: (shift / problem.cameras.len().max(1) as f64).sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nadir(n: f64, e: f64, yaw: f64) -> CameraPose {
        let body_from_camera = msgs::camera::body_from_camera(90.0);
        let ned_from_body = Rotation3::from_euler_angles(0.0, 0.0, yaw);
        CameraPose {
            position_ned_m: Vector3::new(n, e, -50.0),
            camera_from_ned: (ned_from_body.matrix() * body_from_camera).transpose(),
        }
    }

    #[test]
    fn adjustment_pulls_perturbed_cameras_back_to_the_truth() {
        let k = Pinhole { fx_px: 630.0, fy_px: 630.0, cx_px: 320.0, cy_px: 240.0, width_px: 640, height_px: 480 };
        let truth: Vec<CameraPose> = (0..12)
            .map(|i| nadir(10.0 * (i % 6) as f64, 20.0 * (i / 6) as f64, if i < 6 { 0.0 } else { 3.1 }))
            .collect();
        let mut s = 9u64;
        let mut r = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let points: Vec<Vector3<f64>> =
            (0..400).map(|_| Vector3::new(70.0 * r() + 25.0, 60.0 * r() + 10.0, 2.0 * r())).collect();
        let mut observations = Vec::new();
        for (j, x) in points.iter().enumerate() {
            for (i, c) in truth.iter().enumerate() {
                if let Some((uv, _)) = project(&k, c, x).filter(|(uv, _)| k.contains([uv.x, uv.y])) {
                    observations.push(Observation { camera: i, point: j, px: [uv.x + 0.3 * r(), uv.y + 0.3 * r()] });
                }
            }
        }
        // Geotags off by about a metre and half a degree; points started on the plane.
        let priors: Vec<Prior> = truth
            .iter()
            .map(|c| {
                let turn = Rotation3::new(Vector3::new(0.01 * r(), 0.01 * r(), 0.01 * r()));
                let pose = CameraPose {
                    position_ned_m: c.position_ned_m + Vector3::new(2.0 * r(), 2.0 * r(), 2.0 * r()),
                    camera_from_ned: (turn.matrix() * c.camera_from_ned.transpose()).transpose(),
                };
                Prior { pose, sigma_position_m: Vector3::repeat(1.0), sigma_attitude_rad: Vector3::repeat(0.01) }
            })
            .collect();
        let mut problem = Problem {
            pinhole: k,
            cameras: priors.iter().map(|p| p.pose).collect(),
            priors,
            points: points.iter().map(|x| Vector3::new(x.x, x.y, 0.0)).collect(),
            observations,
        };
        let report = adjust(&mut problem, &AdjustParams::default());
        assert!(report.rmse_before_px > 5.0, "{report:?}");
        assert!(report.rmse_after_px < 0.3, "{report:?}");
        // The block's shape is recovered: relative camera positions within centimetres
        // after removing the common shift (the gauge is the geotags' average).
        let mean = |v: &mut dyn Iterator<Item = Vector3<f64>>| {
            let all: Vec<_> = v.collect();
            all.iter().sum::<Vector3<f64>>() / all.len() as f64
        };
        let offset = mean(&mut problem.cameras.iter().zip(&truth).map(|(a, t)| a.position_ned_m - t.position_ned_m));
        for (a, t) in problem.cameras.iter().zip(&truth) {
            let e = (a.position_ned_m - offset - t.position_ned_m).norm();
            assert!(e < 0.35, "camera off by {e} m after the common shift");
        }
    }
}
