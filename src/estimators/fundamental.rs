//! Fundamental matrix by the normalised 8-point algorithm (Hartley 1997):
//! Hartley-normalise both point sets, solve the linear epipolar constraint,
//! enforce rank 2 by zeroing the smallest singular value, denormalise. With
//! more than 8 points the same code is the least-squares fit LO-RANSAC uses.
//! Convention: `x2^T F x1 = 0`, so `F x1` is the epipolar line in image 2.

use super::{
    epipolar_row, hartley_normalisation, sampson_error_sq, Correspondence, Estimator, HomogeneousSystem9, Solutions,
};
use nalgebra::{Matrix3, Vector3, SVD};

/// The normalised 8-point estimator. Residual: squared Sampson distance, in
/// the (squared) units of the input points, usually pixels.
#[derive(Clone, Copy, Debug, Default)]
pub struct FundamentalEightPoint;

impl Estimator for FundamentalEightPoint {
    type Sample = Correspondence;
    type Model = Matrix3<f64>;
    const MIN_SAMPLES: usize = 8;

    fn fit(&self, samples: &[Correspondence], out: &mut Solutions<Matrix3<f64>>) {
        if let Some(f) = fundamental_eight_point(samples) {
            out.push(f);
        }
    }

    fn residual_sq(&self, f: &Matrix3<f64>, c: &Correspondence) -> f64 {
        sampson_error_sq(f, c)
    }
}

/// Rank-2 fundamental matrix from 8 or more correspondences, unit Frobenius
/// norm. `None` for fewer than 8, coincident or non-finite points.
pub fn fundamental_eight_point(samples: &[Correspondence]) -> Option<Matrix3<f64>> {
    if samples.len() < FundamentalEightPoint::MIN_SAMPLES {
        return None;
    }
    let t1 = hartley_normalisation(samples.iter().map(|c| c.x1))?;
    let t2 = hartley_normalisation(samples.iter().map(|c| c.x2))?;
    let mut system = HomogeneousSystem9::new();
    for c in samples {
        // Hartley's transforms are affine, so the normalised points keep w = 1.
        let a = t1 * Vector3::new(c.x1.x, c.x1.y, 1.0);
        let b = t2 * Vector3::new(c.x2.x, c.x2.y, 1.0);
        system.push(epipolar_row(&a.xy(), &b.xy()));
    }
    let [v] = system.null_space::<1>()?;
    let f_normalised = Matrix3::from_row_slice(v.as_slice());
    let f = t2.transpose() * enforce_rank2(&f_normalised)? * t1;
    let norm = f.norm();
    (norm > 0.0 && norm.is_finite()).then(|| f / norm)
}

/// The nearest rank-2 matrix in Frobenius norm.
pub fn enforce_rank2(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = SVD::try_new(*m, true, true, f64::EPSILON, 200)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut s = svd.singular_values;
    // try_new sorts descending.
    s[2] = 0.0;
    Some(u * Matrix3::from_diagonal(&s) * v_t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimators::test_scenes::{two_view_scene, Structure};
    use crate::estimators::{ransac, RansacOptions};

    /// Sampson threshold in px: 2 px is ~ the 95 % radius of 1 px isotropic noise
    /// in one image's epipolar distance (chi-square 1 dof, 95 % = 1.96 sigma).
    const MAX_ERROR_PX: f64 = 2.0;

    #[test]
    fn eight_point_is_exact_on_clean_data_and_rank_two() {
        let scene = two_view_scene(3, 8, 0.0, 0.0, Structure::General);
        let f = fundamental_eight_point(&scene.pixels()).expect("F");
        assert!(f.determinant().abs() < 1e-12);
        for c in scene.pixels() {
            assert!(sampson_error_sq(&f, &c) < 1e-16, "{}", sampson_error_sq(&f, &c));
        }
        // F agrees with the true K^-T [t]x R K^-1 up to scale.
        let e = crate::estimators::skew(&scene.cam2_from_cam1.translation.vector)
            * scene.cam2_from_cam1.rotation.to_rotation_matrix().matrix();
        let k_inv = scene.k.try_inverse().unwrap();
        let f_true = k_inv.transpose() * e * k_inv;
        let f_true = f_true / f_true.norm();
        let diff = (f - f_true).norm().min((f + f_true).norm());
        assert!(diff < 1e-8, "{diff}");
    }

    #[test]
    fn ransac_fundamental_with_noise_and_outliers() {
        for (outliers, seed) in [(0.3, 11), (0.5, 12)] {
            let scene = two_view_scene(seed, 300, outliers, 1.0, Structure::General);
            let opts = RansacOptions { max_error: MAX_ERROR_PX, ..Default::default() };
            let rep = ransac(&FundamentalEightPoint, &scene.pixels(), &opts).expect("F");
            let (recall, precision) = scene.recall_precision(&rep.inlier_mask);
            // At 2 px on 1 px noise ~90 % of true inliers pass (the rest are
            // the Gaussian tail); random outliers fall near some epipolar line
            // with probability ~ 2*2px*line length / image area, a few %.
            assert!(recall > 0.85 && precision > 0.95, "outliers {outliers}: recall {recall} precision {precision}");
        }
    }

    #[test]
    fn degenerate_inputs_give_none_not_nan() {
        let scene = two_view_scene(5, 8, 0.0, 0.0, Structure::General);
        let c = scene.pixels();
        assert!(fundamental_eight_point(&c[..7]).is_none());
        let c = vec![c[0]; 8];
        // All identical: no normalisation possible.
        assert!(fundamental_eight_point(&c).is_none());
        let mut nan = scene.pixels();
        nan[3].x1.x = f64::NAN;
        assert!(fundamental_eight_point(&nan).is_none());
    }
}
