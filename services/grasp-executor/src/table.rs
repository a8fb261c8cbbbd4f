//! The table plane from the frame's depth (DESIGN §7: approach against the table normal).
//!
//! Valid depth pixels are subsampled on a regular grid and deprojected into the camera frame;
//! RANSAC (seeded ChaCha8, so the same frame always gives the same plane) finds the plane with
//! the most inliers, which on a tabletop scene is the table, and a least-squares refit on its
//! inliers (centroid + smallest eigenvector of the scatter matrix, twice, re-selecting inliers)
//! removes the sampling noise of the three-point hypothesis. The normal points towards the
//! camera; the grasp approach is its negative.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Unit, Vector3};
use rand::{Rng, SeedableRng};
use sketchgrasp_ipc_types::Intrinsics;

/// A plane `n·p + d = 0` in the camera frame, `n` a unit vector towards the camera (`d > 0`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub normal: Unit<Vector3<f64>>,
    pub d: f64,
}

impl Plane {
    /// Signed distance of `p` from the plane, positive on the camera's side (above the table).
    pub fn height(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.d
    }

    /// Angle between the normal and the camera's −z (0 for a camera looking straight down).
    pub fn tilt_deg(&self) -> f64 {
        (-self.normal.z).clamp(-1.0, 1.0).acos().to_degrees()
    }
}

/// Plane-fit settings.
#[derive(Clone, Debug, PartialEq)]
pub struct PlaneFitConfig {
    /// Points kept after grid subsampling of the valid depth (at most).
    pub max_points: usize,
    /// Fewer valid points than this: no fit.
    pub min_points: usize,
    pub iterations: usize,
    /// Inlier distance (sensor noise at 0.8 m is ≈ 2 mm, σ).
    pub inlier_threshold_m: f64,
    /// The table must hold at least this fraction of the points.
    pub min_inlier_fraction: f64,
    /// A plane more oblique than this to the optical axis is a wall or an object side, not the
    /// table in front of the camera.
    pub max_tilt_deg: f64,
    pub seed: u64,
}

impl Default for PlaneFitConfig {
    fn default() -> Self {
        Self {
            max_points: 4000,
            min_points: 100,
            iterations: 200,
            inlier_threshold_m: 0.006,
            min_inlier_fraction: 0.3,
            max_tilt_deg: 60.0,
            seed: 0x7AB1E,
        }
    }
}

/// A fitted plane and how well it holds.
#[derive(Clone, Debug, PartialEq)]
pub struct PlaneFit {
    pub plane: Plane,
    pub inliers: usize,
    pub points: usize,
    /// RMS distance of the inliers, metres.
    pub rms_m: f64,
}

/// Why there is no table plane (the executor then approaches along the optical axis).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlaneFitError {
    #[error("too few valid depth points for a plane fit ({points} < {min})")]
    TooFewPoints { points: usize, min: usize },
    #[error("no plane holds {min_fraction:.0}% of the points (best: {best} of {points})", min_fraction = .min_fraction * 100.0)]
    NoConsensus {
        best: usize,
        points: usize,
        min_fraction: f64,
    },
    #[error("invalid intrinsics {0:?}")]
    BadIntrinsics(Intrinsics),
    #[error("the best plane is tilted {tilt_deg:.0}° from the optical axis (max {max_deg:.0}°)")]
    TooOblique { tilt_deg: f64, max_deg: f64 },
}

/// Positive finite focal lengths and a finite principal point.
pub fn intrinsics_ok(k: &Intrinsics) -> bool {
    k.fx.is_finite()
        && k.fy.is_finite()
        && k.fx > 0.0
        && k.fy > 0.0
        && k.cx.is_finite()
        && k.cy.is_finite()
}

/// Deprojects pixel centres `(i + 0.5, j + 0.5)` at depth `z` metres (OpenCV camera frame).
pub fn deproject_pixel(k: &Intrinsics, i: usize, j: usize, z_m: f64) -> Point3<f64> {
    Point3::new(
        (i as f64 + 0.5 - k.cx as f64) * z_m / k.fx as f64,
        (j as f64 + 0.5 - k.cy as f64) * z_m / k.fy as f64,
        z_m,
    )
}

/// Valid depth pixels on a grid fine enough to give about `max_points`, deprojected (metres).
pub fn subsample_cloud(
    depth_mm: &[u16],
    width: usize,
    height: usize,
    k: &Intrinsics,
    max_points: usize,
) -> Vec<Point3<f64>> {
    let n = width * height;
    if n == 0 || depth_mm.len() < n || max_points == 0 {
        return Vec::new();
    }
    let stride = ((n as f64 / max_points as f64).sqrt().ceil() as usize).max(1);
    let mut out = Vec::with_capacity(max_points.min(n));
    for j in (stride / 2..height).step_by(stride) {
        for i in (stride / 2..width).step_by(stride) {
            let d = depth_mm[j * width + i];
            if d > 0 {
                out.push(deproject_pixel(k, i, j, d as f64 / 1000.0));
            }
        }
    }
    out
}

/// Least-squares plane through `points`: centroid and smallest eigenvector of the scatter.
/// `None` for fewer than 3 points or a degenerate (collinear) set.
pub fn least_squares_plane(points: &[Point3<f64>]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let c = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64;
    let mut s = Matrix3::zeros();
    for p in points {
        let r = p.coords - c;
        s += r * r.transpose();
    }
    // NaN would keep the eigen solver from converging: refuse it, and bound the iterations.
    if !s.iter().all(|v| v.is_finite()) {
        return None;
    }
    let e = SymmetricEigen::try_new(s, 1e-12, 200)?;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    // Collinear: two vanishing eigenvalues, the normal is undetermined.
    if e.eigenvalues[order[1]] <= 1e-12 * e.eigenvalues[order[2]].max(1e-300) {
        return None;
    }
    let n: Vector3<f64> = e.eigenvectors.column(order[0]).into_owned();
    Some(oriented(n, c))
}

/// The plane with normal `n` through `c`, its normal turned towards the camera origin.
fn oriented(n: Vector3<f64>, c: Vector3<f64>) -> Plane {
    let n = Unit::new_normalize(n);
    let d = -n.dot(&c);
    if d < 0.0 {
        Plane { normal: -n, d: -d }
    } else {
        Plane { normal: n, d }
    }
}

/// RANSAC over three-point hypotheses, then least-squares refinement on the inliers.
pub fn fit_plane(points: &[Point3<f64>], cfg: &PlaneFitConfig) -> Result<PlaneFit, PlaneFitError> {
    let n = points.len();
    if n < cfg.min_points.max(3) {
        return Err(PlaneFitError::TooFewPoints {
            points: n,
            min: cfg.min_points.max(3),
        });
    }
    let thr = cfg.inlier_threshold_m;
    let count = |pl: &Plane| points.iter().filter(|p| pl.height(p).abs() <= thr).count();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..cfg.iterations {
        let (a, b, c) = (
            points[rng.random_range(0..n)],
            points[rng.random_range(0..n)],
            points[rng.random_range(0..n)],
        );
        let nrm = (b - a).cross(&(c - a));
        if nrm.norm() < 1e-9 {
            continue;
        }
        let pl = oriented(nrm, a.coords);
        let k = count(&pl);
        if best.as_ref().is_none_or(|(bk, _)| k > *bk) {
            best = Some((k, pl));
        }
    }
    let (mut inliers, mut plane) = best.ok_or(PlaneFitError::NoConsensus {
        best: 0,
        points: n,
        min_fraction: cfg.min_inlier_fraction,
    })?;
    for _ in 0..2 {
        let sel: Vec<Point3<f64>> = points
            .iter()
            .filter(|p| plane.height(p).abs() <= thr)
            .copied()
            .collect();
        match least_squares_plane(&sel) {
            Some(p) if count(&p) >= inliers => {
                plane = p;
                inliers = count(&p);
            }
            _ => break,
        }
    }
    if (inliers as f64) < cfg.min_inlier_fraction * n as f64 {
        return Err(PlaneFitError::NoConsensus {
            best: inliers,
            points: n,
            min_fraction: cfg.min_inlier_fraction,
        });
    }
    if plane.tilt_deg() > cfg.max_tilt_deg {
        return Err(PlaneFitError::TooOblique {
            tilt_deg: plane.tilt_deg(),
            max_deg: cfg.max_tilt_deg,
        });
    }
    let (ss, m) = points
        .iter()
        .map(|p| plane.height(p))
        .filter(|h| h.abs() <= thr)
        .fold((0.0, 0usize), |(s, m), h| (s + h * h, m + 1));
    Ok(PlaneFit {
        plane,
        inliers,
        points: n,
        rms_m: (ss / m.max(1) as f64).sqrt(),
    })
}

/// Fits the table plane to a depth frame.
pub fn fit_table(
    depth_mm: &[u16],
    width: usize,
    height: usize,
    k: &Intrinsics,
    cfg: &PlaneFitConfig,
) -> Result<PlaneFit, PlaneFitError> {
    if !intrinsics_ok(k) {
        return Err(PlaneFitError::BadIntrinsics(*k));
    }
    fit_plane(
        &subsample_cloud(depth_mm, width, height, k, cfg.max_points),
        cfg,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn tilted_cloud(normal: Vector3<f64>, d: f64, n: usize, outliers: usize) -> Vec<Point3<f64>> {
        let normal = normal.normalize();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let u = normal.cross(&Vector3::x()).normalize();
        let v = normal.cross(&u);
        let base = -normal * d;
        let mut pts: Vec<Point3<f64>> = (0..n)
            .map(|_| {
                let (a, b) = (rng.random_range(-0.4..0.4), rng.random_range(-0.3..0.3));
                // ±2 mm uniform noise off the plane.
                let e = rng.random_range(-0.002..0.002);
                Point3::from(base + u * a + v * b + normal * e)
            })
            .collect();
        // Clutter: boxes standing 2..12 cm above the plane.
        for _ in 0..outliers {
            let (a, b) = (rng.random_range(-0.4..0.4), rng.random_range(-0.3..0.3));
            let hgt = rng.random_range(0.02..0.12);
            pts.push(Point3::from(base + u * a + v * b + normal * hgt));
        }
        pts
    }

    fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        (a.normalize().dot(&b.normalize()))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }

    #[test]
    fn ransac_recovers_a_tilted_plane_through_outliers() {
        // A table tilted 12° about the camera x axis, 0.75 m away; normal towards the camera.
        let t = 12f64.to_radians();
        let truth = Vector3::new(0.0, -t.sin(), -t.cos());
        let pts = tilted_cloud(truth, 0.75, 2000, 1200);
        let fit = fit_plane(&pts, &PlaneFitConfig::default()).unwrap();
        let err = angle_deg(&fit.plane.normal, &truth);
        assert!(err < 0.5, "normal off by {err}°");
        assert!((fit.plane.d - 0.75).abs() < 0.002, "d {}", fit.plane.d);
        assert!((fit.plane.tilt_deg() - 12.0).abs() < 0.5);
        assert!(
            fit.inliers >= 1900 && fit.inliers <= 2050,
            "{}",
            fit.inliers
        );

        // Naive references: least squares on all points is pulled off by the clutter; least
        // squares on the true inliers agrees with RANSAC.
        let all = least_squares_plane(&pts).unwrap();
        let clean = least_squares_plane(&pts[..2000]).unwrap();
        assert!(angle_deg(&clean.normal, &fit.plane.normal) < 0.1);
        assert!((clean.d - fit.plane.d).abs() < 1e-3);
        assert!(
            (all.d - 0.75).abs() > 0.01,
            "the clutter should bias plain least squares: d {}",
            all.d
        );

        // Brute force: the best of every normal on a 0.25° grid, scored by the points in its
        // densest thin band, lands where RANSAC did.
        let mut best = (0usize, Vector3::z(), 0.0);
        let step = 0.25f64.to_radians();
        for ia in -20..=20 {
            for ib in -80..=-20 {
                let (a, b) = (ia as f64 * step, ib as f64 * step);
                let nrm = Vector3::new(a.sin(), b.sin(), -(a.cos() * b.cos())).normalize();
                // Best offset for this normal: the densest band in −n·p, just wider than the
                // ±2 mm noise, so that a wrong normal loses points at the cloud's edges.
                let mut ds: Vec<f64> = pts.iter().map(|p| -nrm.dot(&p.coords)).collect();
                ds.sort_by(f64::total_cmp);
                let (mut lo, mut c, mut d) = (0, 0, 0.0);
                for hi in 0..ds.len() {
                    while ds[hi] - ds[lo] > 0.0045 {
                        lo += 1;
                    }
                    if hi + 1 - lo > c {
                        (c, d) = (hi + 1 - lo, 0.5 * (ds[hi] + ds[lo]));
                    }
                }
                if c > best.0 {
                    best = (c, nrm, d);
                }
            }
        }
        assert!(
            angle_deg(&best.1, &fit.plane.normal) < 0.3,
            "brute force {} vs ransac {}",
            best.1,
            fit.plane.normal.into_inner()
        );
    }

    #[test]
    fn the_fit_is_deterministic_and_fails_cleanly() {
        let truth = Vector3::new(0.1, -0.2, -1.0);
        let pts = tilted_cloud(truth, 0.7, 500, 200);
        let cfg = PlaneFitConfig::default();
        assert_eq!(fit_plane(&pts, &cfg), fit_plane(&pts, &cfg));
        assert!(matches!(
            fit_plane(&pts[..20], &cfg),
            Err(PlaneFitError::TooFewPoints { points: 20, .. })
        ));
        // A wall seen edge-on from the camera: 80° tilt is refused.
        let wall = tilted_cloud(Vector3::new(0.0, -1.0, -0.17), 0.3, 500, 0);
        assert!(matches!(
            fit_plane(&wall, &cfg),
            Err(PlaneFitError::TooOblique { .. })
        ));
        // Uniform noise in a cube: no plane holds 30%.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let cube: Vec<Point3<f64>> = (0..600)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.3..0.3),
                    rng.random_range(0.4..1.0),
                )
            })
            .collect();
        assert!(matches!(
            fit_plane(&cube, &cfg),
            Err(PlaneFitError::NoConsensus { .. })
        ));
        // An empty frame.
        let k = Intrinsics {
            fx: 600.0,
            fy: 600.0,
            cx: 320.0,
            cy: 240.0,
        };
        assert!(fit_table(&vec![0; 640 * 480], 640, 480, &k, &cfg).is_err());
        assert!(fit_table(&[], 640, 480, &k, &cfg).is_err());
    }
}
