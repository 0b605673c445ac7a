//! The reconstruct command on the Middlebury temple ring, against the
//! gantry's measured cameras. Slow (47 photos, exhaustive matching), so it
//! is ignored by default: `cargo test --release --test sfm_temple_ring -- --ignored --nocapture`.

use std::path::Path;

use instant3d::geometry::Reconstruction;
use instant3d::io::colmap::read_model_dir;
use instant3d::io::ground_truth::{middlebury_reconstruction, read_middlebury_par};
use instant3d::sfm::alignment::pose_errors;

const DATA: &str = "../shared/data/temple-ring";
/// Features per image for a run that fits a test: exhaustive matching is quadratic in this.
const MAX_FEATURES: &str = "2000";
/// A wrong model has tens of degrees; COLMAP gets well under one degree here.
const MAX_MEDIAN_ROTATION_ERROR_DEG: f64 = 2.0;
const MIN_REGISTERED_FRACTION: f64 = 0.9;

#[test]
#[ignore]
fn temple_ring_reconstructs_close_to_the_gantry() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join(DATA);
    let par_path = data.join("templeR_par.txt");
    let par = std::fs::read_to_string(&par_path).unwrap_or_else(|e| panic!("missing dataset {}: {e}", par_path.display()));
    let out = std::env::temp_dir().join("instant3d-temple-ring");
    let started = std::time::Instant::now();
    let args: Vec<String> = [data.to_string_lossy().as_ref(), "--out", out.to_string_lossy().as_ref(), "--single-camera", "--max-features", MAX_FEATURES].iter().map(|s| s.to_string()).collect();
    instant3d::sfm::cli::run(&args).expect("reconstruct runs");
    let seconds = started.elapsed().as_secs_f64();
    let estimate = read_model_dir(&out.join("sparse")).expect("model written");
    let views = read_middlebury_par("templeR_par.txt", &par).unwrap();
    let truth_by_name = middlebury_reconstruction(&views, 640, 480);
    // Re-key the truth by the estimate's image ids (matched by name).
    let mut truth = Reconstruction::new();
    truth.cameras = truth_by_name.cameras.clone();
    for (id, image) in &estimate.images {
        if let Some(t) = truth_by_name.images.values().find(|t| t.name == image.name) {
            truth.images.insert(*id, t.clone());
        }
    }
    let errors = pose_errors(&estimate, &truth).expect("three or more registered images");
    let registered = estimate.images.len();
    eprintln!(
        "temple ring: {registered} of {} registered, {} points, median rotation error {:.3} deg, max {:.3} deg, max centre error {:.4} of the extent, {seconds:.1} s",
        views.len(),
        estimate.points3d.len(),
        errors.median_rotation_error_deg(),
        errors.max_rotation_error_deg(),
        errors.max_relative_centre_error()
    );
    assert!(registered as f64 >= MIN_REGISTERED_FRACTION * views.len() as f64);
    assert!(errors.median_rotation_error_deg() < MAX_MEDIAN_ROTATION_ERROR_DEG);
}
