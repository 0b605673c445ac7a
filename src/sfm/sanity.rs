//! Sanity checks on a finished model, so that a wrong one is not presented
//! as a reconstruction: an implausible focal length or distortion, photos
//! that see too few points, a baseline too small for depth (a pure rotation,
//! photos almost alike), and structure that is mirrored (points behind the
//! cameras that see them) or collapsed (a cloud far thinner than its
//! distance from the cameras). Each failed check gives a reason in words a
//! person can act on; the report and the page show them.

use nalgebra::Vector3;

use crate::geometry::triangulation::triangulation_angle;
use crate::geometry::Reconstruction;

/// Thresholds; the focal and distortion limits are COLMAP's
/// (`min_focal_length_ratio` 0.1, `max_focal_length_ratio` 10, `max_extra_param` 1).
#[derive(Debug, Clone, PartialEq)]
pub struct SanityOptions {
    /// Focal length over the larger image side: below this is not a lens.
    pub min_focal_ratio: f64,
    /// ... and above this neither (a telephoto or a crop sits at 3-6).
    pub max_focal_ratio: f64,
    /// Largest believable absolute distortion coefficient.
    pub max_distortion: f64,
    /// The median registered photo must see at least this many points.
    pub min_median_points_per_image: usize,
    /// Median over points of their largest triangulation angle, degrees:
    /// below it depth is guesswork (COLMAP's filter drops points under 1.5).
    pub min_median_triangulation_angle_deg: f64,
    /// Camera centres must spread over at least this fraction of the
    /// median camera-to-point distance.
    pub min_baseline_ratio: f64,
    /// Observations of points behind their camera: above this fraction the
    /// structure is mirrored (a depth reversal) or broken.
    pub max_behind_fraction: f64,
    /// The points' spread (median distance from their median) must be at
    /// least this fraction of their median distance from the cameras.
    pub min_structure_ratio: f64,
}

impl Default for SanityOptions {
    fn default() -> Self {
        Self {
            min_focal_ratio: 0.1,
            max_focal_ratio: 10.0,
            max_distortion: 1.0,
            min_median_points_per_image: 20,
            min_median_triangulation_angle_deg: 1.5,
            min_baseline_ratio: 0.02,
            max_behind_fraction: 0.01,
            min_structure_ratio: 0.005,
        }
    }
}

/// The verdict on one model.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Reliability {
    /// Every reason the model is not to be trusted; empty when it passed.
    pub reasons: Vec<String>,
}

impl Reliability {
    pub fn is_reliable(&self) -> bool {
        self.reasons.is_empty()
    }

    /// One sentence for the page: empty when reliable.
    pub fn message(&self) -> String {
        if self.reasons.is_empty() {
            return String::new();
        }
        format!("This model is unreliable: {}.", self.reasons.join("; "))
    }
}

fn median(mut values: Vec<f64>) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    Some(values[values.len() / 2])
}

fn median_vector(points: &[Vector3<f64>]) -> Vector3<f64> {
    let axis = |k: usize| median(points.iter().map(|p| p[k]).collect()).unwrap_or(0.0);
    Vector3::new(axis(0), axis(1), axis(2))
}

/// At most this many points enter the triangulation-angle median (spread
/// evenly over the ids), so the check stays cheap on large models.
const MAX_ANGLE_SAMPLES: usize = 5000;

/// Checks `recon` (a model with at least one registered image).
pub fn check_model(recon: &Reconstruction, options: &SanityOptions) -> Reliability {
    let mut reasons = Vec::new();
    if recon.images.is_empty() {
        reasons.push("no photo was placed".to_string());
        return Reliability { reasons };
    }
    let used: std::collections::BTreeSet<_> = recon.images.values().map(|im| im.camera_id).collect();
    for id in &used {
        let Some(camera) = recon.cameras.get(id) else { continue };
        let side = f64::from(camera.width.max(camera.height).max(1));
        let ratio = camera.focal_px() / side;
        if !(ratio >= options.min_focal_ratio && ratio <= options.max_focal_ratio) {
            reasons.push(format!(
                "the focal length came out at {:.2} times the image size ({:.0} px), outside {}-{}: no lens does that, so the geometry is wrong",
                ratio,
                camera.focal_px(),
                options.min_focal_ratio,
                options.max_focal_ratio
            ));
        }
        let first_k = if camera.model.param_names().first() == Some(&"f") { 3 } else { 4 };
        if camera.params.iter().skip(first_k).any(|k| k.abs() > options.max_distortion) {
            reasons.push(format!(
                "the lens distortion came out at {:?}, beyond {}: the geometry is wrong",
                &camera.params[first_k.min(camera.params.len())..],
                options.max_distortion
            ));
        }
    }
    let per_image: Vec<f64> =
        recon.images.values().map(|im| im.keypoints.iter().filter(|k| k.point3d_id.is_some()).count() as f64).collect();
    let median_points = median(per_image).unwrap_or(0.0);
    if median_points < options.min_median_points_per_image as f64 {
        reasons.push(format!(
            "the photos see {median_points:.0} points each (median), fewer than {}: take more photos that overlap, of a textured subject",
            options.min_median_points_per_image
        ));
    }
    let centres: Vec<Vector3<f64>> = recon.images.values().map(|im| im.centre_in_world()).collect();
    let points: Vec<Vector3<f64>> = recon.points3d.values().map(|p| p.xyz).collect();
    // Distance from each observing camera to its point, and the points behind it.
    let (mut distances, mut behind, mut observations) = (Vec::new(), 0usize, 0usize);
    for point in recon.points3d.values() {
        for el in &point.track {
            let Some(image) = recon.images.get(&el.image_id) else { continue };
            let in_cam = image.cam_from_world.transform_point(&point.xyz);
            observations += 1;
            if in_cam.z <= 0.0 {
                behind += 1;
            }
            distances.push(in_cam.norm());
        }
    }
    let depth = median(distances).unwrap_or(0.0);
    if observations > 0 && behind as f64 > options.max_behind_fraction * observations as f64 {
        reasons.push(format!(
            "{:.0} % of the points lie behind the photos that see them: the structure is mirrored or broken",
            100.0 * behind as f64 / observations as f64
        ));
    }
    if centres.len() >= 2 && depth > 0.0 {
        let mid = median_vector(&centres);
        let spread = centres.iter().map(|c| (c - mid).norm()).fold(0.0, f64::max);
        if spread < options.min_baseline_ratio * depth {
            reasons.push(format!(
                "the photos were taken from almost one place (camera positions {:.1} % of the distance to the subject apart): move around the subject between photos rather than turning on the spot",
                100.0 * spread / depth
            ));
        }
    }
    if !points.is_empty() && depth > 0.0 {
        let mid = median_vector(&points);
        let spread = median(points.iter().map(|p| (p - mid).norm()).collect()).unwrap_or(0.0);
        if spread < options.min_structure_ratio * depth {
            reasons.push(format!(
                "the points collapsed to a spot ({:.2} % of their distance from the photos): the structure is not real",
                100.0 * spread / depth
            ));
        }
    }
    let step = (recon.points3d.len() / MAX_ANGLE_SAMPLES).max(1);
    let angles: Vec<f64> = recon
        .points3d
        .values()
        .step_by(step)
        .map(|point| {
            let seen: Vec<Vector3<f64>> = point
                .track
                .iter()
                .filter_map(|el| recon.images.get(&el.image_id))
                .map(|im| im.centre_in_world())
                .collect();
            let mut best: f64 = 0.0;
            for (i, a) in seen.iter().enumerate() {
                for b in &seen[i + 1..] {
                    best = best.max(triangulation_angle(a, b, &point.xyz).to_degrees());
                }
            }
            best
        })
        .collect();
    if let Some(angle) = median(angles) {
        if angle < options.min_median_triangulation_angle_deg {
            reasons.push(format!(
                "the points are seen from directions only {angle:.2} degrees apart (median), under {}: depth is guesswork; move further between photos",
                options.min_median_triangulation_angle_deg
            ));
        }
    }
    Reliability { reasons }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;
    use crate::geometry::{Camera, Rigid3};
    use crate::sfm::mapper::{reconstruct, MapperOptions};
    use crate::sfm::test_support::{build, posed};
    use crate::synthetic::scene::{synthetic_scene, CameraLayout, SyntheticSceneOptions};
    use crate::synthetic::Rng;

    /// A sound model: 12 cameras on a ring around 300 points.
    fn sound() -> Reconstruction {
        synthetic_scene(&SyntheticSceneOptions {
            seed: 5,
            num_points: 300,
            num_images: 12,
            layout: CameraLayout::Ring { radius: 6.0, height: 2.0 },
            point_half_extent: 1.5,
            ..Default::default()
        })
        .unwrap()
        .truth
    }

    fn reasons_with(recon: &Reconstruction, word: &str) -> usize {
        check_model(recon, &SanityOptions::default()).reasons.iter().filter(|r| r.contains(word)).count()
    }

    #[test]
    fn a_sound_model_passes() {
        let verdict = check_model(&sound(), &SanityOptions::default());
        assert!(verdict.is_reliable(), "{verdict:?}");
        assert!(verdict.message().is_empty());
    }

    #[test]
    fn an_implausible_focal_or_distortion_is_flagged() {
        let mut recon = sound();
        recon.cameras.get_mut(&1).unwrap().params[0] = 30.0 * 640.0;
        let verdict = check_model(&recon, &SanityOptions::default());
        assert_eq!(reasons_with(&recon, "focal length"), 1, "{verdict:?}");
        assert!(verdict.message().starts_with("This model is unreliable: the focal length"), "{}", verdict.message());
        let mut recon = sound();
        recon.cameras.get_mut(&1).unwrap().params[0] = 0.05 * 640.0;
        assert_eq!(reasons_with(&recon, "focal length"), 1);
        let mut recon = sound();
        let camera = recon.cameras[&1].clone();
        recon.cameras.insert(
            1,
            Camera::new(crate::geometry::CameraModel::SimpleRadial, 640, 480, {
                let mut p = camera.params.clone();
                p.push(-3.0);
                p
            })
            .unwrap(),
        );
        assert_eq!(reasons_with(&recon, "distortion"), 1);
    }

    #[test]
    fn photos_from_one_place_are_flagged() {
        // Pure rotation: every camera moved to (almost) the ring's first centre, rotations kept.
        let mut recon = sound();
        let centre = recon.images[&1].centre_in_world();
        let mut rng = Rng::new(1);
        for image in recon.images.values_mut() {
            let c = centre + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.01;
            image.cam_from_world = Rigid3::new(image.cam_from_world.rotation, -(image.cam_from_world.rotation * c));
        }
        assert_eq!(reasons_with(&recon, "almost one place"), 1, "{:?}", check_model(&recon, &SanityOptions::default()));
        assert_eq!(reasons_with(&recon, "directions only"), 1);
    }

    #[test]
    fn two_almost_identical_photos_are_flagged() {
        let mut recon = sound();
        recon.images.retain(|id, _| *id <= 2);
        let first = recon.images[&1].cam_from_world;
        let nudge =
            Rigid3::new(UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.002, 0.0)), Vector3::new(0.005, 0.0, 0.0));
        recon.images.get_mut(&2).unwrap().cam_from_world = nudge * first;
        let verdict = check_model(&recon, &SanityOptions::default());
        assert!(!verdict.is_reliable());
        assert_eq!(reasons_with(&recon, "almost one place"), 1, "{verdict:?}");
    }

    #[test]
    fn a_flipped_or_collapsed_structure_is_flagged() {
        // Each point mirrored through the centre of the first camera that sees it: behind it (the other
        // decomposition of an essential matrix).
        let mut recon = sound();
        let centres: BTreeMap<_, _> = recon.images.iter().map(|(id, im)| (*id, im.centre_in_world())).collect();
        for point in recon.points3d.values_mut() {
            let c = centres[&point.track[0].image_id];
            point.xyz = 2.0 * c - point.xyz;
        }
        assert_eq!(reasons_with(&recon, "behind the photos"), 1);
        // Every point squeezed into a millimetre.
        let mut recon = sound();
        for point in recon.points3d.values_mut() {
            point.xyz *= 1e-4;
        }
        assert_eq!(reasons_with(&recon, "collapsed"), 1, "{:?}", check_model(&recon, &SanityOptions::default()));
        assert!(check_model(&sound(), &SanityOptions::default()).is_reliable());
    }

    #[test]
    fn photos_that_see_few_points_are_flagged() {
        let mut recon = sound();
        for image in recon.images.values_mut() {
            let mut kept = 0;
            for kp in &mut image.keypoints {
                if kp.point3d_id.is_some() {
                    kept += 1;
                    if kept > 8 {
                        kp.point3d_id = None;
                    }
                }
            }
        }
        assert_eq!(reasons_with(&recon, "points each"), 1);
        assert_eq!(reasons_with(&Reconstruction::new(), "no photo"), 1);
    }

    /// Built to fail end to end: photos turned on the spot (pure rotation)
    /// and photos almost alike give the mapper nothing to start from, and
    /// the report says so rather than showing a model.
    #[test]
    fn the_mapper_reports_scenes_built_to_fail_as_unreliable() {
        let camera = Camera::simple_pinhole(500.0, 640, 480);
        let mut rng = Rng::new(4);
        let points: Vec<Vector3<f64>> = (0..400)
            .map(|_| Vector3::new(rng.uniform(-3.0, 3.0), rng.uniform(6.0, 12.0), rng.uniform(-2.0, 2.0)))
            .collect();
        let eye = Vector3::zeros();
        let rotation: Vec<Rigid3> = (0..8)
            .map(|k| posed(&eye, &Vector3::new(-1.5 + 3.0 * k as f64 / 7.0, 9.0, 0.2 * k as f64), 0.02 * k as f64))
            .collect();
        let alike: Vec<Rigid3> = (0..4)
            .map(|k| posed(&Vector3::new(0.002 * k as f64, 0.0, 0.0), &Vector3::new(0.0, 9.0, 0.0), 0.0))
            .collect();
        for (what, poses) in [("pure rotation", rotation), ("photos almost alike", alike)] {
            let s = build(&camera, &camera, &poses, &points, 0.5, 7);
            assert!(!s.pairs.is_empty(), "{what}: the photos must match");
            let (recon, report) = reconstruct(&s.cameras, &s.images, &s.pairs, &MapperOptions::default()).unwrap();
            assert!(!report.reliability.is_reliable(), "{what}: {} registered, {:?}", recon.images.len(), report);
            eprintln!("{what}: {} registered; {}", recon.images.len(), report.reliability.message());
        }
    }
}
