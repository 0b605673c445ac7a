//! Self-calibration of a guessed focal length. A photo without EXIF gets a
//! focal prior from its size (`io::exif`), and a telephoto, a crop or a scan
//! can be several times off it; with a wrong focal the essential matrices,
//! the initial pair's pose and PnP all go wrong before bundle adjustment
//! could refine it. So before mapping, each camera whose focal is a prior
//! gets one from its verified pairs' fundamental matrices: at the true focal
//! `E = K^T F K` has two equal singular values (Mendonca and Cipolla), so a
//! sweep over focal lengths scores each by how unequal they are. Pairs whose
//! optical axes (nearly) meet do not constrain it (their cost is flat, the
//! known degeneracy of two-view self-calibration) and are left out by a
//! sharpness test; the camera takes the estimate only when enough pairs agree
//! on it. Its pairs are then verified again with the new focal, so the
//! essential matrices and relative poses the mapper starts from are right,
//! and global BA refines the focal from there on (it stays a prior).

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector2};

use super::mapper::MapperImage;
use super::matching::{verify_matches, VerifiedPair};
use crate::error::{Error, Result};
use crate::estimators::fundamental::fundamental_eight_point;
use crate::estimators::two_view::TwoViewOptions;
use crate::estimators::Correspondence;
use crate::geometry::reconstruction::CameraId;
use crate::geometry::Camera;

/// Options of [`self_calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct SelfCalibrationOptions {
    pub enabled: bool,
    /// The sweep covers the prior times [1 / range, range].
    pub range: f64,
    /// Pairs (most inliers first) a camera's estimate is drawn from.
    pub max_pairs: usize,
    /// Pairs with fewer fundamental-matrix inliers are not used.
    pub min_pair_inliers: usize,
    /// Pairs that must give a sharp estimate, and agree, for it to be taken.
    pub min_agreeing_pairs: usize,
    /// Pairs agree when within this relative distance of their median.
    pub agreement_tolerance: f64,
    /// ... and at least this fraction of the sharp ones must.
    pub min_agreeing_fraction: f64,
    /// The estimate replaces the prior only when it differs by more than
    /// this fraction (closer, bundle adjustment takes it from the prior).
    pub min_relative_change: f64,
}

impl Default for SelfCalibrationOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            range: 10.0,
            max_pairs: 40,
            min_pair_inliers: 50,
            min_agreeing_pairs: 3,
            agreement_tolerance: 0.05,
            min_agreeing_fraction: 0.5,
            min_relative_change: 0.1,
        }
    }
}

/// What self-calibration did for one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct FocalEstimate {
    pub prior_px: f64,
    /// The focal the camera went into mapping with.
    pub focal_px: f64,
    /// Pairs that gave a sharp estimate / pairs tried.
    pub sharp_pairs: usize,
    pub pairs_tried: usize,
    pub adopted: bool,
    pub reason: String,
}

/// Log-spaced candidates in the sweep.
const SWEEP_STEPS: usize = 161;
/// A pair's estimate is sharp when the cost this factor away on either
/// side is at least `SHARP_RATIO` times the minimum plus `SHARP_FLOOR`.
const SHARP_FACTOR: f64 = 1.5;
const SHARP_RATIO: f64 = 3.0;
const SHARP_FLOOR: f64 = 0.02;
/// Golden-section steps refining a sweep minimum (each shrinks the bracket by 0.618).
const GOLDEN_STEPS: usize = 40;

/// How unequal the two largest singular values of `K^T F K` are, in [0, 1]
/// (0 at a focal that makes it an essential matrix).
pub fn essential_cost(fundamental: &Matrix3<f64>, focal: f64, principal_point: &Vector2<f64>) -> f64 {
    let k = Matrix3::new(focal, 0.0, principal_point.x, 0.0, focal, principal_point.y, 0.0, 0.0, 1.0);
    let e = k.transpose() * fundamental * k;
    let mut s: Vec<f64> = e.singular_values().iter().copied().collect();
    s.sort_by(|a, b| b.total_cmp(a));
    if !(s[0] > 0.0) || !s[0].is_finite() {
        return 1.0;
    }
    (s[0] - s[1]) / (s[0] + s[1])
}

/// The focal a fundamental matrix (pixel coordinates, one camera in both
/// views) asks for, when it asks sharply: sweep, then golden section.
pub fn focal_from_fundamental(
    fundamental: &Matrix3<f64>,
    principal_point: &Vector2<f64>,
    prior: f64,
    range: f64,
) -> Option<f64> {
    let cost = |log_f: f64| essential_cost(fundamental, log_f.exp(), principal_point);
    let (lo, hi) = ((prior / range).ln(), (prior * range).ln());
    let step = (hi - lo) / (SWEEP_STEPS - 1) as f64;
    let costs: Vec<f64> = (0..SWEEP_STEPS).map(|i| cost(lo + step * i as f64)).collect();
    let best = (0..SWEEP_STEPS).min_by(|&a, &b| costs[a].total_cmp(&costs[b]))?;
    if best == 0 || best == SWEEP_STEPS - 1 {
        return None;
    }
    let (mut a, mut b) = (lo + step * (best - 1) as f64, lo + step * (best + 1) as f64);
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..GOLDEN_STEPS {
        let (c, d) = (b - ratio * (b - a), a + ratio * (b - a));
        if cost(c) < cost(d) {
            b = d;
        } else {
            a = c;
        }
    }
    let log_f = 0.5 * (a + b);
    let minimum = cost(log_f);
    let sharp = |side: f64| side >= SHARP_RATIO * minimum + SHARP_FLOOR;
    let (below, above) = (cost(log_f - SHARP_FACTOR.ln()), cost(log_f + SHARP_FACTOR.ln()));
    (sharp(below) && sharp(above)).then_some(log_f.exp())
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// Estimates the focal of each camera whose focal is a prior and, where
/// enough pairs agree on one far from the prior, takes it and verifies that
/// camera's pairs again (with `two_view`, as they were). Returns the cameras, the pairs and, per camera
/// tried, what was done.
#[allow(clippy::type_complexity)]
pub fn self_calibrate(
    cameras: &BTreeMap<CameraId, Camera>,
    images: &BTreeMap<u32, MapperImage>,
    pairs: &[VerifiedPair],
    options: &SelfCalibrationOptions,
    two_view: &TwoViewOptions,
) -> Result<(BTreeMap<CameraId, Camera>, Vec<VerifiedPair>, BTreeMap<CameraId, FocalEstimate>)> {
    let mut cameras = cameras.clone();
    let mut estimates = BTreeMap::new();
    if !options.enabled {
        return Ok((cameras, pairs.to_vec(), estimates));
    }
    let camera_of = |id: u32| images.get(&id).map(|im| im.camera_id);
    let mut changed = Vec::new();
    for (camera_id, camera) in cameras.iter_mut() {
        if !camera.focal_is_prior {
            continue;
        }
        let mut own: Vec<&VerifiedPair> = pairs
            .iter()
            .filter(|p| camera_of(p.image_id1) == Some(*camera_id) && camera_of(p.image_id2) == Some(*camera_id))
            .filter(|p| p.geometry.fundamental.is_some() && p.inlier_matches.len() >= options.min_pair_inliers)
            .collect();
        own.sort_by_key(|p| (std::cmp::Reverse(p.inlier_matches.len()), p.image_id1, p.image_id2));
        own.truncate(options.max_pairs);
        let prior = camera.focal_px();
        let pp = camera.principal_point();
        let mut sharp = Vec::new();
        for pair in &own {
            let (Some(a), Some(b)) = (images.get(&pair.image_id1), images.get(&pair.image_id2)) else { continue };
            // F again from all the pair's inliers (least squares), not RANSAC's minimal sample.
            let samples: Vec<Correspondence> = pair
                .inlier_matches
                .iter()
                .filter_map(|&(i, j)| {
                    let (x1, x2) = (a.keypoints.get(i as usize)?, b.keypoints.get(j as usize)?);
                    let ideal = |x: &Vector2<f64>| {
                        let n = camera.cam_from_img(x);
                        camera.focal_xy().component_mul(&n) + pp
                    };
                    Some(Correspondence::new(ideal(x1), ideal(x2)))
                })
                .collect();
            let Some(fundamental) = fundamental_eight_point(&samples).or(pair.geometry.fundamental) else { continue };
            if let Some(f) = focal_from_fundamental(&fundamental, &pp, prior, options.range) {
                sharp.push(f);
            }
        }
        let mut estimate = FocalEstimate {
            prior_px: prior,
            focal_px: prior,
            sharp_pairs: sharp.len(),
            pairs_tried: own.len(),
            adopted: false,
            reason: String::new(),
        };
        if sharp.len() < options.min_agreeing_pairs {
            estimate.reason = format!(
                "kept the prior {prior:.0} px: {} of {} pairs constrain the focal, {} needed (optical axes that meet, or too few pairs)",
                sharp.len(),
                own.len(),
                options.min_agreeing_pairs
            );
            estimates.insert(*camera_id, estimate);
            continue;
        }
        let centre = median(sharp.clone());
        let agreeing: Vec<f64> =
            sharp.iter().copied().filter(|f| ((f - centre) / centre).abs() <= options.agreement_tolerance).collect();
        if agreeing.len() < options.min_agreeing_pairs
            || (agreeing.len() as f64) < options.min_agreeing_fraction * sharp.len() as f64
        {
            estimate.reason = format!(
                "kept the prior {prior:.0} px: the pairs disagree on the focal ({} of {} within {:.0} % of {centre:.0} px)",
                agreeing.len(),
                sharp.len(),
                100.0 * options.agreement_tolerance
            );
            estimates.insert(*camera_id, estimate);
            continue;
        }
        let focal = median(agreeing.clone());
        if ((focal - prior) / prior).abs() <= options.min_relative_change {
            estimate.reason = format!(
                "kept the prior {prior:.0} px: {} pairs agree on {focal:.0} px, close enough for bundle adjustment",
                agreeing.len()
            );
            estimates.insert(*camera_id, estimate);
            continue;
        }
        let scale = focal / prior;
        let focal_params = if camera.model.param_names().first() == Some(&"f") { 1 } else { 2 };
        for p in camera.params.iter_mut().take(focal_params) {
            *p *= scale;
        }
        camera.check()?;
        estimate.focal_px = camera.focal_px();
        estimate.adopted = true;
        estimate.reason = format!(
            "took {focal:.0} px from {} agreeing pairs (of {} that constrain it) over the prior {prior:.0} px",
            agreeing.len(),
            sharp.len()
        );
        estimates.insert(*camera_id, estimate);
        changed.push(*camera_id);
    }
    if changed.is_empty() {
        return Ok((cameras, pairs.to_vec(), estimates));
    }
    let mut out = Vec::with_capacity(pairs.len());
    for pair in pairs {
        let (Some(a), Some(b)) = (images.get(&pair.image_id1), images.get(&pair.image_id2)) else {
            out.push(pair.clone());
            continue;
        };
        if !(changed.contains(&a.camera_id) || changed.contains(&b.camera_id)) {
            out.push(pair.clone());
            continue;
        }
        let missing =
            |id: CameraId| Error::InvalidInput { detail: format!("self-calibration: camera {id} is missing") };
        let camera_a = cameras.get(&a.camera_id).ok_or_else(|| missing(a.camera_id))?;
        let camera_b = cameras.get(&b.camera_id).ok_or_else(|| missing(b.camera_id))?;
        let (inlier_matches, geometry) =
            verify_matches(camera_a, &a.keypoints, camera_b, &b.keypoints, &pair.inlier_matches, two_view)?;
        out.push(VerifiedPair { inlier_matches, geometry, ..pair.clone() });
    }
    Ok((cameras, out, estimates))
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::geometry::CameraModel;
    use crate::sfm::alignment::pose_errors;
    use crate::sfm::mapper::{reconstruct, MapperOptions};
    use crate::sfm::test_support::{build, posed};
    use crate::synthetic::Rng;

    /// The targets: every registered pose within 1 degree, the focal within 2 %.
    const MAX_ROTATION_ERROR_DEG: f64 = 1.0;
    const MAX_RELATIVE_FOCAL_ERROR: f64 = 0.02;
    const WIDTH: u32 = 640;
    const HEIGHT: u32 = 480;
    /// The prior a photo without EXIF gets: 1.2 times its larger side.
    const PRIOR: f64 = 1.2 * 640.0;
    const DISTANCE: f64 = 6.0;

    /// 12 photos on an arc of 80 degrees around a cloud of points, each
    /// aimed at a different spot of it (hand-held: the optical axes do not
    /// meet in one point) and rolled a little. The cloud fills the view of
    /// the true focal, as a crop or a telephoto would see it.
    fn scene(true_focal: f64, seed: u64) -> crate::sfm::test_support::TestScene {
        let mut rng = Rng::new(seed);
        let half = (0.8 * DISTANCE * f64::from(WIDTH) / 2.0 / true_focal).min(2.0);
        let points: Vec<Vector3<f64>> = (0..600)
            .map(|_| Vector3::new(rng.uniform(-half, half), rng.uniform(-half, half), rng.uniform(-half, half)))
            .collect();
        let poses: Vec<_> = (0..12)
            .map(|k| {
                let azimuth = (-40.0 + 80.0 * k as f64 / 11.0f64).to_radians();
                let elevation = rng.uniform(10.0, 35.0f64).to_radians();
                let eye =
                    Vector3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin())
                        * DISTANCE
                        * rng.uniform(0.9, 1.1);
                let target = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.3 * half;
                posed(&eye, &target, rng.uniform(-0.15, 0.15))
            })
            .collect();
        let truth = Camera::simple_pinhole(true_focal, WIDTH, HEIGHT);
        let mut given = Camera::new(CameraModel::SimpleRadial, WIDTH, HEIGHT, vec![PRIOR, 320.0, 240.0, 0.0]).unwrap();
        given.focal_is_prior = true;
        build(&truth, &given, &poses, &points, 0.5, seed)
    }

    /// Over the pairs of a 2x scene: the cost is lower at the true focal
    /// than at the prior for nearly every pair, and the pairs that give a
    /// sharp estimate put it within 5 % of the truth.
    #[test]
    fn essential_cost_is_least_near_the_true_focal() {
        let true_focal = 2.0 * PRIOR;
        let s = scene(true_focal, 3);
        let pp = Vector2::new(320.0, 240.0);
        let fundamentals: Vec<Matrix3<f64>> = s.pairs.iter().filter_map(|p| p.geometry.fundamental).collect();
        assert!(fundamentals.len() > 20, "{} pairs", fundamentals.len());
        let lower =
            fundamentals.iter().filter(|f| essential_cost(f, true_focal, &pp) < essential_cost(f, PRIOR, &pp)).count();
        assert!(lower * 10 >= fundamentals.len() * 9, "{lower} of {}", fundamentals.len());
        let sharp: Vec<f64> = fundamentals.iter().filter_map(|f| focal_from_fundamental(f, &pp, PRIOR, 10.0)).collect();
        assert!(sharp.len() >= 5, "{} sharp", sharp.len());
        let estimate = median(sharp.clone());
        eprintln!("{} of {} pairs sharp, median {estimate:.1} (true {true_focal})", sharp.len(), fundamentals.len());
        assert!(((estimate - true_focal) / true_focal).abs() < 0.05, "{estimate}");
    }

    #[test]
    fn a_focal_from_half_to_six_times_the_prior_is_found() {
        for (k, factor) in [0.5, 1.0, 2.0, 4.0, 6.0].into_iter().enumerate() {
            let true_focal = factor * PRIOR;
            let s = scene(true_focal, 10 + k as u64);
            let (cameras, pairs, estimates) = self_calibrate(
                &s.cameras,
                &s.images,
                &s.pairs,
                &SelfCalibrationOptions::default(),
                &TwoViewOptions::default(),
            )
            .unwrap();
            let estimate = &estimates[&1];
            assert_eq!(estimate.adopted, factor != 1.0, "{factor}x: {estimate:?}");
            // The sweep alone, before any bundle adjustment, lands within 5 %.
            let swept = ((estimate.focal_px - true_focal) / true_focal).abs();
            assert!(swept < 0.05 || factor == 1.0, "{factor}x: {estimate:?}");
            let (recon, report) = reconstruct(&cameras, &s.images, &pairs, &MapperOptions::default()).unwrap();
            assert_eq!(report.num_registered, 12, "{factor}x: {:?} {estimate:?}", report.unregistered);
            let errors = pose_errors(&recon, &s.truth).unwrap();
            let focal = recon.cameras[&1].focal_px();
            let focal_error = ((focal - true_focal) / true_focal).abs();
            eprintln!(
                "self-calibration {factor}x: {estimate:?}; after BA focal {focal:.1} (true {true_focal:.1}, {:.3} %), rotation max {:.3} deg",
                100.0 * focal_error,
                errors.max_rotation_error_deg()
            );
            assert!(errors.max_rotation_error_deg() < MAX_ROTATION_ERROR_DEG, "{factor}x: {errors:?}");
            assert!(focal_error < MAX_RELATIVE_FOCAL_ERROR, "{factor}x: focal {focal} vs {true_focal}");
            assert!(report.reliability.is_reliable(), "{factor}x: {:?}", report.reliability);
        }
    }
}
