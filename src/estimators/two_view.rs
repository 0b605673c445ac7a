//! Geometric verification of an image pair, deciding between E, F and H the
//! way COLMAP's `EstimateCalibratedTwoViewGeometry` does: robustly fit all
//! three, then compare inlier counts. If E explains (nearly) as many matches
//! as F, the calibration is right and the pair is `Calibrated`; if H explains
//! most of them too, the pair is planar or a pure rotation, which fixes no
//! usable 3D structure, so it is flagged and must not start a
//! reconstruction. With intrinsics we split that case: a rotation-only model
//! (fit to the bearing vectors) explaining the inliers means `PureRotation`,
//! otherwise `Planar`.
//!
//! Input points are in pixels; thresholds are in pixels (E's is divided by
//! the mean focal length).

use super::essential::EssentialFivePoint;
use super::fundamental::FundamentalEightPoint;
use super::homography::HomographyFourPoint;
use super::relative_pose::{pose_from_essential, projection, refine_relative_pose};
use super::{ransac, Correspondence, Estimator, RansacError, RansacOptions};
use crate::geometry::triangulation::{depth, triangulate_dlt, triangulation_angle};
use nalgebra::{Isometry3, Matrix3, Vector2, Vector3, SVD};

/// COLMAP's `min_inlier_ratio` for two-view geometry: the fewest inliers,
/// as a share of the matches, that RANSAC's iteration budget is sized for.
pub const MIN_INLIER_RATIO: f64 = 0.25;

/// What a verified pair is good for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TwoViewConfiguration {
    /// Too few consistent matches for any model.
    Degenerate,
    /// E fits: a relative pose with real parallax. Can start a reconstruction.
    Calibrated,
    /// F fits but E does not (unknown or wrong intrinsics).
    Uncalibrated,
    /// A homography explains the matches and there is translation: a planar scene.
    Planar,
    /// A homography explains the matches and a rotation alone does too: no baseline.
    PureRotation,
    /// H dominates but without intrinsics we cannot tell planar from rotation.
    PlanarOrPureRotation,
}

/// Options of [`estimate_two_view_geometry`]; defaults are COLMAP's.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoViewOptions {
    /// Fewer inliers than this for every model: `Degenerate`.
    pub min_num_inliers: usize,
    /// `inliers(E) / inliers(F)` above this means the calibration holds.
    pub min_e_f_inlier_ratio: f64,
    /// `inliers(H) / inliers(E or F)` above this means planar or pure rotation.
    pub max_h_inlier_ratio: f64,
    /// A calibrated pair whose median triangulation angle is below this has
    /// too little parallax to start from.
    pub min_triangulation_angle_deg: f64,
    /// Inlier threshold for all three models, pixels.
    pub max_error_px: f64,
    /// Confidence, iterations and seed for the three RANSAC runs (its
    /// `max_error` is replaced by `max_error_px` in each model's units).
    pub ransac: RansacOptions,
}

impl Default for TwoViewOptions {
    fn default() -> Self {
        Self {
            min_num_inliers: 15,
            min_e_f_inlier_ratio: 0.95,
            max_h_inlier_ratio: 0.8,
            min_triangulation_angle_deg: 1.0,
            max_error_px: 4.0,
            ransac: RansacOptions::default(),
        }
    }
}

impl TwoViewOptions {
    pub fn check(&self) -> Result<(), RansacError> {
        let ratios_ok =
            (0.0..=1.0).contains(&self.min_e_f_inlier_ratio) && (0.0..=1.0).contains(&self.max_h_inlier_ratio);
        if !ratios_ok || !(self.min_triangulation_angle_deg >= 0.0) {
            return Err(RansacError::InvalidOptions(
                "two-view: inlier ratios must lie in [0, 1] and the triangulation angle must be >= 0".into(),
            ));
        }
        RansacOptions { max_error: self.max_error_px, ..self.ransac.clone() }.check()
    }
}

/// The verified geometry of a pair.
#[derive(Clone, Debug)]
pub struct TwoViewGeometry {
    pub configuration: TwoViewConfiguration,
    pub essential: Option<Matrix3<f64>>,
    pub fundamental: Option<Matrix3<f64>>,
    pub homography: Option<Matrix3<f64>>,
    pub num_inliers_e: usize,
    pub num_inliers_f: usize,
    pub num_inliers_h: usize,
    /// Inliers of the model the configuration rests on.
    pub inlier_mask: Vec<bool>,
    /// Refined relative pose (unit translation) when E was estimated.
    pub cam2_from_cam1: Option<Isometry3<f64>>,
    /// Median over E's inliers in front of both cameras.
    pub median_triangulation_angle_deg: Option<f64>,
}

impl TwoViewGeometry {
    fn degenerate(n: usize) -> Self {
        Self {
            configuration: TwoViewConfiguration::Degenerate,
            essential: None,
            fundamental: None,
            homography: None,
            num_inliers_e: 0,
            num_inliers_f: 0,
            num_inliers_h: 0,
            inlier_mask: vec![false; n],
            cam2_from_cam1: None,
            median_triangulation_angle_deg: None,
        }
    }

    /// Whether the pair may start a reconstruction: calibrated, with a pose
    /// and enough parallax.
    pub fn can_initialise(&self, options: &TwoViewOptions) -> bool {
        self.configuration == TwoViewConfiguration::Calibrated
            && self.cam2_from_cam1.is_some()
            && self.median_triangulation_angle_deg.is_some_and(|a| a >= options.min_triangulation_angle_deg)
    }
}

fn to_normalised(k_inv: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    let q = k_inv * Vector3::new(p.x, p.y, 1.0);
    Vector2::new(q.x / q.z, q.y / q.z)
}

/// Estimates E (when intrinsics are given), F and H for pixel matches
/// `points1[i] <-> points2[i]` and classifies the pair. Degenerate data
/// (too few, identical or non-finite points) comes back as
/// `TwoViewConfiguration::Degenerate`; only bad options or mismatched
/// lengths are errors.
pub fn estimate_two_view_geometry(
    points1: &[Vector2<f64>],
    points2: &[Vector2<f64>],
    intrinsics: Option<(&Matrix3<f64>, &Matrix3<f64>)>,
    options: &TwoViewOptions,
) -> Result<TwoViewGeometry, RansacError> {
    options.check()?;
    if points1.len() != points2.len() {
        return Err(RansacError::InvalidOptions(format!(
            "two-view: {} points in image 1 but {} in image 2; pass one point per match in each",
            points1.len(),
            points2.len()
        )));
    }
    let n = points1.len();
    // Non-finite points are dropped up front (they would poison every
    // normalisation) and simply count as outliers.
    let finite: Vec<usize> =
        (0..n).filter(|&i| points1[i].iter().chain(points2[i].iter()).all(|v| v.is_finite())).collect();
    let pixels: Vec<Correspondence> = finite.iter().map(|&i| Correspondence::new(points1[i], points2[i])).collect();
    let expand = |mask: &[bool]| -> Vec<bool> {
        let mut full = vec![false; n];
        for (k, &i) in finite.iter().enumerate() {
            full[i] = mask[k];
        }
        full
    };
    // Fewer matches than the inlier minimum can only come out degenerate.
    if pixels.len() < options.min_num_inliers {
        return Ok(TwoViewGeometry::degenerate(n));
    }
    // Each model only matters with at least `min_num_inliers` inliers, and
    // COLMAP assumes at least a quarter of the matches are inliers
    // (`min_inlier_ratio`): so stop once a sample of that many inliers would
    // have been drawn at the confidence. Pairs that do not overlap (most of
    // an exhaustive list) then cost hundreds of hypotheses, not 10,000.
    let min_ratio = (options.min_num_inliers as f64 / pixels.len() as f64).max(MIN_INLIER_RATIO);
    let capped = |sample_size: usize, max_error: f64| RansacOptions {
        max_error,
        max_iterations: super::required_iterations(
            min_ratio,
            sample_size,
            options.ransac.confidence,
            options.ransac.max_iterations,
        )
        .max(options.ransac.min_iterations),
        ..options.ransac.clone()
    };
    let px_opts = capped(FundamentalEightPoint::MIN_SAMPLES, options.max_error_px);
    let run_or_none = |r: Result<_, RansacError>| match r {
        Ok(rep) => Ok(Some(rep)),
        Err(RansacError::InvalidOptions(d)) => Err(RansacError::InvalidOptions(d)),
        Err(_) => Ok(None),
    };
    let f_rep = run_or_none(ransac(&FundamentalEightPoint, &pixels, &px_opts))?;
    let calibrated = match intrinsics {
        Some((k1, k2)) => {
            let (Some(k1_inv), Some(k2_inv)) = (k1.try_inverse(), k2.try_inverse()) else {
                return Err(RansacError::InvalidOptions("two-view: a calibration matrix is singular".into()));
            };
            let focal = (k1[(0, 0)].abs() + k1[(1, 1)].abs() + k2[(0, 0)].abs() + k2[(1, 1)].abs()) / 4.0;
            let normalised: Vec<Correspondence> = pixels
                .iter()
                .map(|c| Correspondence::new(to_normalised(&k1_inv, &c.x1), to_normalised(&k2_inv, &c.x2)))
                .collect();
            let e_opts = capped(EssentialFivePoint::MIN_SAMPLES, options.max_error_px / focal);
            let e_rep = run_or_none(ransac(&EssentialFivePoint, &normalised, &e_opts))?;
            Some((normalised, focal, e_rep))
        }
        None => None,
    };

    let count = |r: &Option<super::RansacReport<Matrix3<f64>>>| r.as_ref().map_or(0, |r| r.num_inliers);
    // H only ever qualifies E or F, so with neither at the minimum the pair
    // is degenerate whatever H finds.
    let e_count = calibrated.as_ref().map_or(0, |c| count(&c.2));
    if e_count < options.min_num_inliers && count(&f_rep) < options.min_num_inliers {
        return Ok(TwoViewGeometry::degenerate(n));
    }
    let h_opts = capped(HomographyFourPoint::MIN_SAMPLES, options.max_error_px);
    let h_rep = run_or_none(ransac(&HomographyFourPoint, &pixels, &h_opts))?;
    let mut geometry = TwoViewGeometry::degenerate(n);
    geometry.num_inliers_f = count(&f_rep);
    geometry.num_inliers_h = count(&h_rep);
    geometry.fundamental = f_rep.as_ref().map(|r| r.model);
    geometry.homography = h_rep.as_ref().map(|r| r.model);
    let e_rep = calibrated.as_ref().and_then(|c| c.2.as_ref());
    geometry.num_inliers_e = e_rep.map_or(0, |r| r.num_inliers);
    geometry.essential = e_rep.map(|r| r.model);
    let (ne, nf, nh) = (geometry.num_inliers_e, geometry.num_inliers_f, geometry.num_inliers_h);
    let ratio = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
    let min = options.min_num_inliers;

    use TwoViewConfiguration::*;
    let (config, mask): (TwoViewConfiguration, &[bool]) = if let (Some(e), true) =
        (e_rep, ne >= min && ratio(ne, nf) > options.min_e_f_inlier_ratio)
    {
        if ratio(nh, ne) > options.max_h_inlier_ratio {
            let h = h_rep.as_ref().map(|r| &r.inlier_mask[..]).unwrap_or(&e.inlier_mask);
            (PlanarOrPureRotation, if nh > ne { h } else { &e.inlier_mask })
        } else {
            (Calibrated, &e.inlier_mask)
        }
    } else if let (Some(f), true) = (f_rep.as_ref(), nf >= min) {
        (if ratio(nh, nf) > options.max_h_inlier_ratio { PlanarOrPureRotation } else { Uncalibrated }, &f.inlier_mask)
    } else {
        return Ok(geometry);
    };
    geometry.configuration = config;
    geometry.inlier_mask = expand(mask);

    let Some((normalised, focal, Some(e))) = calibrated.as_ref() else {
        return Ok(geometry);
    };
    if config == PlanarOrPureRotation {
        let mask_h = h_rep.as_ref().map_or(&e.inlier_mask, |r| &r.inlier_mask);
        geometry.configuration =
            if rotation_explains(normalised, mask_h, options.max_error_px / focal) { PureRotation } else { Planar };
    }
    // A pose only where E is the model that holds (not for pure rotation,
    // where E is arbitrary, nor when F fits better than E).
    if !matches!(geometry.configuration, Calibrated | Planar) {
        return Ok(geometry);
    }
    if let Some(pose) = pose_from_essential(&e.model, normalised, Some(&e.inlier_mask)) {
        let refined = refine_relative_pose(&pose.cam2_from_cam1, normalised, Some(&e.inlier_mask));
        geometry.cam2_from_cam1 = Some(refined.cam2_from_cam1);
        geometry.median_triangulation_angle_deg =
            median_triangulation_angle_deg(&refined.cam2_from_cam1, normalised, &e.inlier_mask);
    }
    Ok(geometry)
}

/// Fits a rotation to the selected matches' bearing vectors (Kabsch) and
/// says whether it explains them: median angular residual below `max_angle`
/// (radians, ~ pixel threshold / focal).
fn rotation_explains(normalised: &[Correspondence], mask: &[bool], max_angle: f64) -> bool {
    let bearings = || {
        normalised
            .iter()
            .zip(mask)
            .filter(|(_, m)| **m)
            .map(|(c, _)| (c.x1.push(1.0).normalize(), c.x2.push(1.0).normalize()))
    };
    let mut cross = Matrix3::zeros();
    for (b1, b2) in bearings() {
        cross += b2 * b1.transpose();
    }
    let Some(svd) = SVD::try_new(cross, true, true, f64::EPSILON, 200) else {
        return false;
    };
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return false;
    };
    let d = (u * v_t).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    let mut residuals: Vec<f64> = bearings().map(|(b1, b2)| (r * b1).angle(&b2)).collect();
    if residuals.is_empty() {
        return false;
    }
    let mid = residuals.len() / 2;
    let (_, median, _) = residuals.select_nth_unstable_by(mid, f64::total_cmp);
    *median < max_angle
}

/// Median triangulation angle over the selected matches that land in front
/// of both cameras, degrees.
pub fn median_triangulation_angle_deg(
    cam2_from_cam1: &Isometry3<f64>,
    normalised: &[Correspondence],
    mask: &[bool],
) -> Option<f64> {
    let p1 = projection(&Isometry3::identity());
    let p2 = projection(cam2_from_cam1);
    let c1 = Vector3::zeros();
    let c2 = cam2_from_cam1.inverse().translation.vector;
    let mut angles: Vec<f64> = normalised
        .iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .filter_map(|(c, _)| triangulate_dlt(&[p1, p2], &[c.x1, c.x2]))
        .filter(|x| depth(&p1, x) > 0.0 && depth(&p2, x) > 0.0)
        .map(|x| triangulation_angle(&c1, &c2, &x).to_degrees())
        .collect();
    if angles.is_empty() {
        return None;
    }
    let mid = angles.len() / 2;
    let (_, median, _) = angles.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*median)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimators::test_scenes::{direction_error_deg, rotation_error_deg, two_view_scene, Structure};

    fn verify(scene: &crate::estimators::test_scenes::TwoViewScene, calibrated: bool) -> TwoViewGeometry {
        let k = scene.k;
        let intr = calibrated.then_some((&k, &k));
        estimate_two_view_geometry(&scene.px1, &scene.px2, intr, &TwoViewOptions::default()).unwrap()
    }

    /// Same noise floor as in relative_pose's tests (1 px at f = 800, 44 deg
    /// field of view), at COLMAP's 4 px threshold.
    const MAX_ROTATION_ERROR_DEG: f64 = 1.0;
    const MAX_DIRECTION_ERROR_DEG: f64 = 3.0;
    /// At half outliers ~5 % of the kept matches are outliers within 4 px,
    /// and the least-squares refinement follows them: over 62 such scenes
    /// (seeds 71, 72, 100-159) the direction's median was 0.8 deg, its 90th
    /// percentile 2.0 deg and its worst 4.7 deg (seed 72), rotation worst 1.3.
    const MAX_DIRECTION_ERROR_HALF_OUTLIERS_DEG: f64 = 6.0;
    const MAX_ROTATION_ERROR_HALF_OUTLIERS_DEG: f64 = 2.0;

    #[test]
    fn general_scene_is_calibrated_and_can_initialise() {
        let opts = TwoViewOptions::default();
        for (outliers, seed) in [(0.3, 71), (0.5, 72)] {
            let scene = two_view_scene(seed, 300, outliers, 1.0, Structure::General);
            let g = verify(&scene, true);
            assert_eq!(
                g.configuration,
                TwoViewConfiguration::Calibrated,
                "{outliers}: e {} f {} h {}",
                g.num_inliers_e,
                g.num_inliers_f,
                g.num_inliers_h
            );
            assert!(g.can_initialise(&opts));
            let (recall, precision) = scene.recall_precision(&g.inlier_mask);
            // 4 px on 1 px noise keeps ~all true inliers; outliers land within
            // 4 px of their epipolar line ~5 % of the time.
            assert!(recall > 0.97 && precision > 0.9, "{outliers}: recall {recall} precision {precision}");
            let pose = g.cam2_from_cam1.unwrap();
            let rot = rotation_error_deg(&pose.rotation, &scene.cam2_from_cam1.rotation);
            let dir = direction_error_deg(&pose.translation.vector, &scene.cam2_from_cam1.translation.vector);
            let (max_rot, max_dir) = if outliers < 0.5 {
                (MAX_ROTATION_ERROR_DEG, MAX_DIRECTION_ERROR_DEG)
            } else {
                (MAX_ROTATION_ERROR_HALF_OUTLIERS_DEG, MAX_DIRECTION_ERROR_HALF_OUTLIERS_DEG)
            };
            assert!(rot < max_rot && dir < max_dir, "{outliers}: rot {rot} dir {dir}");
            // Baseline ~1 at depths 4..8: angles 7..14 deg.
            let angle = g.median_triangulation_angle_deg.unwrap();
            assert!((5.0..16.0).contains(&angle), "{angle}");
            // Without K the same pair is uncalibrated.
            assert_eq!(verify(&scene, false).configuration, TwoViewConfiguration::Uncalibrated);
        }
    }

    #[test]
    fn planar_scene_is_flagged_and_cannot_initialise() {
        let scene = two_view_scene(73, 300, 0.3, 1.0, Structure::Planar);
        let g = verify(&scene, true);
        assert_eq!(
            g.configuration,
            TwoViewConfiguration::Planar,
            "e {} f {} h {}",
            g.num_inliers_e,
            g.num_inliers_f,
            g.num_inliers_h
        );
        assert!(!g.can_initialise(&TwoViewOptions::default()));
        assert_eq!(verify(&scene, false).configuration, TwoViewConfiguration::PlanarOrPureRotation);
    }

    #[test]
    fn pure_rotation_is_flagged_and_cannot_initialise() {
        let scene = two_view_scene(74, 300, 0.5, 1.0, Structure::PureRotation);
        let g = verify(&scene, true);
        assert_eq!(
            g.configuration,
            TwoViewConfiguration::PureRotation,
            "e {} f {} h {}",
            g.num_inliers_e,
            g.num_inliers_f,
            g.num_inliers_h
        );
        assert!(!g.can_initialise(&TwoViewOptions::default()));
        assert!(g.cam2_from_cam1.is_none());
    }

    #[test]
    fn too_few_duplicated_and_nan_points_are_degenerate() {
        let scene = two_view_scene(75, 300, 0.0, 1.0, Structure::General);
        let k = scene.k;
        let opts = TwoViewOptions::default();
        let run =
            |a: &[Vector2<f64>], b: &[Vector2<f64>]| estimate_two_view_geometry(a, b, Some((&k, &k)), &opts).unwrap();
        for n in [0, 3, 7, 12] {
            let g = run(&scene.px1[..n], &scene.px2[..n]);
            assert_eq!(g.configuration, TwoViewConfiguration::Degenerate, "{n} points");
            assert_eq!(g.inlier_mask.len(), n);
        }
        let dup1 = vec![scene.px1[0]; 50];
        let dup2 = vec![scene.px2[0]; 50];
        let g = run(&dup1, &dup2);
        assert_eq!(g.configuration, TwoViewConfiguration::Degenerate);
        // Half the points NaN: the rest still verify, the NaN ones are outliers.
        let mut p1 = scene.px1.clone();
        for p in p1.iter_mut().step_by(2) {
            p.x = f64::NAN;
        }
        let g = run(&p1, &scene.px2);
        assert_eq!(g.configuration, TwoViewConfiguration::Calibrated);
        assert!(g.inlier_mask.iter().step_by(2).all(|m| !m));
        assert!(g.cam2_from_cam1.unwrap().translation.vector.iter().all(|v| v.is_finite()));
        assert!(estimate_two_view_geometry(&scene.px1[..5], &scene.px2[..4], None, &opts).is_err());
    }
}
