//! COLMAP itself reads the models we write: a synthetic reconstruction
//! (every camera model, noisy keypoints, unlinked keypoints) is written as
//! text and as binary, `colmap model_converter` turns each into text, and our
//! reader must get back the same numbers.

use std::path::{Path, PathBuf};
use std::process::Command;

use instant3d::geometry::{Camera, CameraModel, Keypoint, Reconstruction};
use instant3d::io::colmap::{read_model_dir, write_model_dir, ModelFormat};
use instant3d::io::ply::{points_of, read_ply};
use instant3d::synthetic::scene::{synthetic_scene, CameraLayout, SyntheticSceneOptions};
use nalgebra::Vector2;

/// COLMAP normalises each quaternion on reading; renormalising an already
/// unit f64 quaternion moves it by at most a few ulps.
const QUATERNION_TOL: f64 = 4.0 * f64::EPSILON;

fn colmap_binary() -> PathBuf {
    let found = std::env::var_os("PATH")
        .and_then(|paths| std::env::split_paths(&paths).map(|p| p.join("colmap")).find(|p| p.is_file()));
    found.unwrap_or_else(|| {
        panic!("`colmap` is not on PATH; run `cargo xtask setup` (it installs COLMAP 3.8), then rerun this test")
    })
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("instant3d-formats-colmap-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn convert_to_text(input: &Path, output: &Path) {
    convert(input, output, "TXT");
}

/// `output` is a folder, except for PLY, where it is the file.
fn convert(input: &Path, output: &Path, output_type: &str) {
    if output_type != "PLY" {
        std::fs::create_dir_all(output).unwrap();
    }
    let result = Command::new(colmap_binary())
        .env("QT_QPA_PLATFORM", "offscreen")
        .args(["model_converter", "--input_path"])
        .arg(input)
        .arg("--output_path")
        .arg(output)
        .args(["--output_type", output_type])
        .output()
        .expect("colmap could not be started");
    assert!(
        result.status.success(),
        "colmap model_converter failed on {}:\n{}\n{}",
        input.display(),
        String::from_utf8_lossy(&result.stdout),
        String::from_utf8_lossy(&result.stderr)
    );
}

fn model() -> Reconstruction {
    let options = SyntheticSceneOptions {
        num_points: 120,
        num_images: 6,
        layout: CameraLayout::Random { min_radius: 4.0, max_radius: 7.0 },
        ..Default::default()
    };
    let mut recon = synthetic_scene(&options).unwrap().observed;
    // Give each image a different camera model, with distortion.
    let first = recon.cameras.remove(&1).unwrap();
    for (i, model) in CameraModel::ALL.into_iter().enumerate() {
        let mut params = vec![first.params[0]; model.num_params()];
        let (w, h) = (first.width as f64, first.height as f64);
        let pp = if matches!(model, CameraModel::Pinhole | CameraModel::Opencv) { 2 } else { 1 };
        params[pp] = w / 2.0 + 0.25;
        params[pp + 1] = h / 2.0 - 0.125;
        if pp == 2 {
            params[1] = first.params[0] * 1.01;
        }
        for (k, p) in params.iter_mut().enumerate().skip(pp + 2) {
            *p = 0.01 / (k as f64) * if k % 2 == 0 { 1.0 } else { -1.0 };
        }
        recon.cameras.insert(i as u32 + 1, Camera::new(model, first.width, first.height, params).unwrap());
    }
    for (n, image) in recon.images.values_mut().enumerate() {
        image.camera_id = (n % CameraModel::ALL.len()) as u32 + 1;
        image.keypoints.push(Keypoint { xy: Vector2::new(12.5, 7.25), point3d_id: None });
    }
    for point in recon.points3d.values_mut() {
        point.error = 0.5 + point.xyz.x.abs();
    }
    recon.check().unwrap();
    recon
}

fn assert_same_numbers(ours: &Reconstruction, colmaps: &Reconstruction, via: &str) {
    assert_eq!(ours.cameras, colmaps.cameras, "{via}: cameras differ");
    assert_eq!(ours.points3d.len(), colmaps.points3d.len(), "{via}: point count");
    for (id, point) in &ours.points3d {
        let theirs = &colmaps.points3d[id];
        assert_eq!((point.xyz, point.rgb, point.error), (theirs.xyz, theirs.rgb, theirs.error), "{via}: point {id}");
        let mut a = point.track.iter().map(|e| (e.image_id, e.point2d_idx)).collect::<Vec<_>>();
        let mut b = theirs.track.iter().map(|e| (e.image_id, e.point2d_idx)).collect::<Vec<_>>();
        a.sort();
        b.sort();
        assert_eq!(a, b, "{via}: track of point {id}");
    }
    assert_eq!(ours.images.len(), colmaps.images.len(), "{via}: image count");
    for (id, image) in &ours.images {
        let theirs = &colmaps.images[id];
        assert_eq!((&image.name, image.camera_id), (&theirs.name, theirs.camera_id), "{via}: image {id}");
        assert_eq!(image.keypoints, theirs.keypoints, "{via}: keypoints of image {id}");
        assert_eq!(
            image.cam_from_world.translation, theirs.cam_from_world.translation,
            "{via}: translation of image {id}"
        );
        for (q, r) in image.cam_from_world.wxyz().iter().zip(theirs.cam_from_world.wxyz()) {
            assert!((q - r).abs() <= QUATERNION_TOL, "{via}: quaternion of image {id}: {q} vs {r}");
        }
    }
}

#[test]
fn colmap_reads_our_text_and_binary_models_and_gives_back_the_same_numbers() {
    colmap_binary();
    let recon = model();
    let root = temp_dir("roundtrip");
    for (format, label) in [(ModelFormat::Text, "TXT -> TXT"), (ModelFormat::Binary, "BIN -> TXT")] {
        let ours = root.join(format!("{format:?}-ours"));
        let theirs = root.join(format!("{format:?}-colmap"));
        write_model_dir(&recon, &ours, format).unwrap();
        convert_to_text(&ours, &theirs);
        assert!(theirs.join("cameras.txt").is_file(), "{label}: colmap wrote no cameras.txt");
        let back = read_model_dir(&theirs).unwrap();
        assert_same_numbers(&recon, &back, label);
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn we_read_the_binary_models_and_ply_clouds_colmap_writes() {
    colmap_binary();
    let recon = model();
    let root = temp_dir("theirs");
    let ours = root.join("ours");
    write_model_dir(&recon, &ours, ModelFormat::Text).unwrap();
    let theirs_bin = root.join("colmap-bin");
    convert(&ours, &theirs_bin, "BIN");
    assert!(theirs_bin.join("images.bin").is_file(), "colmap wrote no images.bin");
    assert_same_numbers(&recon, &read_model_dir(&theirs_bin).unwrap(), "TXT -> BIN");

    // COLMAP's PLY export (float xyz, float normals, uchar rgb) through our reader.
    let ply_path = root.join("points.ply");
    convert(&ours, &ply_path, "PLY");
    let bytes = std::fs::read(&ply_path).unwrap();
    let cloud = read_ply("points.ply", &bytes).unwrap();
    let expected = points_of(&recon);
    assert_eq!(cloud.len(), expected.len());
    let mut a: Vec<_> = cloud.iter().map(|p| (p.xyz.map(f32::to_bits), p.rgb)).collect();
    let mut b: Vec<_> = expected.iter().map(|p| (p.xyz.map(f32::to_bits), p.rgb)).collect();
    a.sort();
    b.sort();
    assert_eq!(a, b, "COLMAP's PLY holds our points at f32");
    let _ = std::fs::remove_dir_all(&root);
}
