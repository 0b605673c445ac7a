//! Homography by the normalised 4-point DLT (Hartley & Zisserman, alg. 4.2):
//! `x2 ~ H x1`. Hartley-normalise both sets, take the null vector of the
//! 2n x 9 DLT system, denormalise. More than 4 points give the least-squares
//! DLT used by local optimisation.

use super::{apply_h, hartley_normalisation, Correspondence, Estimator, HomogeneousSystem9, Solutions};
use nalgebra::{Matrix3, Vector2, Vector3};

/// The normalised 4-point estimator. Residual: squared transfer error in
/// image 2, `|x2 - H x1|^2` (as COLMAP), in the input's units squared.
#[derive(Clone, Copy, Debug, Default)]
pub struct HomographyFourPoint;

impl Estimator for HomographyFourPoint {
    type Sample = Correspondence;
    type Model = Matrix3<f64>;
    const MIN_SAMPLES: usize = 4;

    fn fit(&self, samples: &[Correspondence], out: &mut Solutions<Matrix3<f64>>) {
        if let Some(h) = homography_dlt(samples) {
            out.push(h);
        }
    }

    fn residual_sq(&self, h: &Matrix3<f64>, c: &Correspondence) -> f64 {
        let q = h * Vector3::new(c.x1.x, c.x1.y, 1.0);
        if q.z.abs() < f64::MIN_POSITIVE {
            return f64::INFINITY;
        }
        (Vector2::new(q.x / q.z, q.y / q.z) - c.x2).norm_squared()
    }
}

/// Homography from 4 or more correspondences, normalised so `H[(2,2)]`-scale
/// is unit Frobenius norm. `None` when degenerate (e.g. 3 collinear of 4) or
/// non-finite.
pub fn homography_dlt(samples: &[Correspondence]) -> Option<Matrix3<f64>> {
    if samples.len() < HomographyFourPoint::MIN_SAMPLES {
        return None;
    }
    let t1 = hartley_normalisation(samples.iter().map(|c| c.x1))?;
    let t2 = hartley_normalisation(samples.iter().map(|c| c.x2))?;
    if samples.len() == 4 && has_collinear_triple(samples) {
        return None;
    }
    let mut system = HomogeneousSystem9::new();
    for c in samples {
        let a = apply_h(&t1, &c.x1);
        let b = apply_h(&t2, &c.x2);
        system.push([-a.x, -a.y, -1.0, 0.0, 0.0, 0.0, b.x * a.x, b.x * a.y, b.x]);
        system.push([0.0, 0.0, 0.0, -a.x, -a.y, -1.0, b.y * a.x, b.y * a.y, b.y]);
    }
    let [v] = system.null_space::<1>()?;
    let h_normalised = Matrix3::from_row_slice(v.as_slice());
    let h = t2.try_inverse()? * h_normalised * t1;
    let norm = h.norm();
    (norm > 0.0 && norm.is_finite() && h.determinant().abs() > 1e-14 * norm.powi(3)).then(|| h / norm)
}

/// A minimal sample with three collinear points (in either image) fixes no
/// homography; the DLT would return an arbitrary singular one.
fn has_collinear_triple(s: &[Correspondence]) -> bool {
    /// Relative area below which three points count as collinear; well below
    /// any real configuration, far above rounding (1e-16).
    const COLLINEAR_REL_AREA: f64 = 1e-10;
    let tri = |a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>| {
        let (u, v) = (b - a, c - a);
        (u.x * v.y - u.y * v.x).abs() <= COLLINEAR_REL_AREA * (u.norm_squared() + v.norm_squared())
    };
    for (i, j, k) in [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)] {
        if tri(s[i].x1, s[j].x1, s[k].x1) || tri(s[i].x2, s[j].x2, s[k].x2) {
            return true;
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimators::test_scenes::{two_view_scene, Structure};
    use crate::estimators::{ransac, RansacOptions};

    /// Transfer-error threshold: with 1 px noise in both images the transfer
    /// residual has sd ~sqrt(2) px per axis; 4 px is ~2.8 sd radial (COLMAP's default too).
    const MAX_ERROR_PX: f64 = 4.0;

    #[test]
    fn four_point_exact_on_a_plane() {
        let scene = two_view_scene(21, 20, 0.0, 0.0, Structure::Planar);
        let c = scene.pixels();
        let h = homography_dlt(&c[..4]).expect("H");
        for x in &c {
            assert!(HomographyFourPoint.residual_sq(&h, x) < 1e-12);
        }
    }

    #[test]
    fn ransac_homography_with_noise_and_outliers() {
        for (outliers, seed) in [(0.3, 22), (0.5, 23)] {
            let scene = two_view_scene(seed, 300, outliers, 1.0, Structure::Planar);
            let opts = RansacOptions { max_error: MAX_ERROR_PX, ..Default::default() };
            let rep = ransac(&HomographyFourPoint, &scene.pixels(), &opts).expect("H");
            let (recall, precision) = scene.recall_precision(&rep.inlier_mask);
            assert!(recall > 0.9 && precision > 0.97, "outliers {outliers}: recall {recall} precision {precision}");
        }
    }

    #[test]
    fn collinear_and_duplicate_samples_are_rejected() {
        let line: Vec<Correspondence> = (0..4)
            .map(|i| Correspondence::new(Vector2::new(i as f64, 2.0 * i as f64), Vector2::new(i as f64 + 1.0, 3.0)))
            .collect();
        assert!(homography_dlt(&line).is_none());
        let dup = vec![line[0]; 6];
        assert!(homography_dlt(&dup).is_none());
    }
}
