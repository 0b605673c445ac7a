//! Absolute pose (PnP) of a calibrated camera from 2D-3D correspondences:
//! the linear 6-point DLT (Hartley & Zisserman 7.1) with both point sets
//! normalised, the rotation recovered as the nearest orthogonal matrix of
//! the left 3x3 block, inside the one RANSAC; then a Levenberg-Marquardt
//! refinement of the pose on the reprojection error.
//!
//! The DLT needs the 3D points not to lie on one plane; [`estimate_absolute_pose`]
//! therefore runs P3P (`super::p3p`) inside the RANSAC. Image points are normalised coordinates
//! `K^-1 [u v 1]^T`; residuals are in the same units (pixel threshold / focal).

pub use super::point_observation::{reprojection_residual, PointObservation};
use super::{
    hartley_normalisation, levenberg_marquardt, ransac, Estimator, HomogeneousSystem, RansacError, RansacOptions,
    RansacReport, Solutions,
};
use nalgebra::{
    Isometry3, Matrix3, Matrix3x4, Matrix4, Rotation3, SVector, Translation3, UnitQuaternion, Vector2, Vector3, SVD,
};

/// The 6-point DLT estimator; model: `cam_from_world`. Residual: squared
/// reprojection error in normalised units; infinite behind the camera.
#[derive(Clone, Copy, Debug, Default)]
pub struct PnpDlt;

impl Estimator for PnpDlt {
    type Sample = PointObservation;
    type Model = Isometry3<f64>;
    const MIN_SAMPLES: usize = 6;

    fn fit(&self, samples: &[PointObservation], out: &mut Solutions<Isometry3<f64>>) {
        if let Some(pose) = pnp_dlt(samples) {
            out.push(pose);
        }
    }

    fn residual_sq(&self, cam_from_world: &Isometry3<f64>, s: &PointObservation) -> f64 {
        reprojection_residual(cam_from_world, s).map_or(f64::INFINITY, |r| r.norm_squared())
    }
}

/// The similarity moving 3D points' centroid to the origin and their mean
/// distance to sqrt(3) (Hartley's normalisation in 3D).
fn normalisation_3d(samples: &[PointObservation]) -> Option<Matrix4<f64>> {
    let n = samples.len() as f64;
    let centroid = samples.iter().map(|s| s.point_world).sum::<Vector3<f64>>() / n;
    let mean = samples.iter().map(|s| (s.point_world - centroid).norm()).sum::<f64>() / n;
    if !(mean.is_finite() && mean > 1e-12 * (1.0 + centroid.norm())) {
        return None;
    }
    let s = 3f64.sqrt() / mean;
    let mut t = Matrix4::identity() * s;
    t[(3, 3)] = 1.0;
    t.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-centroid * s));
    Some(t)
}

/// `cam_from_world` from 6 or more non-coplanar correspondences.
pub fn pnp_dlt(samples: &[PointObservation]) -> Option<Isometry3<f64>> {
    if samples.len() < PnpDlt::MIN_SAMPLES {
        return None;
    }
    let t3 = normalisation_3d(samples)?;
    let t2 = hartley_normalisation(samples.iter().map(|s| s.point_image))?;
    let mut system = HomogeneousSystem::<12>::new();
    for s in samples {
        let x = t3 * s.point_world.push(1.0);
        let u = t2 * s.point_image.push(1.0);
        let (a, b) = (u.x / u.z, u.y / u.z);
        system.push([x[0], x[1], x[2], x[3], 0.0, 0.0, 0.0, 0.0, -a * x[0], -a * x[1], -a * x[2], -a * x[3]]);
        system.push([0.0, 0.0, 0.0, 0.0, x[0], x[1], x[2], x[3], -b * x[0], -b * x[1], -b * x[2], -b * x[3]]);
    }
    let [v] = system.null_space::<1>()?;
    let p_normalised = Matrix3x4::from_row_slice(v.as_slice());
    let mut p = t2.try_inverse()? * p_normalised * t3;
    let mut m: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
    if m.determinant() < 0.0 {
        p = -p;
        m = -m;
    }
    let svd = SVD::try_new(m, true, true, f64::EPSILON, 200)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let scale = svd.singular_values.mean();
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    let r = u * v_t;
    if r.determinant() <= 0.0 {
        return None;
    }
    let t: Vector3<f64> = p.column(3) / scale;
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Some(Isometry3::from_parts(Translation3::from(t), rotation))
}

/// Outcome of [`refine_pnp`]: RMS reprojection error before and after, normalised units.
#[derive(Clone, Copy, Debug)]
pub struct PnpRefinement {
    pub cam_from_world: Isometry3<f64>,
    pub initial_rms: f64,
    pub final_rms: f64,
}

/// Levenberg-Marquardt on the squared reprojection error of the selected
/// observations (rotation as a left so(3) increment, translation additive).
pub fn refine_pnp(
    cam_from_world: &Isometry3<f64>,
    samples: &[PointObservation],
    mask: Option<&[bool]>,
) -> PnpRefinement {
    let selected: Vec<PointObservation> = samples
        .iter()
        .enumerate()
        .filter(|(i, _)| mask.is_none_or(|m| m.get(*i).copied().unwrap_or(false)))
        .map(|(_, s)| *s)
        .collect();
    let rms = |pose: &Isometry3<f64>| -> f64 {
        let n = selected.len().max(1) as f64;
        (selected.iter().map(|s| reprojection_residual(pose, s).map_or(0.0, |r| r.norm_squared())).sum::<f64>() / n)
            .sqrt()
    };
    let initial_rms = rms(cam_from_world);
    let unchanged = PnpRefinement { cam_from_world: *cam_from_world, initial_rms, final_rms: initial_rms };
    if selected.len() < 3 {
        return unchanged;
    }
    let (r0, t0) = (cam_from_world.rotation, cam_from_world.translation.vector);
    let pose_of = |p: &SVector<f64, 6>| {
        Isometry3::from_parts(
            Translation3::from(t0 + Vector3::new(p[3], p[4], p[5])),
            UnitQuaternion::from_scaled_axis(Vector3::new(p[0], p[1], p[2])) * r0,
        )
    };
    /// A point that falls behind the camera during a trial step gets this
    /// residual (normalised units, ~ a full image width) so LM rejects the step.
    const BEHIND_RESIDUAL: f64 = 1.0;
    let (params, _) = levenberg_marquardt::<6, 2>(SVector::zeros(), selected.len(), 30, |p, i| {
        reprojection_residual(&pose_of(p), &selected[i]).unwrap_or(Vector2::new(BEHIND_RESIDUAL, BEHIND_RESIDUAL))
    });
    let refined = pose_of(&params);
    let final_rms = rms(&refined);
    let all_in_front = selected.iter().all(|s| reprojection_residual(&refined, s).is_some());
    if final_rms <= initial_rms && all_in_front {
        PnpRefinement { cam_from_world: refined, initial_rms, final_rms }
    } else {
        unchanged
    }
}

/// Options of [`estimate_absolute_pose`].
#[derive(Clone, Debug, PartialEq)]
pub struct AbsolutePoseOptions {
    /// RANSAC settings; `max_error` is the reprojection threshold in
    /// normalised units (pixels / focal length).
    pub ransac: RansacOptions,
    /// Rounds of "refine on the inliers, re-collect inliers at the
    /// threshold" after RANSAC; stops early once the inlier set is stable.
    pub refinement_rounds: usize,
}

impl Default for AbsolutePoseOptions {
    fn default() -> Self {
        // 12 px at f = 1000 would be COLMAP's abs_pose_max_error; a mapper
        // sets its own. 4 px / 1000 as a neutral default.
        Self { ransac: RansacOptions { max_error: 4e-3, ..Default::default() }, refinement_rounds: 5 }
    }
}

/// What [`estimate_absolute_pose`] found.
#[derive(Clone, Debug)]
pub struct AbsolutePoseReport {
    /// The RANSAC result (P3P, with its local optimisation), before the refinement rounds.
    pub linear: RansacReport<Isometry3<f64>>,
    /// The refined pose and its inliers at the same threshold.
    pub cam_from_world: Isometry3<f64>,
    pub inlier_mask: Vec<bool>,
    pub num_inliers: usize,
    /// RMS reprojection error over `inlier_mask`, normalised units.
    pub rms: f64,
}

/// Robust absolute pose: P3P inside LO-RANSAC, then alternating nonlinear
/// refinement and inlier re-collection.
pub fn estimate_absolute_pose(
    samples: &[PointObservation],
    options: &AbsolutePoseOptions,
) -> Result<AbsolutePoseReport, RansacError> {
    // P3P (3 samples, planar scenes fine) as the minimal solver; the DLT stays for callers that want it.
    let linear = ransac(&super::p3p::P3p, samples, &options.ransac)?;
    let t2 = options.ransac.max_error * options.ransac.max_error;
    let mut pose = linear.model;
    let mut mask = linear.inlier_mask.clone();
    let mut rms = refine_pnp(&pose, samples, Some(&mask)).initial_rms;
    for _ in 0..options.refinement_rounds {
        let refined = refine_pnp(&pose, samples, Some(&mask));
        let new_mask: Vec<bool> = samples.iter().map(|s| PnpDlt.residual_sq(&refined.cam_from_world, s) < t2).collect();
        if new_mask.iter().filter(|m| **m).count() < PnpDlt::MIN_SAMPLES {
            break;
        }
        pose = refined.cam_from_world;
        let stable = new_mask == mask;
        mask = new_mask;
        rms = refine_pnp(&pose, samples, Some(&mask)).initial_rms;
        if stable {
            break;
        }
    }
    let num_inliers = mask.iter().filter(|m| **m).count();
    Ok(AbsolutePoseReport { linear, cam_from_world: pose, inlier_mask: mask, num_inliers, rms })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimators::test_scenes::{gaussian, random_unit, rotation_error_deg, FOCAL_PX};
    use crate::estimators::{ransac, RansacOptions, SplitMix64};
    use nalgebra::Point3;

    struct Scene {
        cam_from_world: Isometry3<f64>,
        samples: Vec<PointObservation>,
        is_inlier: Vec<bool>,
    }

    /// Points in a 4x3x4 box in front of a camera at distance ~6; `noise_px`
    /// Gaussian noise; outliers get a random image point within the image.
    fn scene(seed: u64, n: usize, outlier_ratio: f64, noise_px: f64) -> Scene {
        let mut rng = SplitMix64::new(seed);
        let rotation = UnitQuaternion::from_scaled_axis(random_unit(&mut rng) * 0.3);
        let cam_from_world = Isometry3::from_parts(Translation3::new(0.3, -0.2, 6.0), rotation);
        let mut samples = Vec::new();
        let mut is_inlier = Vec::new();
        while samples.len() < n {
            let x = Vector3::new(4.0 * rng.unit_f64() - 2.0, 3.0 * rng.unit_f64() - 1.5, 4.0 * rng.unit_f64() - 2.0);
            let c = cam_from_world * Point3::from(x);
            let img = Vector2::new(c.x / c.z, c.y / c.z);
            // Inside a 640x480 image at f = 800.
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
        Scene { cam_from_world, samples, is_inlier }
    }

    #[test]
    fn dlt_is_exact_on_clean_data() {
        let s = scene(61, 6, 0.0, 0.0);
        let pose = pnp_dlt(&s.samples).unwrap();
        assert!(rotation_error_deg(&pose.rotation, &s.cam_from_world.rotation) < 1e-7);
        assert!((pose.translation.vector - s.cam_from_world.translation.vector).norm() < 1e-7);
    }

    /// 1 px noise, ~200 inliers spread over a 4-unit box at 6 units: refined
    /// poses land within ~0.05 deg / 0.01 units over seeds; bounds are ~4x.
    const MAX_ROTATION_ERROR_DEG: f64 = 0.2;
    const MAX_CENTER_ERROR: f64 = 0.05;

    #[test]
    fn ransac_pnp_with_noise_and_outliers_then_refinement() {
        for (outliers, seed) in [(0.3, 62), (0.5, 63)] {
            let s = scene(seed, 400, outliers, 1.0);
            let opts = RansacOptions { max_error: 3.0 / FOCAL_PX, ..Default::default() };
            let rep = ransac(&PnpDlt, &s.samples, &opts).unwrap();
            let tp = rep.inlier_mask.iter().zip(&s.is_inlier).filter(|(a, b)| **a && **b).count() as f64;
            let truth = s.is_inlier.iter().filter(|b| **b).count() as f64;
            assert!(
                tp / truth > 0.95 && tp / rep.num_inliers as f64 > 0.95,
                "{outliers}: {tp} of {truth}, {} found",
                rep.num_inliers
            );
            let refined = refine_pnp(&rep.model, &s.samples, Some(&rep.inlier_mask));
            assert!(refined.final_rms <= refined.initial_rms);
            let full =
                estimate_absolute_pose(&s.samples, &AbsolutePoseOptions { ransac: opts.clone(), refinement_rounds: 5 })
                    .unwrap();
            assert!(full.num_inliers >= rep.num_inliers.saturating_sub(2) && full.rms * FOCAL_PX < 1.45);
            // RMS of 2D Gaussian noise with sd 1 px per axis is sqrt(2) px; the 3 px cut trims the tail.
            assert!(refined.final_rms * FOCAL_PX < 1.45, "{}", refined.final_rms * FOCAL_PX);
            let p = refined.cam_from_world;
            let rot = rotation_error_deg(&p.rotation, &s.cam_from_world.rotation);
            let center = (p.inverse().translation.vector - s.cam_from_world.inverse().translation.vector).norm();
            assert!(rot < MAX_ROTATION_ERROR_DEG && center < MAX_CENTER_ERROR, "{outliers}: rot {rot} centre {center}");
        }
    }

    #[test]
    fn degenerate_inputs_are_reported() {
        let s = scene(64, 10, 0.0, 0.0);
        assert!(pnp_dlt(&s.samples[..5]).is_none());
        assert!(pnp_dlt(&[s.samples[0]; 8]).is_none());
        let err = ransac(&PnpDlt, &s.samples[..5], &RansacOptions::default()).unwrap_err();
        assert!(matches!(err, crate::estimators::RansacError::TooFewSamples { needed: 6, got: 5 }));
        let mut nan = s.samples.clone();
        nan[2].point_world.x = f64::NAN;
        assert!(pnp_dlt(&nan).is_none());
    }
}
