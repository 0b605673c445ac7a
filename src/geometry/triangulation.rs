//! Triangulation of one 3D point from two or more views: the linear DLT over
//! n views (Hartley & Zisserman 12.2), a nonlinear refinement that minimises
//! the reprojection error, and the checks a reconstruction applies before it
//! keeps a point (positive depth in every view, a large enough triangulation
//! angle, a small enough reprojection error).
//!
//! A view is its 3x4 projection matrix `image_from_world` (`K [R | t]` for
//! pixels, `[R | t]` for normalised coordinates) and the observed 2D point in
//! the same units. The left 3x3 block must have a positive determinant (true
//! for `K [R | t]` with a rotation R and K with positive focal lengths), so
//! that the third coordinate of `P X` is the point's depth up to a positive scale.

// `!(x > 0.0)` is used on purpose: it is true for NaN, so bad input fails.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)]

use super::least_squares::{levenberg_marquardt, Tolerances};
use nalgebra::{Matrix3, Matrix3x4, Matrix4, SymmetricEigen, Vector2, Vector3, Vector4};

/// Options of [`triangulate_checked`]. Defaults as COLMAP's triangulator.
#[derive(Clone, Debug, PartialEq)]
pub struct TriangulationOptions {
    /// Reject points whose largest triangulation angle is below this
    /// (COLMAP `min_tri_angle` = 1.5 degrees): such points have depth
    /// uncertainty far beyond their lateral one.
    pub min_angle_deg: f64,
    /// Reject points whose reprojection error in any view exceeds this, in
    /// the units of the observations (COLMAP `complete_max_reproj_error` = 4 px).
    pub max_reprojection_error: f64,
    /// Run the nonlinear refinement after the DLT.
    pub refine: bool,
}

impl Default for TriangulationOptions {
    fn default() -> Self {
        Self { min_angle_deg: 1.5, max_reprojection_error: 4.0, refine: true }
    }
}

impl TriangulationOptions {
    pub fn check(&self) -> crate::Result<()> {
        if !(self.min_angle_deg >= 0.0 && self.min_angle_deg < 180.0) || !(self.max_reprojection_error > 0.0) {
            return Err(crate::Error::InvalidInput {
                detail: "triangulation options: need 0 <= min_angle_deg < 180 and max_reprojection_error > 0".into(),
            });
        }
        Ok(())
    }
}

/// Why a point was not triangulated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TriangulationFailure {
    /// Fewer than two views, or the lists differ in length.
    TooFewViews,
    /// No finite point (rays parallel, the point at infinity, non-finite input).
    Degenerate,
    /// Behind (or on the plane of) at least one camera.
    BehindCamera,
    /// Largest triangulation angle below the minimum, degrees.
    SmallAngle(f64),
    /// Largest reprojection error above the maximum.
    LargeError(f64),
}

/// A point that passed every check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangulatedPoint {
    pub point_world: Vector3<f64>,
    /// Largest angle between any two viewing rays, degrees.
    pub angle_deg: f64,
    /// Mean reprojection error over the views.
    pub mean_reprojection_error: f64,
}

/// Linear triangulation: the null vector of the 2n x 4 DLT system
/// `x (P_3 X) - P_1 X = 0, y (P_3 X) - P_2 X = 0`, each row scaled to unit
/// norm so that no view dominates by its units. `None` if degenerate.
pub fn triangulate_dlt(image_from_world: &[Matrix3x4<f64>], points: &[Vector2<f64>]) -> Option<Vector3<f64>> {
    if image_from_world.len() < 2 || image_from_world.len() != points.len() {
        return None;
    }
    let mut normal = Matrix4::<f64>::zeros();
    for (p, x) in image_from_world.iter().zip(points) {
        for (row, coord) in [(0, x.x), (1, x.y)] {
            let r: Vector4<f64> = (p.row(2) * coord - p.row(row)).transpose();
            let n = r.norm();
            if !(n.is_finite() && n > 0.0) {
                return None;
            }
            let r = r / n;
            normal += r * r.transpose();
        }
    }
    let eig = SymmetricEigen::try_new(normal, f64::EPSILON, 200)?;
    let (mut k, mut smallest) = (0, f64::INFINITY);
    for i in 0..4 {
        if eig.eigenvalues[i] < smallest {
            smallest = eig.eigenvalues[i];
            k = i;
        }
    }
    let h = eig.eigenvectors.column(k);
    /// |w| below this (relative to the vector, unit norm) is a point at
    /// infinity for any scene of sane extent (1e10 units away).
    const MIN_W: f64 = 1e-10;
    if h[3].abs() < MIN_W {
        return None;
    }
    let point = Vector3::new(h[0] / h[3], h[1] / h[3], h[2] / h[3]);
    point.iter().all(|v| v.is_finite()).then_some(point)
}

/// Projects a world point; `None` if on the camera plane.
pub fn project(image_from_world: &Matrix3x4<f64>, point_world: &Vector3<f64>) -> Option<Vector2<f64>> {
    let q = image_from_world * point_world.push(1.0);
    (q.z.abs() > f64::MIN_POSITIVE).then(|| Vector2::new(q.x / q.z, q.y / q.z))
}

/// Depth of a point in a view, up to the positive scale of P's third row.
pub fn depth(image_from_world: &Matrix3x4<f64>, point_world: &Vector3<f64>) -> f64 {
    let m: Matrix3<f64> = image_from_world.fixed_view::<3, 3>(0, 0).into_owned();
    let w = (image_from_world.row(2) * point_world.push(1.0))[0];
    w * m.determinant().signum()
}

/// The camera centre: the right null vector of P.
pub fn camera_center(image_from_world: &Matrix3x4<f64>) -> Option<Vector3<f64>> {
    let m: Matrix3<f64> = image_from_world.fixed_view::<3, 3>(0, 0).into_owned();
    let p4: Vector3<f64> = image_from_world.column(3).into_owned();
    Some(-(m.try_inverse()? * p4))
}

/// Angle between the rays from two camera centres to a point, radians.
pub fn triangulation_angle(center1: &Vector3<f64>, center2: &Vector3<f64>, point: &Vector3<f64>) -> f64 {
    let (a, b) = (center1 - point, center2 - point);
    let d = a.norm() * b.norm();
    if d <= 0.0 {
        return 0.0;
    }
    (a.dot(&b) / d).clamp(-1.0, 1.0).acos()
}

/// Refines a point by Levenberg-Marquardt on the summed squared reprojection
/// error (analytic Jacobian). Returns the start point if no step improves it.
pub fn triangulate_nonlinear(
    image_from_world: &[Matrix3x4<f64>],
    points: &[Vector2<f64>],
    initial: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    if image_from_world.len() != points.len() || !initial.iter().all(|v| v.is_finite()) {
        return None;
    }
    let cost = |x: &Vector3<f64>| -> f64 {
        image_from_world
            .iter()
            .zip(points)
            .map(|(p, o)| project(p, x).map_or(f64::INFINITY, |q| (q - o).norm_squared()))
            .sum()
    };
    if !cost(initial).is_finite() {
        return None;
    }
    let normal_equations = |x: &Vector3<f64>| {
        let mut jtj = Matrix3::<f64>::zeros();
        let mut jtr = Vector3::<f64>::zeros();
        for (p, o) in image_from_world.iter().zip(points) {
            let q = p * x.push(1.0);
            let w = q.z;
            let r = Vector2::new(q.x / w - o.x, q.y / w - o.y);
            // d(q_i / w)/dX = (P_i w - P_3 q_i) / w^2 over the first three columns.
            let mut jac = nalgebra::Matrix2x3::<f64>::zeros();
            for c in 0..3 {
                jac[(0, c)] = (p[(0, c)] * w - p[(2, c)] * q.x) / (w * w);
                jac[(1, c)] = (p[(1, c)] * w - p[(2, c)] * q.y) / (w * w);
            }
            jtj += jac.transpose() * jac;
            jtr += jac.transpose() * r;
        }
        (jtj, jtr)
    };
    let tolerances = Tolerances { relative_cost: 1e-14, step: 1e-14, step_scale_by_x: true };
    let (x, _) = levenberg_marquardt(*initial, 50, tolerances, cost, normal_equations);
    Some(x)
}

/// DLT, optional refinement, then the cheirality, angle and error checks.
pub fn triangulate_checked(
    image_from_world: &[Matrix3x4<f64>],
    points: &[Vector2<f64>],
    options: &TriangulationOptions,
) -> Result<TriangulatedPoint, TriangulationFailure> {
    if image_from_world.len() < 2 || image_from_world.len() != points.len() {
        return Err(TriangulationFailure::TooFewViews);
    }
    let mut point = triangulate_dlt(image_from_world, points).ok_or(TriangulationFailure::Degenerate)?;
    if image_from_world.iter().any(|p| !(depth(p, &point) > 0.0)) {
        return Err(TriangulationFailure::BehindCamera);
    }
    if options.refine {
        point = triangulate_nonlinear(image_from_world, points, &point).ok_or(TriangulationFailure::Degenerate)?;
        if image_from_world.iter().any(|p| !(depth(p, &point) > 0.0)) {
            return Err(TriangulationFailure::BehindCamera);
        }
    }
    let mut angle: f64 = 0.0;
    for i in 0..image_from_world.len() {
        for j in i + 1..image_from_world.len() {
            let (Some(a), Some(b)) = (camera_center(&image_from_world[i]), camera_center(&image_from_world[j])) else {
                return Err(TriangulationFailure::Degenerate);
            };
            angle = angle.max(triangulation_angle(&a, &b, &point));
        }
    }
    let angle_deg = angle.to_degrees();
    if angle_deg < options.min_angle_deg {
        return Err(TriangulationFailure::SmallAngle(angle_deg));
    }
    let mut sum = 0.0;
    let mut worst: f64 = 0.0;
    for (p, o) in image_from_world.iter().zip(points) {
        let e = project(p, &point).map_or(f64::INFINITY, |q| (q - o).norm());
        sum += e;
        worst = worst.max(e);
    }
    if !(worst <= options.max_reprojection_error) {
        return Err(TriangulationFailure::LargeError(worst));
    }
    Ok(TriangulatedPoint { point_world: point, angle_deg, mean_reprojection_error: sum / points.len() as f64 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    fn camera(k: &Matrix3<f64>, axis_angle: Vector3<f64>, center: Vector3<f64>) -> Matrix3x4<f64> {
        let r = Rotation3::from_scaled_axis(axis_angle);
        let t = -(r * center);
        let mut rt = Matrix3x4::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        rt.set_column(3, &t);
        k * rt
    }

    fn k() -> Matrix3<f64> {
        Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0)
    }

    /// Deterministic pseudo-noise in [-1, 1] (a hash, so no RNG crate needed here).
    fn noise(i: usize) -> f64 {
        let x = ((i as f64 + 1.0) * 12.9898).sin() * 43758.5453;
        2.0 * (x - x.floor()) - 1.0
    }

    #[test]
    fn dlt_is_exact_without_noise_over_n_views() {
        let k = k();
        let cams: Vec<_> = (0..4)
            .map(|i| camera(&k, Vector3::new(0.0, -0.05 * i as f64, 0.0), Vector3::new(0.5 * i as f64, 0.0, 0.0)))
            .collect();
        let x = Vector3::new(0.3, -0.2, 6.0);
        let obs: Vec<_> = cams.iter().map(|p| project(p, &x).unwrap()).collect();
        let est = triangulate_dlt(&cams, &obs).unwrap();
        assert!((est - x).norm() < 1e-9, "{est}");
    }

    #[test]
    fn nonlinear_reduces_reprojection_error_under_noise() {
        let k = k();
        let cams = [
            camera(&k, Vector3::zeros(), Vector3::zeros()),
            camera(&k, Vector3::new(0.0, -0.15, 0.0), Vector3::new(1.0, 0.0, 0.0)),
            camera(&k, Vector3::new(0.05, 0.1, 0.0), Vector3::new(-0.8, 0.3, 0.0)),
        ];
        let (mut dlt_sum, mut nl_sum, mut err_sum) = (0.0, 0.0, 0.0);
        for i in 0..50 {
            let x = Vector3::new(noise(3 * i), noise(3 * i + 1) * 0.7, 6.0 + 2.0 * noise(3 * i + 2));
            // Uniform noise in [-1.5, 1.5] px per coordinate (sd ~0.87 px).
            let obs: Vec<_> = cams
                .iter()
                .enumerate()
                .map(|(v, p)| {
                    project(p, &x).unwrap() + Vector2::new(noise(1000 + 7 * i + v), noise(2000 + 7 * i + v)) * 1.5
                })
                .collect();
            let dlt = triangulate_dlt(&cams, &obs).unwrap();
            let nl = triangulate_nonlinear(&cams, &obs, &dlt).unwrap();
            let reproj = |p: &Vector3<f64>| -> f64 {
                cams.iter().zip(&obs).map(|(c, o)| (project(c, p).unwrap() - o).norm_squared()).sum()
            };
            // Nonlinear never worse than its start.
            assert!(reproj(&nl) <= reproj(&dlt) + 1e-12);
            dlt_sum += reproj(&dlt);
            nl_sum += reproj(&nl);
            err_sum += (nl - x).norm();
        }
        assert!(nl_sum < dlt_sum, "{nl_sum} vs {dlt_sum}");
        // Depth sd ~ sigma * z^2 / (f * b) ~ 0.87 * 36 / 800 ~ 0.04 for the
        // widest pair; 0.1 mean error is ~2.5x that.
        assert!(err_sum / 50.0 < 0.1, "mean 3D error {}", err_sum / 50.0);
    }

    #[test]
    fn checks_report_behind_small_angle_and_degenerate() {
        let k = k();
        let c1 = camera(&k, Vector3::zeros(), Vector3::zeros());
        let c2 = camera(&k, Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0));
        let opts = TriangulationOptions::default();
        // In front: fine.
        let x = Vector3::new(0.5, 0.0, 5.0);
        let obs = [project(&c1, &x).unwrap(), project(&c2, &x).unwrap()];
        let ok = triangulate_checked(&[c1, c2], &obs, &opts).unwrap();
        assert!((ok.point_world - x).norm() < 1e-9 && (ok.angle_deg - 11.42).abs() < 0.01);
        // Behind both cameras: same pixels as a point at -z (mirror).
        let behind = Vector3::new(0.5, 0.0, -5.0);
        let obs_b = [project(&c1, &behind).unwrap(), project(&c2, &behind).unwrap()];
        assert_eq!(triangulate_checked(&[c1, c2], &obs_b, &opts), Err(TriangulationFailure::BehindCamera));
        // Far away: angle 1 / 200 rad ~ 0.29 deg < 1.5.
        let far = Vector3::new(0.5, 0.0, 200.0);
        let obs_f = [project(&c1, &far).unwrap(), project(&c2, &far).unwrap()];
        assert!(
            matches!(triangulate_checked(&[c1, c2], &obs_f, &opts), Err(TriangulationFailure::SmallAngle(a)) if a < 0.3)
        );
        // Same camera twice: parallel rays, no finite point or tiny angle; never NaN, never Ok.
        let r = triangulate_checked(&[c1, c1], &[obs[0], obs[0]], &opts);
        assert!(r.is_err(), "{r:?}");
        assert_eq!(triangulate_checked(&[c1], &obs[..1], &opts), Err(TriangulationFailure::TooFewViews));
        let nan = [Vector2::new(f64::NAN, 0.0), obs[1]];
        assert!(triangulate_checked(&[c1, c2], &nan, &opts).is_err());
    }
}
