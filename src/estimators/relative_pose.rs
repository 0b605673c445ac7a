//! Relative pose from an essential matrix: the four (R, t) candidates of
//! `E = [t]x R` (Hartley & Zisserman 9.6.2), the cheirality test that picks
//! the one placing most points in front of both cameras, and a nonlinear
//! refinement of (R, t) on the Sampson error, with t kept on the unit sphere
//! (two-view geometry fixes translation only up to scale).
//!
//! Convention: `cam2_from_cam1` maps a point in camera 1's frame to camera
//! 2's, so `x2 ~ R x1 + t` and `x2^T E x1 = 0` with `E = [t]x R`.

use super::{levenberg_marquardt, sampson_error_sq, skew, Correspondence};
use crate::geometry::triangulation::{depth, triangulate_dlt};
use nalgebra::{
    Isometry3, Matrix3, Matrix3x4, Rotation3, SVector, Translation3, UnitQuaternion, Vector1, Vector3, SVD,
};

/// Points farther than this many baselines are left out of the cheirality
/// vote: their depth sign is decided by noise. COLMAP's cheirality check cuts
/// at 1000 baselines; we take 100, where the triangulation angle is ~0.6
/// degrees, still well above what 1 px of noise moves a ray at f ~ 600-800.
const MAX_DEPTH_IN_BASELINES: f64 = 100.0;

/// `E = [t]x R` for a pose, unit Frobenius norm.
pub fn essential_from_pose(cam2_from_cam1: &Isometry3<f64>) -> Matrix3<f64> {
    let e = skew(&cam2_from_cam1.translation.vector) * cam2_from_cam1.rotation.to_rotation_matrix().matrix();
    let n = e.norm();
    if n > 0.0 {
        e / n
    } else {
        e
    }
}

/// `[R | t]` as a projection matrix on normalised coordinates.
pub fn projection(cam_from_world: &Isometry3<f64>) -> Matrix3x4<f64> {
    cam_from_world.to_homogeneous().fixed_view::<3, 4>(0, 0).into_owned()
}

/// The four poses `(U W V^T, +-u3)`, `(U W^T V^T, +-u3)`, unit translation.
pub fn decompose_essential(e: &Matrix3<f64>) -> Option<[Isometry3<f64>; 4]> {
    if !e.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = SVD::try_new(*e, true, true, f64::EPSILON, 200)?;
    let (mut u, mut v_t) = (svd.u?, svd.v_t?);
    if u.determinant() < 0.0 {
        u = -u;
    }
    if v_t.determinant() < 0.0 {
        v_t = -v_t;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = Rotation3::from_matrix_unchecked(u * w * v_t);
    let r2 = Rotation3::from_matrix_unchecked(u * w.transpose() * v_t);
    let t: Vector3<f64> = u.column(2).into_owned();
    let iso = |r: Rotation3<f64>, t: Vector3<f64>| {
        Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&r))
    };
    Some([iso(r1, t), iso(r1, -t), iso(r2, t), iso(r2, -t)])
}

/// Counts correspondences (of those `mask` selects) that triangulate in front
/// of both cameras within `MAX_DEPTH_IN_BASELINES`.
pub fn count_in_front(cam2_from_cam1: &Isometry3<f64>, corrs: &[Correspondence], mask: Option<&[bool]>) -> usize {
    let p1 = projection(&Isometry3::identity());
    let p2 = projection(cam2_from_cam1);
    let max_depth = MAX_DEPTH_IN_BASELINES * cam2_from_cam1.translation.vector.norm();
    corrs
        .iter()
        .enumerate()
        .filter(|(i, _)| mask.is_none_or(|m| m.get(*i).copied().unwrap_or(false)))
        .filter(|(_, c)| {
            triangulate_dlt(&[p1, p2], &[c.x1, c.x2]).is_some_and(|x| {
                let (d1, d2) = (depth(&p1, &x), depth(&p2, &x));
                d1 > 0.0 && d2 > 0.0 && d1 < max_depth && d2 < max_depth
            })
        })
        .count()
}

/// A relative pose and how many points it places in front of both cameras.
#[derive(Clone, Copy, Debug)]
pub struct RelativePose {
    pub cam2_from_cam1: Isometry3<f64>,
    pub num_in_front: usize,
}

/// The candidate of `E` that passes the cheirality test for most
/// correspondences (normalised coordinates). `None` if E cannot be
/// decomposed or no point lies in front of both cameras.
pub fn pose_from_essential(e: &Matrix3<f64>, corrs: &[Correspondence], mask: Option<&[bool]>) -> Option<RelativePose> {
    let candidates = decompose_essential(e)?;
    let best = candidates
        .iter()
        .map(|pose| RelativePose { cam2_from_cam1: *pose, num_in_front: count_in_front(pose, corrs, mask) })
        .max_by_key(|p| p.num_in_front)?;
    (best.num_in_front > 0).then_some(best)
}

/// Outcome of [`refine_relative_pose`].
#[derive(Clone, Copy, Debug)]
pub struct RelativePoseRefinement {
    pub cam2_from_cam1: Isometry3<f64>,
    /// Root-mean-square Sampson distance before and after, normalised units.
    pub initial_rms: f64,
    pub final_rms: f64,
}

/// Refines (R, t) to minimise the summed squared Sampson distance of the
/// selected correspondences (Levenberg-Marquardt; rotation as a left
/// so(3) increment, translation in the tangent plane of the unit sphere).
pub fn refine_relative_pose(
    cam2_from_cam1: &Isometry3<f64>,
    corrs: &[Correspondence],
    mask: Option<&[bool]>,
) -> RelativePoseRefinement {
    let selected: Vec<Correspondence> = corrs
        .iter()
        .enumerate()
        .filter(|(i, _)| mask.is_none_or(|m| m.get(*i).copied().unwrap_or(false)))
        .map(|(_, c)| *c)
        .collect();
    let r0 = cam2_from_cam1.rotation;
    let t0 = cam2_from_cam1.translation.vector.try_normalize(1e-300).unwrap_or_else(Vector3::x);
    let helper = if t0.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let b1 = t0.cross(&helper).normalize();
    let b2 = t0.cross(&b1);
    let pose_of = |p: &SVector<f64, 5>| -> Isometry3<f64> {
        let r = UnitQuaternion::from_scaled_axis(Vector3::new(p[0], p[1], p[2])) * r0;
        let t = (t0 + b1 * p[3] + b2 * p[4]).normalize();
        Isometry3::from_parts(Translation3::from(t), r)
    };
    let signed_sampson = |e: &Matrix3<f64>, c: &Correspondence| -> f64 {
        let s = sampson_error_sq(e, c);
        if s.is_finite() {
            let x1 = c.x1.push(1.0);
            let x2 = c.x2.push(1.0);
            s.sqrt() * x2.dot(&(e * x1)).signum()
        } else {
            0.0
        }
    };
    let rms = |pose: &Isometry3<f64>| -> f64 {
        let e = essential_from_pose(pose);
        let n = selected.len().max(1) as f64;
        (selected.iter().map(|c| sampson_error_sq(&e, c)).filter(|v| v.is_finite()).sum::<f64>() / n).sqrt()
    };
    let initial_rms = rms(cam2_from_cam1);
    if selected.len() < 5 {
        return RelativePoseRefinement { cam2_from_cam1: *cam2_from_cam1, initial_rms, final_rms: initial_rms };
    }
    let (params, _) = levenberg_marquardt::<5, 1>(SVector::zeros(), selected.len(), 30, |p, i| {
        Vector1::new(signed_sampson(&essential_from_pose(&pose_of(p)), &selected[i]))
    });
    let refined = pose_of(&params);
    let final_rms = rms(&refined);
    if final_rms <= initial_rms {
        RelativePoseRefinement { cam2_from_cam1: refined, initial_rms, final_rms }
    } else {
        RelativePoseRefinement { cam2_from_cam1: *cam2_from_cam1, initial_rms, final_rms: initial_rms }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimators::essential::EssentialFivePoint;
    use crate::estimators::test_scenes::{
        direction_error_deg, rotation_error_deg, two_view_scene, Structure, FOCAL_PX,
    };
    use crate::estimators::{ransac, RansacOptions};

    #[test]
    fn decomposition_contains_the_truth_and_cheirality_picks_it() {
        let scene = two_view_scene(41, 50, 0.0, 0.0, Structure::General);
        let e = essential_from_pose(&scene.cam2_from_cam1);
        let cands = decompose_essential(&e).unwrap();
        let truth = &scene.cam2_from_cam1;
        let t_true = truth.translation.vector.normalize();
        let matches = cands
            .iter()
            .filter(|c| {
                rotation_error_deg(&c.rotation, &truth.rotation) < 1e-6
                    && direction_error_deg(&c.translation.vector, &t_true) < 1e-6
            })
            .count();
        assert_eq!(matches, 1);
        let pose = pose_from_essential(&e, &scene.normalised(), None).unwrap();
        assert_eq!(pose.num_in_front, 50);
        assert!(rotation_error_deg(&pose.cam2_from_cam1.rotation, &truth.rotation) < 1e-6);
        assert!(direction_error_deg(&pose.cam2_from_cam1.translation.vector, &t_true) < 1e-6);
    }

    /// With 1 px noise at f = 800 (a 44 degree field of view, where a small
    /// rotation and a sideways translation nearly trade off) over 150-210
    /// inliers, refining from the *true* pose over 10 seeds lands 0.1-0.5 deg
    /// (rotation) and up to ~1 deg (direction) away: that is the noise floor.
    /// The bounds are ~2x it.
    const MAX_ROTATION_ERROR_DEG: f64 = 1.0;
    const MAX_DIRECTION_ERROR_DEG: f64 = 3.0;
    /// RANSAC's own pose, before refinement, is one hypothesis's: over 60
    /// such scenes (seeds 40-99, RANSAC seeds as here and others) the worst
    /// was 2.7 degrees of rotation with either 5-point solver. Refinement is
    /// what brings it to the noise floor.
    const MAX_RANSAC_ROTATION_ERROR_DEG: f64 = 3.0;
    const MAX_RANSAC_DIRECTION_ERROR_DEG: f64 = 6.0;

    #[test]
    fn robust_relative_pose_with_noise_and_outliers() {
        for (outliers, seed) in [(0.3, 51), (0.5, 52)] {
            let scene = two_view_scene(seed, 300, outliers, 1.0, Structure::General);
            let corrs = scene.normalised();
            let opts = RansacOptions { max_error: 2.0 / FOCAL_PX, ..Default::default() };
            let rep = ransac(&EssentialFivePoint, &corrs, &opts).unwrap();
            let pose = pose_from_essential(&rep.model, &corrs, Some(&rep.inlier_mask)).unwrap();
            let refined = refine_relative_pose(&pose.cam2_from_cam1, &corrs, Some(&rep.inlier_mask));
            assert!(refined.final_rms <= refined.initial_rms);
            let truth = &scene.cam2_from_cam1;
            let stages = [
                ("ransac", pose.cam2_from_cam1, MAX_RANSAC_ROTATION_ERROR_DEG, MAX_RANSAC_DIRECTION_ERROR_DEG),
                ("refined", refined.cam2_from_cam1, MAX_ROTATION_ERROR_DEG, MAX_DIRECTION_ERROR_DEG),
            ];
            for (stage, p, max_rot, max_dir) in stages {
                let rot = rotation_error_deg(&p.rotation, &truth.rotation);
                let dir = direction_error_deg(&p.translation.vector, &truth.translation.vector);
                assert!(rot < max_rot && dir < max_dir, "{outliers} {stage}: rot {rot} dir {dir}");
            }
            // Cheirality: nearly all inliers in front (the rest are far points).
            assert!(pose.num_in_front as f64 > 0.95 * rep.num_inliers as f64);
        }
    }

    #[test]
    fn degenerate_essentials_do_not_panic() {
        assert!(decompose_essential(&Matrix3::from_element(f64::NAN)).is_none());
        let zero = pose_from_essential(&Matrix3::zeros(), &[], None);
        assert!(zero.is_none());
        let r = refine_relative_pose(&Isometry3::identity(), &[], None);
        assert!(r.final_rms.is_finite());
    }
}
