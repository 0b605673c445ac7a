//! The reconstruct command on the Middlebury temple ring, against the
//! gantry's measured cameras. The whole ring is slow (47 photos, exhaustive
//! matching), so it is ignored by default: `cargo test --release --test
//! sfm_temple_ring -- --ignored --nocapture`. The open arc of 24 photos runs
//! by default (about 40 s of one core in a debug build). The whole ring runs
//! with the default camera rule (these PNGs have no EXIF and one size, so
//! they share one camera, as in the page).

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
    let par =
        std::fs::read_to_string(&par_path).unwrap_or_else(|e| panic!("missing dataset {}: {e}", par_path.display()));
    let out = std::env::temp_dir().join("instant3d-temple-ring");
    let started = std::time::Instant::now();
    let args = [
        "instant3d".as_ref(),
        "reconstruct".as_ref(),
        data.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--max-features".as_ref(),
        MAX_FEATURES.as_ref(),
    ];
    let args: Vec<&std::ffi::OsStr> = args.to_vec();
    instant3d::cli::run_from(args).expect("reconstruct runs");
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

/// templeR0001..0024, exhaustive pairs, as a user who photographed part of
/// the ring would give them. By the gantry's poses these are three stretches
/// of the ring, 1-5, 6-12 and 13-24, with gaps of 46, 107 and 46 degrees
/// between them (the file numbers jump around the ring); across each 46
/// degree gap every single photo shares under 30 points with the model, so
/// the mapper used to stop there and the pipeline gave 17 + 7 images in two
/// models. The stretch beyond a gap now joins as a whole.
const ARC_PHOTOS: usize = 24;
const ARC_MIN_REGISTERED: usize = 22;
/// Measured 0.93 degrees median, 1.02 max (the whole ring: 0.80 median).
const ARC_MAX_MEDIAN_ROTATION_ERROR_DEG: f64 = 1.5;
const ARC_MAX_ROTATION_ERROR_DEG: f64 = 3.0;

#[test]
fn an_open_arc_of_the_temple_ring_gives_one_model() {
    use instant3d::io::image::{intake, GreyImage, IntakeOptions};
    use instant3d::sfm::pipeline::{reconstruct_images, PipelineImage, PipelineOptions};
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join(DATA);
    let par_path = data.join("templeR_par.txt");
    let par =
        std::fs::read_to_string(&par_path).unwrap_or_else(|e| panic!("missing dataset {}: {e}", par_path.display()));
    let started = std::time::Instant::now();
    let mut intakes = Vec::new();
    for i in 1..=ARC_PHOTOS {
        let name = format!("templeR{i:04}.png");
        let bytes = std::fs::read(data.join(&name)).unwrap_or_else(|e| panic!("missing photo {name}: {e}"));
        intakes.push(intake(&name, &bytes, &IntakeOptions::default()).unwrap());
    }
    // One camera for all, as --single-camera: SIMPLE_RADIAL from the first photo's focal prior.
    let first = &intakes[0];
    let (w, h) = (first.rgba.width, first.rgba.height);
    let camera = instant3d::geometry::Camera {
        model: instant3d::geometry::CameraModel::SimpleRadial,
        width: w,
        height: h,
        params: vec![first.focal.focal_px, w as f64 / 2.0, h as f64 / 2.0, 0.0],
        focal_is_prior: first.focal.is_guess(),
    };
    let cameras = [(1, camera)].into_iter().collect();
    let images: Vec<PipelineImage> = intakes
        .iter_mut()
        .map(|im| PipelineImage {
            name: im.name.clone(),
            camera_id: 1,
            grey: std::mem::replace(&mut im.grey, GreyImage { width: 0, height: 0, pixels: Vec::new() }),
            rgba: im.rgba.clone(),
        })
        .collect();
    let mut options = PipelineOptions::default();
    options.sift.max_features = MAX_FEATURES.parse().unwrap();
    let (estimate, report, _) = reconstruct_images(&cameras, &images, &options, &mut |stage| {
        eprintln!("{stage} at {:.1} s", started.elapsed().as_secs_f64())
    })
    .unwrap();
    let views = read_middlebury_par("templeR_par.txt", &par).unwrap();
    let truth_by_name = middlebury_reconstruction(&views, 640, 480);
    let mut truth = Reconstruction::new();
    truth.cameras = truth_by_name.cameras.clone();
    for (id, image) in &estimate.images {
        let t = truth_by_name.images.values().find(|t| t.name == image.name).expect("a temple photo");
        truth.images.insert(*id, t.clone());
    }
    let errors = pose_errors(&estimate, &truth).expect("three or more registered images");
    let model_sizes: Vec<usize> = report.models.iter().map(|m| m.num_registered).collect();
    eprintln!(
        "temple arc 1..{ARC_PHOTOS}: models {model_sizes:?}, {} points, median rotation error {:.3} deg, max {:.3} deg, max centre error {:.4}, {:.1} s",
        estimate.points3d.len(),
        errors.median_rotation_error_deg(),
        errors.max_rotation_error_deg(),
        errors.max_relative_centre_error(),
        started.elapsed().as_secs_f64()
    );
    assert_eq!(model_sizes.len(), 1, "models {model_sizes:?}; left out: {:?}", report.unregistered);
    assert!(
        estimate.images.len() >= ARC_MIN_REGISTERED,
        "{} of {ARC_PHOTOS} registered: {:?}",
        estimate.images.len(),
        report.unregistered
    );
    assert!(
        errors.median_rotation_error_deg() < ARC_MAX_MEDIAN_ROTATION_ERROR_DEG,
        "median rotation error {}",
        errors.median_rotation_error_deg()
    );
    assert!(
        errors.max_rotation_error_deg() < ARC_MAX_ROTATION_ERROR_DEG,
        "max rotation error {}",
        errors.max_rotation_error_deg()
    );
}
