//! Scores a reconstruction against a reference, as `cargo xtask bench sfm`
//! reports it: registered images, rotation error after a similarity
//! alignment (median, max), the relative-pose AUC at 5 and 10 degrees over
//! all reference image pairs (an unregistered image's pairs count as
//! failures, as the image-matching benchmarks count them), mean
//! reprojection error and points. Images are matched by file name.
//! `instant3d eval-sfm MODEL_DIR (--middlebury PAR | --transforms JSON)`
//! prints the figures as one `key=value` line for the bench to read.

use std::collections::BTreeMap;
#[cfg(not(target_arch = "wasm32"))]
use std::path::Path;

use super::alignment::{median, pose_errors};
use crate::error::{Error, Result};
use crate::geometry::reconstruction::ImageId;
use crate::geometry::{Reconstruction, Rigid3};

/// What [`evaluate`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct SfmScore {
    pub registered: usize,
    pub reference_images: usize,
    pub median_rotation_error_deg: f64,
    pub max_rotation_error_deg: f64,
    pub auc5: f64,
    pub auc10: f64,
    pub mean_reprojection_error_px: f64,
    pub points: usize,
}

impl SfmScore {
    pub fn line(&self) -> String {
        format!(
            "registered={} reference_images={} median_rot_deg={:.4} max_rot_deg={:.4} auc5={:.4} auc10={:.4} reproj_px={:.4} points={}",
            self.registered, self.reference_images, self.median_rotation_error_deg, self.max_rotation_error_deg, self.auc5, self.auc10, self.mean_reprojection_error_px, self.points
        )
    }
}

fn base_name(name: &str) -> &str {
    name.rsplit(['/', '\\']).next().unwrap_or(name)
}

/// Angle between relative poses: the larger of the rotation error and the
/// translation-direction error, degrees (the usual pose-AUC error).
fn relative_pose_error_deg(est_i: &Rigid3, est_j: &Rigid3, ref_i: &Rigid3, ref_j: &Rigid3) -> f64 {
    let relative = |a: &Rigid3, b: &Rigid3| {
        let rotation = b.rotation * a.rotation.inverse();
        (rotation, b.translation - rotation * a.translation)
    };
    let (re, te) = relative(est_i, est_j);
    let (rr, tr) = relative(ref_i, ref_j);
    let rotation_error = re.angle_to(&rr).to_degrees();
    let cos = te.dot(&tr) / (te.norm() * tr.norm());
    let translation_error = if cos.is_finite() { cos.clamp(-1.0, 1.0).acos().to_degrees() } else { 180.0 };
    rotation_error.max(translation_error)
}

/// Area under the recall-over-error curve up to `threshold`, over `total`
/// items of which `errors` were measured (the rest count as failures).
pub fn pose_auc(errors: &[f64], total: usize, threshold: f64) -> f64 {
    if total == 0 {
        return 0.0;
    }
    let mut sorted: Vec<f64> = errors.iter().copied().filter(|e| e.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    let mut area = 0.0;
    for (k, e) in sorted.iter().enumerate() {
        if *e >= threshold {
            break;
        }
        let next = sorted.get(k + 1).copied().unwrap_or(threshold).min(threshold);
        area += (next - e) * (k + 1) as f64 / total as f64;
    }
    area / threshold
}

/// Scores `estimate` against `reference` (images matched by file name).
pub fn evaluate(estimate: &Reconstruction, reference: &Reconstruction) -> Result<SfmScore> {
    let by_name: BTreeMap<&str, ImageId> = estimate.images.iter().map(|(id, im)| (base_name(&im.name), *id)).collect();
    // The reference re-keyed by the estimate's ids; reference images the estimate lacks keep no id.
    let mut keyed = Reconstruction::new();
    keyed.cameras = reference.cameras.clone();
    let mut reference_poses: Vec<(Option<ImageId>, Rigid3)> = Vec::new();
    for image in reference.images.values() {
        let id = by_name.get(base_name(&image.name)).copied();
        if let Some(id) = id {
            keyed.images.insert(id, image.clone());
        }
        reference_poses.push((id, image.cam_from_world));
    }
    let errors = pose_errors(estimate, &keyed).ok_or_else(|| Error::InvalidInput {
        detail: "fewer than three registered images match the reference by name; nothing to align".into(),
    })?;
    let mut pair_errors = Vec::new();
    let n = reference_poses.len();
    for i in 0..n {
        for j in i + 1..n {
            if let ((Some(a), ref_a), (Some(b), ref_b)) = (reference_poses[i], reference_poses[j]) {
                pair_errors.push(relative_pose_error_deg(
                    &estimate.images[&a].cam_from_world,
                    &estimate.images[&b].cam_from_world,
                    &ref_a,
                    &ref_b,
                ));
            }
        }
    }
    let total_pairs = n * n.saturating_sub(1) / 2;
    let mut error_sum = 0.0;
    let mut count = 0usize;
    for (pid, point) in &estimate.points3d {
        for el in &point.track {
            if let Some(e) = estimate.reprojection_error(el.image_id, el.point2d_idx as usize, *pid) {
                error_sum += e;
                count += 1;
            }
        }
    }
    Ok(SfmScore {
        registered: keyed.images.len(),
        reference_images: n,
        median_rotation_error_deg: median(errors.rotation_error_deg.values().copied().collect()),
        max_rotation_error_deg: errors.max_rotation_error_deg(),
        auc5: pose_auc(&pair_errors, total_pairs, 5.0),
        auc10: pose_auc(&pair_errors, total_pairs, 10.0),
        mean_reprojection_error_px: error_sum / count.max(1) as f64,
        points: estimate.points3d.len(),
    })
}

#[cfg(not(target_arch = "wasm32"))]
fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

pub const USAGE: &str =
    "usage: instant3d eval-sfm MODEL_DIR (--middlebury PAR_FILE --size WxH | --transforms TRANSFORMS_JSON)";

/// `eval-sfm`: reads a COLMAP model folder and a reference, prints [`SfmScore::line`].
#[cfg(not(target_arch = "wasm32"))]
pub fn run(args: &[String]) -> Result<String> {
    use crate::io::colmap::read_model_dir;
    use crate::io::ground_truth::{middlebury_reconstruction, read_middlebury_par};
    use crate::io::transforms_json::{read_transforms_json, reconstruction_from_transforms};
    let usage = |detail: &str| Error::InvalidInput { detail: format!("{detail}\n{USAGE}") };
    let model = args.first().ok_or_else(|| usage("name the model folder"))?;
    let estimate = read_model_dir(Path::new(model))?;
    let option = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1));
    let size = option("--size")
        .and_then(|s| s.split_once('x'))
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)));
    let reference = if let Some(par) = option("--middlebury") {
        let (w, h) = size.ok_or_else(|| usage("--middlebury needs --size WxH"))?;
        middlebury_reconstruction(&read_middlebury_par(par, &read(Path::new(par))?)?, w, h)
    } else if let Some(json) = option("--transforms") {
        let mut reference =
            reconstruction_from_transforms(&read_transforms_json(json, &read(Path::new(json))?, size)?, "");
        // A transforms.json may list frames whose image is not shipped (fox lists
        // 67, 50 exist): those are not part of the reference.
        let folder = Path::new(json).parent().unwrap_or(Path::new("."));
        reference.images.retain(|_, image| folder.join(&image.name).is_file());
        reference
    } else {
        return Err(usage("name a reference"));
    };
    Ok(evaluate(&estimate, &reference)?.line())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::scene::{synthetic_scene, SyntheticSceneOptions};
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn auc_of_known_errors() {
        // Errors 0 and 5 of 2 at threshold 10: recall 1/2 over [0, 5), 1 over [5, 10).
        assert!((pose_auc(&[0.0, 5.0], 2, 10.0) - 0.75).abs() < 1e-12);
        // A missing pair counts as a failure.
        assert!((pose_auc(&[0.0], 2, 10.0) - 0.5).abs() < 1e-12);
        assert_eq!(pose_auc(&[20.0], 1, 10.0), 0.0);
    }

    #[test]
    fn a_similarity_moved_copy_scores_perfectly_and_a_perturbed_one_does_not() {
        let scene = synthetic_scene(&SyntheticSceneOptions::default()).unwrap();
        let truth = &scene.truth;
        let mut moved = truth.clone();
        let sim = super::super::alignment::Sim3 {
            scale: 3.0,
            rotation: UnitQuaternion::from_scaled_axis(Vector3::new(0.2, 0.5, -0.1)),
            translation: Vector3::new(1.0, 2.0, 3.0),
        };
        for image in moved.images.values_mut() {
            image.cam_from_world = sim.transform_pose(&image.cam_from_world);
        }
        moved.images.remove(&1);
        let score = evaluate(&moved, truth).unwrap();
        assert_eq!((score.registered, score.reference_images), (11, 12));
        assert!(score.max_rotation_error_deg < 1e-6);
        // 11 of 12 images: 55 of 66 pairs, all exact.
        // acos near 1 leaves ~1e-5 degrees of rounding per pair.
        assert!((score.auc5 - 55.0 / 66.0).abs() < 1e-5, "{}", score.auc5);
        let mut tilted = moved.clone();
        if let Some(image) = tilted.images.get_mut(&2) {
            image.cam_from_world.rotation =
                UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.1, 0.0)) * image.cam_from_world.rotation;
        }
        let worse = evaluate(&tilted, truth).unwrap();
        assert!(worse.max_rotation_error_deg > 5.0 && worse.auc5 < score.auc5);
    }
}
