//! End to end on the rendered demo sample: SIFT, exhaustive matching,
//! two-view verification and the incremental mapper, against the exact
//! cameras the images were rendered with.

use std::collections::BTreeMap;

use instant3d::io::image::grey_from_rgba;
use instant3d::sfm::alignment::pose_errors;
use instant3d::sfm::pipeline::{reconstruct_images, PipelineImage, PipelineOptions};
use instant3d::synthetic::render::demo_sample;

/// At least 90 % of the 32 views must register (the bar).
const MIN_REGISTERED_FRACTION: f64 = 0.9;
/// Median rotation error after similarity alignment. SIFT keypoints on these
/// renders are good to a few tenths of a pixel; 0.5 degrees is a loose bound
/// that a wrong pose (tens of degrees) or a drifting model cannot meet.
const MAX_MEDIAN_ROTATION_ERROR_DEG: f64 = 0.5;
/// Features per image: enough for every neighbour pair, small enough for the test profile.
const MAX_FEATURES: usize = 1500;
const MIN_INIT_INLIERS: usize = 50;
const MIN_POSE_INLIERS: usize = 15;
/// COLMAP's 12 px PnP threshold scaled from ~1000 px photos to these 320 px renders.
const ABS_POSE_MAX_ERROR_PX: f64 = 4.0;

#[test]
fn demo_sample_reconstructs_close_to_the_true_cameras() {
    let scene = demo_sample().expect("demo sample renders");
    let truth = &scene.truth;
    let cameras: BTreeMap<u32, _> = truth.cameras.clone();
    let images: Vec<PipelineImage> = scene
        .views
        .iter()
        .map(|view| PipelineImage {
            name: view.name.clone(),
            camera_id: 1,
            grey: grey_from_rgba(&view.image),
            rgba: view.image.clone(),
        })
        .collect();
    let mut options = PipelineOptions::default();
    options.sift.max_features = MAX_FEATURES;
    // 320 x 240 renders 22.5 degrees apart give ~600 features and ~55
    // verified matches between neighbours: COLMAP's thresholds (100 inliers
    // to start, 30 to register) are made for photos ten times that size.
    options.mapper.init_min_num_inliers = MIN_INIT_INLIERS;
    options.mapper.abs_pose_min_num_inliers = MIN_POSE_INLIERS;
    options.mapper.abs_pose_max_error_px = ABS_POSE_MAX_ERROR_PX;
    let mut stages = Vec::new();
    let (recon, report, _) =
        reconstruct_images(&cameras, &images, &options, &mut |stage| stages.push(stage.to_string()))
            .expect("pipeline runs");
    assert_eq!(stages, ["features", "matching", "verification", "registration", "bundle-adjustment"]);
    let registered = report.mapper.num_registered as f64 / images.len() as f64;
    eprintln!(
        "demo sample: {} of {} registered, {} points, mean reprojection {:.3} px, unregistered {:?}",
        report.mapper.num_registered,
        images.len(),
        report.mapper.num_points,
        report.mapper.mean_reprojection_error_px,
        report.mapper.unregistered
    );
    // Image ids are the input order plus one, as in the truth.
    let errors = pose_errors(&recon, truth).expect("at least three registered images");
    let median = errors.median_rotation_error_deg();
    eprintln!(
        "demo sample: median rotation error {median:.4} deg, max {:.4} deg, max centre error {:.4} of the extent",
        errors.max_rotation_error_deg(),
        errors.max_relative_centre_error()
    );
    assert!(registered >= MIN_REGISTERED_FRACTION, "{:?}", report.mapper);
    assert!(median < MAX_MEDIAN_ROTATION_ERROR_DEG, "median rotation error {median} deg");
    for (id, image) in &recon.images {
        assert_eq!(image.name, truth.images[id].name);
    }
}

/// The per-image and per-pair stages (and SIFT's rows inside them) share
/// one pool whose size never changes the work's cut: 1, 2 and 4 threads
/// give the same model, bit for bit, from the same seed.
#[test]
fn the_model_does_not_depend_on_the_threads() {
    let scene = demo_sample().expect("demo sample renders");
    let cameras: BTreeMap<u32, _> = scene.truth.cameras.clone();
    let images: Vec<PipelineImage> = scene
        .views
        .iter()
        .take(6)
        .map(|view| PipelineImage {
            name: view.name.clone(),
            camera_id: 1,
            grey: grey_from_rgba(&view.image),
            rgba: view.image.clone(),
        })
        .collect();
    let run = |threads| {
        let mut options = PipelineOptions::default();
        options.sift.max_features = MAX_FEATURES;
        options.mapper.init_min_num_inliers = MIN_INIT_INLIERS;
        options.mapper.abs_pose_min_num_inliers = MIN_POSE_INLIERS;
        options.mapper.abs_pose_max_error_px = ABS_POSE_MAX_ERROR_PX;
        options.num_threads = threads;
        reconstruct_images(&cameras, &images, &options, &mut |_| {}).expect("pipeline runs").0
    };
    let one = run(1);
    assert!(one.points3d.len() > 100, "{} points", one.points3d.len());
    assert!(run(2) == one, "2 threads");
    assert!(run(4) == one, "4 threads");
}
