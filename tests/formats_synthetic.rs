//! The rendered demo sample as a dataset: PNG images that decode to what was
//! rendered, and true cameras that read back from COLMAP text and
//! transforms.json as they were made.

use instant3d::io::colmap::read_model_dir;
use instant3d::io::image::decode;
use instant3d::io::transforms_json::{read_transforms_json, reconstruction_from_transforms};
use instant3d::synthetic::render::{demo_sample, write_sample_dir};

/// Poses pass through 4x4 matrices and back: a few ulps.
const POSE_TOL: f64 = 1e-12;

#[test]
fn demo_sample_writes_images_and_true_cameras_that_read_back() {
    let start = std::time::Instant::now();
    let scene = demo_sample().unwrap();
    println!(
        "demo sample: {} views of {}x{} in {:.2} s",
        scene.views.len(),
        scene.views[0].image.width,
        scene.views[0].image.height,
        start.elapsed().as_secs_f64()
    );
    assert!((12..=48).contains(&scene.views.len()));
    let dir = std::env::var_os("INSTANT3D_KEEP_SAMPLE")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join(format!("instant3d-demo-sample-{}", std::process::id())));
    let _ = std::fs::remove_dir_all(&dir);
    write_sample_dir(&scene, &dir).unwrap();

    for view in &scene.views {
        let bytes = std::fs::read(dir.join("images").join(&view.name)).unwrap();
        assert_eq!(decode(&view.name, &bytes).unwrap(), view.image, "{}", view.name);
    }
    let colmap = read_model_dir(&dir.join("sparse/0")).unwrap();
    assert_eq!(colmap, scene.truth, "COLMAP text model of the true cameras");

    let text = std::fs::read_to_string(dir.join("transforms.json")).unwrap();
    let from_json =
        reconstruction_from_transforms(&read_transforms_json("transforms.json", &text, None).unwrap(), "images/");
    assert_eq!(from_json.cameras, scene.truth.cameras);
    for (id, image) in &scene.truth.images {
        let theirs = &from_json.images[id];
        assert_eq!(theirs.name, image.name);
        let delta = image.cam_from_world * theirs.cam_from_world.inverse();
        assert!(delta.rotation.angle() < POSE_TOL && delta.translation.norm() < POSE_TOL, "pose of image {id}");
    }
    if std::env::var_os("INSTANT3D_KEEP_SAMPLE").is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
}
