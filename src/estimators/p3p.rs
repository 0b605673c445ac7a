//! P3P: the pose of a calibrated camera from three 2D-3D correspondences,
//! after Grunert (1841) in the form reviewed by Haralick et al. (1994),
//! derived here afresh. With depths `s_i` along the unit bearings `j_i` and
//! the world distances between the points, the law of cosines gives three
//! quadratics; writing `s2 = u s1`, `s3 = v s1` and eliminating `s1` leaves
//! two quadratics in `u` whose difference is linear in `u`, so `u` is a
//! rational function of `v` and substituting back gives a quartic in `v`.
//! Each positive real root yields the three camera-frame points, and the
//! rigid motion between two congruent triangles is the pose: up to four
//! solutions. Unlike the DLT it works for coplanar points (a ground plane,
//! a facade), and a 3-point sample needs far fewer RANSAC iterations at a
//! given outlier ratio (0.5^3 against 0.5^6 all-inlier chance).
//!
//! Image points are normalised coordinates `K^-1 [u v 1]^T`; the residual is
//! the reprojection error in the same units, as for [`super::pnp::PnpDlt`].

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, SVector, Schur, Translation3, UnitQuaternion, Vector3};

use super::point_observation::{reprojection_residual, PointObservation};
use super::{levenberg_marquardt, Estimator, Solutions};

/// Coefficients are dropped as zero below this fraction of the largest one.
const NEGLIGIBLE_COEFFICIENT: f64 = 1e-12;
/// A root whose imaginary part is below this (relative) is taken as real;
/// a spurious one only costs RANSAC a model to score.
const MAX_RELATIVE_IMAG: f64 = 1e-6;
/// Newton steps that polish each root of the quartic.
const NEWTON_STEPS: usize = 3;
/// Newton steps on the depths; each roughly doubles the correct digits.
const DEPTH_NEWTON_STEPS: usize = 4;
/// LM iterations when the estimator refits on many samples (local optimisation).
const REFIT_ITERATIONS: usize = 10;

/// The P3P estimator (minimal: 3 samples; given more, as local optimisation
/// does, it solves on the first three and refines the best pose on all of
/// them). Model: `cam_from_world`.
#[derive(Clone, Copy, Debug, Default)]
pub struct P3p;

impl Estimator for P3p {
    type Sample = PointObservation;
    type Model = Isometry3<f64>;
    const MIN_SAMPLES: usize = 3;

    fn fit(&self, samples: &[PointObservation], out: &mut Solutions<Isometry3<f64>>) {
        if samples.len() < 3 {
            return;
        }
        let mut minimal = Solutions::default();
        p3p(&[samples[0], samples[1], samples[2]], &mut minimal);
        if samples.len() == 3 {
            minimal.iter().for_each(|m| out.push(m));
            return;
        }
        let cost = |pose: &Isometry3<f64>| samples.iter().map(|s| self.residual_sq(pose, s).min(1.0)).sum::<f64>();
        let Some(best) = minimal.iter().min_by(|a, b| cost(a).total_cmp(&cost(b))) else { return };
        out.push(refine_on_all(&best, samples));
    }

    fn residual_sq(&self, cam_from_world: &Isometry3<f64>, s: &PointObservation) -> f64 {
        reprojection_residual(cam_from_world, s).map_or(f64::INFINITY, |r| r.norm_squared())
    }
}

/// LM on every sample's reprojection error (no heap: the samples are read in place).
fn refine_on_all(pose: &Isometry3<f64>, samples: &[PointObservation]) -> Isometry3<f64> {
    let (r0, t0) = (pose.rotation, pose.translation.vector);
    let pose_of = |p: &SVector<f64, 6>| {
        Isometry3::from_parts(
            Translation3::from(t0 + Vector3::new(p[3], p[4], p[5])),
            UnitQuaternion::from_scaled_axis(Vector3::new(p[0], p[1], p[2])) * r0,
        )
    };
    /// Behind the camera during a trial step: about an image width off, so LM rejects the step.
    const BEHIND: f64 = 1.0;
    let (params, cost) = levenberg_marquardt::<6, 2>(SVector::zeros(), samples.len(), REFIT_ITERATIONS, |p, i| {
        reprojection_residual(&pose_of(p), &samples[i]).unwrap_or(nalgebra::Vector2::new(BEHIND, BEHIND))
    });
    if cost.is_finite() {
        pose_of(&params)
    } else {
        *pose
    }
}

/// Polynomial coefficients, lowest power first.
type Poly = [f64; 5];

fn poly_mul(a: &Poly, b: &Poly) -> Poly {
    let mut out = [0.0; 5];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            if i + j < 5 {
                out[i + j] += x * y;
            }
        }
    }
    out
}

fn poly_eval(p: &Poly, x: f64) -> f64 {
    p.iter().rev().fold(0.0, |acc, c| acc * x + c)
}

fn poly_derivative_eval(p: &Poly, x: f64) -> f64 {
    (1..5).rev().fold(0.0, |acc, k| acc * x + k as f64 * p[k])
}

/// Real roots of a polynomial of degree at most 4, by the eigenvalues of its
/// companion matrix, each polished by Newton's method.
fn real_roots(p: &Poly, roots: &mut [f64; 4]) -> usize {
    let scale = p.iter().fold(0.0f64, |m, c| m.max(c.abs()));
    if !(scale > 0.0 && scale.is_finite()) {
        return 0;
    }
    let Some(degree) = (1..5).rev().find(|&k| p[k].abs() > NEGLIGIBLE_COEFFICIENT * scale) else { return 0 };
    let monic: Vec4 = std::array::from_fn(|k| if k < degree { p[k] / p[degree] } else { 0.0 });
    let mut count = 0;
    let mut push = |x: f64, count: &mut usize| {
        let mut x = x;
        for _ in 0..NEWTON_STEPS {
            let d = poly_derivative_eval(p, x);
            if d == 0.0 {
                break;
            }
            let step = poly_eval(p, x) / d;
            if !step.is_finite() {
                break;
            }
            x -= step;
        }
        if x.is_finite() && *count < 4 {
            roots[*count] = x;
            *count += 1;
        }
    };
    match degree {
        1 => push(-monic[0], &mut count),
        2 => {
            let (b, c) = (monic[1], monic[0]);
            let disc = b * b - 4.0 * c;
            if disc >= 0.0 {
                // The stable pair: q = -(b + sign(b) sqrt(disc)) / 2, roots q and c / q.
                let q = -0.5 * (b + b.signum() * disc.sqrt());
                if q != 0.0 {
                    push(q, &mut count);
                    push(c / q, &mut count);
                } else {
                    push(0.0, &mut count);
                }
            }
        }
        _ => {
            // Companion matrix of the monic polynomial, padded to 4x4 for a
            // static size; a cubic gets an extra root at 0, skipped below.
            let mut companion = Matrix4::<f64>::zeros();
            for k in 1..degree {
                companion[(k, k - 1)] = 1.0;
            }
            for k in 0..degree {
                companion[(k, degree - 1)] = -monic[k];
            }
            let Some(schur) = Schur::try_new(companion, f64::EPSILON, 200) else { return 0 };
            for (k, lambda) in schur.complex_eigenvalues().iter().enumerate() {
                if degree == 3 && k >= 3 {
                    break;
                }
                if lambda.im.abs() <= MAX_RELATIVE_IMAG * (1.0 + lambda.re.abs()) {
                    push(lambda.re, &mut count);
                }
            }
        }
    }
    count
}

type Vec4 = [f64; 4];

/// An orthonormal frame (as columns) from a triangle: first axis along p1->p2,
/// third normal to the triangle. `None` for a degenerate (collinear) triangle.
fn triangle_frame(p1: &Vector3<f64>, p2: &Vector3<f64>, p3: &Vector3<f64>) -> Option<Matrix3<f64>> {
    let e1 = (p2 - p1).try_normalize(1e-12)?;
    let e3 = e1.cross(&(p3 - p1)).try_normalize(1e-12)?;
    let e2 = e3.cross(&e1);
    Some(Matrix3::from_columns(&[e1, e2, e3]))
}

/// Newton steps on the three law-of-cosines equations themselves: a root
/// near a double root of the quartic comes out of the eigen-solve with
/// only ~half the digits, and these steps restore them (as Lambda Twist does).
fn polish_depths(depths: [f64; 3], cosines: [f64; 3], squared_sides: [f64; 3]) -> [f64; 3] {
    let [ca, cb, cg] = cosines;
    let residual = |s: &[f64; 3]| {
        Vector3::new(
            s[1] * s[1] + s[2] * s[2] - 2.0 * s[1] * s[2] * ca - squared_sides[0],
            s[0] * s[0] + s[2] * s[2] - 2.0 * s[0] * s[2] * cb - squared_sides[1],
            s[0] * s[0] + s[1] * s[1] - 2.0 * s[0] * s[1] * cg - squared_sides[2],
        )
    };
    let mut s = depths;
    let mut r = residual(&s);
    for _ in 0..DEPTH_NEWTON_STEPS {
        let jacobian = Matrix3::new(
            0.0,
            2.0 * (s[1] - s[2] * ca),
            2.0 * (s[2] - s[1] * ca),
            2.0 * (s[0] - s[2] * cb),
            0.0,
            2.0 * (s[2] - s[0] * cb),
            2.0 * (s[0] - s[1] * cg),
            2.0 * (s[1] - s[0] * cg),
            0.0,
        );
        let Some(step) = jacobian.lu().solve(&r) else { break };
        let candidate = [s[0] - step[0], s[1] - step[1], s[2] - step[2]];
        let rc = residual(&candidate);
        if !(rc.norm() < r.norm()) {
            break;
        }
        s = candidate;
        r = rc;
    }
    s
}

/// Every pose (`cam_from_world`) consistent with three correspondences:
/// up to four. Nothing for collinear world points or degenerate rays.
pub fn p3p(samples: &[PointObservation; 3], out: &mut Solutions<Isometry3<f64>>) {
    let world: [Vector3<f64>; 3] = std::array::from_fn(|i| samples[i].point_world);
    let mut bearings = [Vector3::zeros(); 3];
    for (b, s) in bearings.iter_mut().zip(samples) {
        let Some(unit) = Vector3::new(s.point_image.x, s.point_image.y, 1.0).try_normalize(1e-12) else { return };
        *b = unit;
    }
    // Side lengths opposite each point, divided by b (so b = 1) for conditioning.
    let b_len = (world[0] - world[2]).norm();
    if !(b_len > 0.0 && b_len.is_finite()) {
        return;
    }
    let a2 = ((world[1] - world[2]).norm() / b_len).powi(2);
    let c2 = ((world[0] - world[1]).norm() / b_len).powi(2);
    let cos_alpha = bearings[1].dot(&bearings[2]);
    let cos_beta = bearings[0].dot(&bearings[2]);
    let cos_gamma = bearings[0].dot(&bearings[1]);
    // With s2 = u s1, s3 = v s1 and b = 1:
    //   (A) u^2 - 2 cos_alpha v u + [v^2 - a2 (1 + v^2 - 2 v cos_beta)] = 0
    //   (B) u^2 - 2 cos_gamma u   + [1   - c2 (1 + v^2 - 2 v cos_beta)] = 0
    // (A) - (B) is linear in u: u = n(v) / d(v).
    let p0: Poly = [-a2, 2.0 * a2 * cos_beta, 1.0 - a2, 0.0, 0.0];
    let q0: Poly = [1.0 - c2, 2.0 * c2 * cos_beta, -c2, 0.0, 0.0];
    let n: Poly = std::array::from_fn(|k| q0[k] - p0[k]);
    let d: Poly = [2.0 * cos_gamma, -2.0 * cos_alpha, 0.0, 0.0, 0.0];
    // (B) times d^2: n^2 - 2 cos_gamma n d + q0 d^2 = 0, a quartic in v.
    let nn = poly_mul(&n, &n);
    let nd = poly_mul(&n, &d);
    let q0dd = poly_mul(&q0, &poly_mul(&d, &d));
    let quartic: Poly = std::array::from_fn(|k| nn[k] - 2.0 * cos_gamma * nd[k] + q0dd[k]);
    let mut roots = [0.0; 4];
    let count = real_roots(&quartic, &mut roots);
    let Some(world_frame) = triangle_frame(&world[0], &world[1], &world[2]) else { return };
    for (i, &v) in roots[..count].iter().enumerate() {
        // Repeated roots give the same pose twice.
        if roots[..i].iter().any(|&w| (w - v).abs() < 1e-10 * (1.0 + v.abs())) {
            continue;
        }
        let dv = poly_eval(&d, v);
        if !(v > 0.0) || dv.abs() < 1e-12 {
            continue;
        }
        let u = poly_eval(&n, v) / dv;
        let denom = 1.0 + v * v - 2.0 * v * cos_beta;
        if !(u > 0.0 && denom > 0.0) {
            continue;
        }
        let s1 = b_len / denom.sqrt();
        let depths = polish_depths(
            [s1, u * s1, v * s1],
            [cos_alpha, cos_beta, cos_gamma],
            [a2 * b_len * b_len, b_len * b_len, c2 * b_len * b_len],
        );
        let cam = [bearings[0] * depths[0], bearings[1] * depths[1], bearings[2] * depths[2]];
        let Some(cam_frame) = triangle_frame(&cam[0], &cam[1], &cam[2]) else { continue };
        let r = cam_frame * world_frame.transpose();
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let t = cam[0] - rotation * world[0];
        if t.iter().all(|x| x.is_finite()) {
            out.push(Isometry3::from_parts(Translation3::from(t), rotation));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimators::pnp::{estimate_absolute_pose, AbsolutePoseOptions, PnpDlt};
    use crate::estimators::test_scenes::{gaussian, random_unit, rotation_error_deg, FOCAL_PX};
    use crate::estimators::{ransac, RansacOptions, SplitMix64};
    use nalgebra::{Point3, Vector2};

    /// Points in front of a camera at distance ~6 (in a 4x3x4 box, or on the
    /// plane z = 0 when `planar`), `noise_px` Gaussian noise, outliers anywhere in the image.
    fn scene(
        seed: u64,
        n: usize,
        outlier_ratio: f64,
        noise_px: f64,
        planar: bool,
    ) -> (Isometry3<f64>, Vec<PointObservation>, Vec<bool>) {
        let mut rng = SplitMix64::new(seed);
        let rotation = UnitQuaternion::from_scaled_axis(random_unit(&mut rng) * 0.3);
        let cam_from_world = Isometry3::from_parts(Translation3::new(0.3, -0.2, 6.0), rotation);
        let (mut samples, mut is_inlier) = (Vec::new(), Vec::new());
        while samples.len() < n {
            let z = if planar { 0.0 } else { 4.0 * rng.unit_f64() - 2.0 };
            let x = Vector3::new(4.0 * rng.unit_f64() - 2.0, 3.0 * rng.unit_f64() - 1.5, z);
            let c = cam_from_world * Point3::from(x);
            let img = Vector2::new(c.x / c.z, c.y / c.z);
            if c.z < 1.0 || img.x.abs() > 0.4 || img.y.abs() > 0.3 {
                continue;
            }
            let outlier = rng.unit_f64() < outlier_ratio;
            let point_image = if outlier {
                Vector2::new(0.8 * rng.unit_f64() - 0.4, 0.6 * rng.unit_f64() - 0.3)
            } else {
                img + Vector2::new(gaussian(&mut rng), gaussian(&mut rng)) * (noise_px / FOCAL_PX)
            };
            samples.push(PointObservation { point_world: x, point_image });
            is_inlier.push(!outlier);
        }
        (cam_from_world, samples, is_inlier)
    }

    /// Exact data: a solution matches the truth to rounding (double precision
    /// through a quartic and a companion eigen-solve loses ~6 digits at worst).
    const EXACT_ROTATION_DEG: f64 = 1e-6;
    const EXACT_TRANSLATION: f64 = 1e-6;
    /// Normalised units: 1e-6 is a thousandth of a pixel at f = 800.
    const EXACT_REPROJECTION: f64 = 1e-6;

    #[test]
    fn one_of_the_solutions_is_the_true_pose_on_clean_data() {
        let mut found = 0;
        for seed in 0..200 {
            let (truth, samples, _) = scene(1000 + seed, 3, 0.0, 0.0, seed % 2 == 0);
            let mut out = Solutions::default();
            p3p(&[samples[0], samples[1], samples[2]], &mut out);
            assert!(out.len() <= 4);
            let hit = out.iter().any(|pose| {
                rotation_error_deg(&pose.rotation, &truth.rotation) < EXACT_ROTATION_DEG
                    && (pose.translation.vector - truth.translation.vector).norm() < EXACT_TRANSLATION
            });
            // Every solution reprojects the three points exactly.
            for pose in out.iter() {
                for s in &samples {
                    assert!(
                        reprojection_residual(&pose, s).is_some_and(|r| r.norm() < EXACT_REPROJECTION),
                        "seed {seed}: {:?}",
                        reprojection_residual(&pose, s)
                    );
                }
            }
            found += hit as usize;
        }
        // Near-degenerate draws (a double root lost to rounding) may miss; they are rare.
        assert!(found >= 198, "true pose among the solutions in {found} of 200 draws");
    }

    #[test]
    fn degenerate_samples_give_nothing() {
        let (_, samples, _) = scene(5, 3, 0.0, 0.0, false);
        let mut out = Solutions::default();
        p3p(&[samples[0], samples[0], samples[1]], &mut out);
        assert!(out.is_empty());
        let mut collinear = [samples[0], samples[1], samples[2]];
        collinear[2].point_world = 2.0 * collinear[1].point_world - collinear[0].point_world;
        p3p(&collinear, &mut out);
        assert!(out.is_empty());
        let mut nan = [samples[0], samples[1], samples[2]];
        nan[1].point_image.x = f64::NAN;
        p3p(&nan, &mut out);
        assert!(out.is_empty());
    }

    /// As for the DLT's test: 1 px noise, ~200 inliers over a 4-unit extent
    /// at 6 units; refined poses land within ~0.05 deg / 0.01 units.
    const MAX_ROTATION_ERROR_DEG: f64 = 0.2;
    const MAX_CENTRE_ERROR: f64 = 0.05;

    #[test]
    fn ransac_p3p_with_noise_and_outliers_also_on_a_plane() {
        for (outliers, seed, planar) in [(0.3, 71, false), (0.6, 72, false), (0.5, 73, true)] {
            let (truth, samples, is_inlier) = scene(seed, 400, outliers, 1.0, planar);
            let options = AbsolutePoseOptions {
                ransac: RansacOptions { max_error: 3.0 / FOCAL_PX, ..Default::default() },
                ..Default::default()
            };
            let report = estimate_absolute_pose(&samples, &options).unwrap();
            let p = report.cam_from_world;
            let rot = rotation_error_deg(&p.rotation, &truth.rotation);
            let centre = (p.inverse().translation.vector - truth.inverse().translation.vector).norm();
            let true_inliers = is_inlier.iter().filter(|b| **b).count();
            let found = report.inlier_mask.iter().zip(&is_inlier).filter(|(a, b)| **a && **b).count();
            assert!(
                rot < MAX_ROTATION_ERROR_DEG && centre < MAX_CENTRE_ERROR,
                "outliers {outliers} planar {planar}: rot {rot} centre {centre}"
            );
            assert!(found as f64 > 0.95 * true_inliers as f64, "{found} of {true_inliers} inliers found");
            // Few iterations: a 3-point sample is all inliers far more often than a 6-point one.
            assert!(report.linear.iterations < 300, "{} iterations", report.linear.iterations);
        }
        // On the plane the DLT is degenerate: it cannot find the pose there.
        let (truth, samples, _) = scene(73, 400, 0.5, 1.0, true);
        let dlt = ransac(
            &PnpDlt,
            &samples,
            &RansacOptions { max_error: 3.0 / FOCAL_PX, max_iterations: 2000, ..Default::default() },
        );
        let dlt_ok = dlt.is_ok_and(|r| rotation_error_deg(&r.model.rotation, &truth.rotation) < MAX_ROTATION_ERROR_DEG);
        assert!(!dlt_ok, "the planar case should defeat the DLT (else this test shows nothing)");
    }
}
