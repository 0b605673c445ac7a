//! The ground-truth readers on the real files in ../shared/data: lego's
//! focal length, the temple's camera ring, the fox's transforms.json. A
//! missing dataset fails the test, naming the path.

use std::path::PathBuf;

use instant3d::io::ground_truth::{middlebury_reconstruction, read_middlebury_par, read_nerf_synthetic};
use instant3d::io::transforms_json::{read_transforms_json, reconstruction_from_transforms};
use nalgebra::{DMatrix, Vector3};

/// lego: 0.5 * 400 / tan(0.5 * 0.6911112070083618) = 555.5555 px.
const LEGO_FOCAL_PX: f64 = 555.5555;
const LEGO_FOCAL_TOL_PX: f64 = 0.01;
/// The gantry's measured camera centres lie on a ring: observed within
/// 0.16 % of the radius off the fitted plane and 0.02 % off the circle; a
/// wrong centre formula (e.g. -t instead of -R^T t) is off by tens of percent.
const RING_REL_TOL: f64 = 0.005;

fn data_path(relative: &str) -> PathBuf {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(relative);
    assert!(
        path.exists(),
        "test data missing: {} (the real datasets live in ../shared/data beside the project)",
        path.display()
    );
    path
}

fn read_text(relative: &str) -> String {
    let path = data_path(relative);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

#[test]
fn lego_focal_is_555_6_px_and_cameras_look_at_the_object() {
    let recon =
        read_nerf_synthetic("transforms_train.json", &read_text("lego-400/transforms_train.json"), 400).unwrap();
    assert_eq!(recon.images.len(), 100);
    assert_eq!(recon.cameras.len(), 1, "all lego frames share one camera");
    let camera = &recon.cameras[&1];
    assert!((camera.focal_px() - LEGO_FOCAL_PX).abs() < LEGO_FOCAL_TOL_PX, "focal {}", camera.focal_px());
    assert_eq!((camera.width, camera.height), (400, 400));
    for image in recon.images.values() {
        assert!(data_path(&format!("lego-400/{}", image.name)).is_file(), "{} listed but not found", image.name);
        // Cameras sit on a sphere of radius ~4 around the origin and the
        // object (at the origin) is in front of each and projects near the centre.
        let origin_cam = image.cam_from_world.transform_point(&Vector3::zeros());
        assert!((image.centre_in_world().norm() - 4.03).abs() < 0.05, "{}", image.centre_in_world().norm());
        let pixel = camera.img_from_cam(&origin_cam).expect("origin behind the camera: axes flipped?");
        assert!((pixel - camera.principal_point()).norm() < 5.0, "{} projects the origin to {pixel}", image.name);
    }
}

#[test]
fn temple_camera_centres_lie_on_a_ring() {
    let views = read_middlebury_par("templeR_par.txt", &read_text("temple-ring/templeR_par.txt")).unwrap();
    assert_eq!(views.len(), 47);
    let recon = middlebury_reconstruction(&views, 640, 480);
    assert_eq!(recon.cameras.len(), 1, "one K for every temple view");
    let centres: Vec<Vector3<f64>> = recon.images.values().map(|i| i.centre_in_world()).collect();
    let mean = centres.iter().sum::<Vector3<f64>>() / centres.len() as f64;

    // Plane: the normal is the direction of least spread.
    let spread = DMatrix::from_fn(centres.len(), 3, |r, c| centres[r][c] - mean[c]);
    let svd = spread.svd(false, true);
    let v_t = svd.v_t.unwrap();
    let (axis_of, order) = {
        let mut order = [0usize, 1, 2];
        order.sort_by(|a, b| svd.singular_values[*b].partial_cmp(&svd.singular_values[*a]).unwrap());
        (|i: usize| Vector3::new(v_t[(i, 0)], v_t[(i, 1)], v_t[(i, 2)]), order)
    };
    let (u_axis, v_axis, normal) = (axis_of(order[0]), axis_of(order[1]), axis_of(order[2]));

    // Circle in the plane, least squares on x^2 + y^2 + D x + E y + F = 0.
    let planar: Vec<(f64, f64)> = centres.iter().map(|c| ((c - mean).dot(&u_axis), (c - mean).dot(&v_axis))).collect();
    let a = DMatrix::from_fn(planar.len(), 3, |r, c| [planar[r].0, planar[r].1, 1.0][c]);
    let b = nalgebra::DVector::from_iterator(planar.len(), planar.iter().map(|(x, y)| -(x * x + y * y)));
    let sol = a.svd(true, true).solve(&b, 1e-12).unwrap();
    let (cx, cy) = (-sol[0] / 2.0, -sol[1] / 2.0);
    let radius = (cx * cx + cy * cy - sol[2]).sqrt();

    let out_of_plane = centres.iter().map(|c| (c - mean).dot(&normal).abs()).fold(0.0, f64::max);
    let off_circle =
        planar.iter().map(|(x, y)| (((x - cx).powi(2) + (y - cy).powi(2)).sqrt() - radius).abs()).fold(0.0, f64::max);
    println!("temple ring: radius {radius:.4}, max out of plane {out_of_plane:.2e}, max off circle {off_circle:.2e}");
    assert!(radius > 0.3 && radius < 1.0, "radius {radius}");
    assert!(out_of_plane < RING_REL_TOL * radius, "out of plane by {out_of_plane}, radius {radius}");
    assert!(off_circle < RING_REL_TOL * radius, "off the circle by {off_circle}, radius {radius}");
    // And every camera looks roughly at the ring's centre (the temple).
    let centre_world = mean + u_axis * cx + v_axis * cy;
    for image in recon.images.values() {
        let in_cam = image.cam_from_world.transform_point(&centre_world);
        assert!(in_cam.z > 0.0 && in_cam.xy().norm() / in_cam.z < 0.2, "{} does not face the ring centre", image.name);
    }
}

#[test]
fn fox_transforms_json_reads_with_its_distortion() {
    let dataset = read_transforms_json("transforms.json", &read_text("fox/transforms.json"), None).unwrap();
    assert_eq!(dataset.frames.len(), 67);
    let k = dataset.frames[0].intrinsics;
    assert_eq!((k.w, k.h, k.fl_x, k.k1), (1080, 1920, 1375.52, 0.0578421));
    let recon = reconstruction_from_transforms(&dataset, "");
    assert_eq!(recon.cameras.len(), 1);
    assert_eq!(recon.cameras[&1].model.name(), "OPENCV");
    let present = recon.images.values().filter(|i| data_path("fox").join(&i.name).is_file()).count();
    assert_eq!(present, 50, "the fox folder holds 50 of the 67 listed images");
}
