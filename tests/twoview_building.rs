//! The two-view pipeline on real data: building-p3 (six GoPro images, fisheye
//! undistorted, with given SIFT matches and K). For images 1 and 2: F by
//! RANSAC, E = K^T F K, the relative pose by cheirality, linear then
//! nonlinear triangulation; then image 3 registered by DLT PnP in RANSAC and
//! refined. Each stage prints its mean reprojection error in pixels (run with
//! `--nocapture`) and is bounded. Course reports for the same pipeline list
//! 211 / 138 px (linear / nonlinear triangulation) and 5102 / 4518 px
//! (linear / nonlinear PnP); correct geometry gives about a pixel.
//! Then a bundle adjustment over the three views (the course reports 732 px).

use instant3d::estimators::fundamental::FundamentalEightPoint;
use instant3d::estimators::pnp::{estimate_absolute_pose, AbsolutePoseOptions, PointObservation};
use instant3d::estimators::relative_pose::{pose_from_essential, refine_relative_pose};
use instant3d::estimators::two_view::{estimate_two_view_geometry, TwoViewConfiguration, TwoViewOptions};
use instant3d::estimators::{essential::project_to_essential, ransac, Correspondence, RansacOptions};
use instant3d::geometry::reconstruction::Keypoint as ReconKeypoint;
use instant3d::geometry::triangulation::{depth, project, triangulate_dlt, triangulate_nonlinear};
use instant3d::geometry::{Camera, CameraModel, Image, Point3D, Reconstruction, Rigid3, TrackElement};
use instant3d::sfm::bundle_adjustment::{bundle_adjust, BundleAdjustmentConfig, BundleAdjustmentOptions};
use nalgebra::{Isometry3, Matrix3, Matrix3x4, Point3, Vector2, Vector3};
use std::path::PathBuf;

fn data_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/building-p3");
    assert!(
        dir.join("matching1.txt").is_file() && dir.join("calibration.txt").is_file(),
        "building-p3 data missing: expected {} (matching1.txt, calibration.txt); see ../shared/data/README.md",
        dir.display()
    );
    dir
}

/// `K = [a b c; d e f; g h i]` as written in calibration.txt.
fn read_calibration(text: &str) -> Matrix3<f64> {
    let numbers: Vec<f64> = text
        .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e'))
        .filter_map(|t| t.parse().ok())
        .collect();
    assert_eq!(numbers.len(), 9, "calibration.txt: expected 9 numbers, got {numbers:?}");
    Matrix3::from_row_slice(&numbers)
}

/// One row of matchingI.txt: a feature of image I and its matches in later images.
struct Track {
    point: Vector2<f64>,
    matches: Vec<(usize, Vector2<f64>)>,
}

impl Track {
    fn in_image(&self, image: usize) -> Option<Vector2<f64>> {
        self.matches.iter().find(|(i, _)| *i == image).map(|(_, p)| *p)
    }
}

/// Rows: `n r g b u v (id u v) x (n - 1)`; the first line is `nFeatures: N`.
fn read_matches(text: &str) -> Vec<Track> {
    text.lines()
        .skip(1)
        .filter_map(|line| {
            let v: Vec<f64> = line.split_whitespace().filter_map(|t| t.parse().ok()).collect();
            let n = *v.first()? as usize;
            if n < 1 || v.len() < 6 + 3 * (n - 1) {
                return None;
            }
            let matches =
                (0..n - 1).map(|k| (v[6 + 3 * k] as usize, Vector2::new(v[7 + 3 * k], v[8 + 3 * k]))).collect();
            Some(Track { point: Vector2::new(v[4], v[5]), matches })
        })
        .collect()
}

fn normalise(k_inv: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    let q = k_inv * p.push(1.0);
    Vector2::new(q.x / q.z, q.y / q.z)
}

fn image_from_world(k: &Matrix3<f64>, cam_from_world: &Isometry3<f64>) -> Matrix3x4<f64> {
    k * cam_from_world.to_homogeneous().fixed_view::<3, 4>(0, 0)
}

fn mean_error(errors: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = errors.fold((0.0, 0usize), |(s, n), e| (s + e, n + 1));
    sum / n.max(1) as f64
}

/// Inlier threshold for F (Sampson distance), pixels. The matches are SIFT
/// keypoints (~0.5 px localisation) on fisheye-undistorted images whose
/// residual distortion adds a few tenths; 1.5 px keeps that population
/// (~89 % of the matches) and cuts the wrong ones.
const MAX_ERROR_PX: f64 = 1.5;

/// Inlier threshold for PnP (reprojection error), pixels. Wider than for F
/// because the 3D points carry the two-view structure's depth error: images
/// 1 and 2 move mostly forward (median triangulation angle ~2.6 deg), so a
/// point's depth is uncertain by a few per cent and image 3, about twice as
/// far along, sees that as 1-3 px. Only bundle adjustment removes it; at
/// 3 px about 60 % of the 2D-3D matches are kept.
const MAX_ERROR_PNP_PX: f64 = 3.0;

/// Bounds on the mean reprojection error per stage, pixels.
/// Triangulation: inliers are cut at 1.5 px Sampson distance, so a correct
/// pose and triangulation give about half that; the bound is 1.0 px.
/// PnP: inliers are cut at 3 px and the structure error above spreads them
/// over that range; the mean sits at ~1.5 px, bounded at 2.0 px.
/// The course figures (211, 138, 5102, 4518 px) miss these by two to three
/// orders of magnitude.
/// The two pose routes share the data but not the solver, threshold or
/// inlier set; on ~1200 matches their refined poses should agree to a
/// fraction of a degree. 1 degree allows for the forward motion, along
/// which the translation direction is least constrained.
const MAX_POSE_GAP_DEG: f64 = 1.0;

const MAX_MEAN_ERROR_TRIANGULATION_PX: f64 = 1.0;
const MAX_MEAN_ERROR_PNP_PX: f64 = 2.0;

#[test]
fn building_p3_two_view_then_pnp() {
    let dir = data_dir();
    let k = read_calibration(&std::fs::read_to_string(dir.join("calibration.txt")).expect("calibration.txt"));
    let k_inv = k.try_inverse().expect("K is invertible");
    let tracks = read_matches(&std::fs::read_to_string(dir.join("matching1.txt")).expect("matching1.txt"));

    // Image 1 <-> 2 matches, without exact duplicates (the file repeats a
    // feature when SIFT found two orientations for it).
    let mut pairs: Vec<(usize, Correspondence)> = Vec::new();
    for (t, track) in tracks.iter().enumerate() {
        if let Some(x2) = track.in_image(2) {
            let c = Correspondence::new(track.point, x2);
            if !pairs.iter().any(|(_, o)| *o == c) {
                pairs.push((t, c));
            }
        }
    }
    let pixels: Vec<Correspondence> = pairs.iter().map(|(_, c)| *c).collect();
    println!("images 1-2: {} matches", pixels.len());
    assert!(pixels.len() > 100, "expected hundreds of 1-2 matches, got {}", pixels.len());

    // F by RANSAC (pixels, Sampson).
    let opts = RansacOptions { max_error: MAX_ERROR_PX, ..Default::default() };
    let f = ransac(&FundamentalEightPoint, &pixels, &opts).expect("F for images 1-2");
    println!(
        "F: {} of {} inliers after {} iterations ({} local optimisations)",
        f.num_inliers,
        pixels.len(),
        f.iterations,
        f.local_optimisations
    );
    assert!(f.num_inliers as f64 > 0.5 * pixels.len() as f64, "F: only {} inliers", f.num_inliers);

    // E from F and K, then the pose by cheirality.
    let e = project_to_essential(&(k.transpose() * f.model * k)).expect("E from F");
    let normalised: Vec<Correspondence> =
        pixels.iter().map(|c| Correspondence::new(normalise(&k_inv, &c.x1), normalise(&k_inv, &c.x2))).collect();
    let pose = pose_from_essential(&e, &normalised, Some(&f.inlier_mask)).expect("a pose from E");
    println!("pose: {} of {} inliers in front of both cameras", pose.num_in_front, f.num_inliers);
    assert!(pose.num_in_front as f64 > 0.9 * f.num_inliers as f64);
    let refined = refine_relative_pose(&pose.cam2_from_cam1, &normalised, Some(&f.inlier_mask));
    println!(
        "relative pose refinement: RMS Sampson {:.3} px -> {:.3} px",
        refined.initial_rms * k[(0, 0)],
        refined.final_rms * k[(0, 0)]
    );
    let cam2_from_world = refined.cam2_from_cam1;
    let p1 = image_from_world(&k, &Isometry3::identity());
    let p2 = image_from_world(&k, &cam2_from_world);

    // The verifier agrees that this pair can start a reconstruction.
    let two_view = estimate_two_view_geometry(
        &pixels.iter().map(|c| c.x1).collect::<Vec<_>>(),
        &pixels.iter().map(|c| c.x2).collect::<Vec<_>>(),
        Some((&k, &k)),
        &TwoViewOptions::default(),
    )
    .expect("valid options");
    println!(
        "two-view verification: {:?}, inliers E {} F {} H {}, median triangulation angle {:.2} deg",
        two_view.configuration,
        two_view.num_inliers_e,
        two_view.num_inliers_f,
        two_view.num_inliers_h,
        two_view.median_triangulation_angle_deg.unwrap_or(f64::NAN)
    );
    assert_eq!(two_view.configuration, TwoViewConfiguration::Calibrated);
    assert!(two_view.can_initialise(&TwoViewOptions::default()));
    // Two independent routes to the pose (F then E at 1.5 px; 5-point E at
    // 4 px), both refined, must agree.
    let five_point_pose = two_view.cam2_from_cam1.expect("a pose from the verifier");
    let rotation_gap = five_point_pose.rotation.angle_to(&cam2_from_world.rotation).to_degrees();
    let direction_gap = five_point_pose
        .translation
        .vector
        .normalize()
        .dot(&cam2_from_world.translation.vector.normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    println!(
        "F->E pose vs 5-point pose: rotation {rotation_gap:.3} deg, translation direction {direction_gap:.3} deg apart"
    );
    assert!(rotation_gap < MAX_POSE_GAP_DEG && direction_gap < MAX_POSE_GAP_DEG, "the two poses disagree");

    // Linear, then nonlinear triangulation of F's inliers that land in front.
    let mut points: Vec<(usize, Vector3<f64>, Vector3<f64>, Correspondence)> = Vec::new();
    for (((t, c), inlier), _) in pairs.iter().zip(&f.inlier_mask).zip(&normalised) {
        if !inlier {
            continue;
        }
        let Some(linear) = triangulate_dlt(&[p1, p2], &[c.x1, c.x2]) else {
            continue;
        };
        if !(depth(&p1, &linear) > 0.0 && depth(&p2, &linear) > 0.0) {
            continue;
        }
        let Some(nonlinear) = triangulate_nonlinear(&[p1, p2], &[c.x1, c.x2], &linear) else {
            continue;
        };
        points.push((*t, linear, nonlinear, *c));
    }
    let reprojection = |x: &Vector3<f64>, c: &Correspondence| {
        let e1 = project(&p1, x).map_or(f64::INFINITY, |q| (q - c.x1).norm());
        let e2 = project(&p2, x).map_or(f64::INFINITY, |q| (q - c.x2).norm());
        (e1 + e2) / 2.0
    };
    let linear_error = mean_error(points.iter().map(|(_, x, _, c)| reprojection(x, c)));
    let nonlinear_error = mean_error(points.iter().map(|(_, _, x, c)| reprojection(x, c)));
    println!("linear triangulation: {} points, mean reprojection error {linear_error:.3} px", points.len());
    println!("nonlinear triangulation: mean reprojection error {nonlinear_error:.3} px");
    assert!(linear_error < MAX_MEAN_ERROR_TRIANGULATION_PX, "linear triangulation: {linear_error} px");
    assert!(nonlinear_error < MAX_MEAN_ERROR_TRIANGULATION_PX, "nonlinear triangulation: {nonlinear_error} px");
    assert!(nonlinear_error <= linear_error + 1e-9, "nonlinear refinement made the error worse");

    // Image 3: the triangulated points whose track reaches image 3.
    let observations: Vec<(PointObservation, Vector2<f64>)> = points
        .iter()
        .filter_map(|(t, _, x, _)| {
            let x3 = tracks[*t].in_image(3)?;
            Some((PointObservation { point_world: *x, point_image: normalise(&k_inv, &x3) }, x3))
        })
        .collect();
    println!("image 3: {} 2D-3D correspondences", observations.len());
    assert!(observations.len() >= 30, "too few 2D-3D correspondences for image 3: {}", observations.len());
    let samples: Vec<PointObservation> = observations.iter().map(|(o, _)| *o).collect();
    let pnp_opts = AbsolutePoseOptions {
        ransac: RansacOptions { max_error: MAX_ERROR_PNP_PX / k[(0, 0)], ..Default::default() },
        ..Default::default()
    };
    let pnp = estimate_absolute_pose(&samples, &pnp_opts).expect("PnP for image 3");
    let pixel_error = |cam3_from_world: &Isometry3<f64>, mask: &[bool]| {
        let p3 = image_from_world(&k, cam3_from_world);
        mean_error(
            observations
                .iter()
                .zip(mask)
                .filter(|(_, m)| **m)
                .map(|((o, x3), _)| project(&p3, &o.point_world).map_or(f64::INFINITY, |q| (q - x3).norm())),
        )
    };
    let linear_pnp_error = pixel_error(&pnp.linear.model, &pnp.linear.inlier_mask);
    let nonlinear_pnp_error = pixel_error(&pnp.cam_from_world, &pnp.inlier_mask);
    let nonlinear_on_linear_inliers = pixel_error(&pnp.cam_from_world, &pnp.linear.inlier_mask);
    println!(
        "linear PnP: {} of {} inliers ({} iterations), mean reprojection error {linear_pnp_error:.3} px",
        pnp.linear.num_inliers,
        samples.len(),
        pnp.linear.iterations
    );
    println!(
        "nonlinear PnP: {} inliers, mean reprojection error {nonlinear_pnp_error:.3} px \
         ({nonlinear_on_linear_inliers:.3} px on the linear stage's inliers)",
        pnp.num_inliers
    );
    assert!(pnp.num_inliers as f64 > 0.5 * samples.len() as f64, "PnP: only {} inliers", pnp.num_inliers);
    assert!(linear_pnp_error < MAX_MEAN_ERROR_PNP_PX, "linear PnP: {linear_pnp_error} px");
    assert!(nonlinear_pnp_error < MAX_MEAN_ERROR_PNP_PX, "nonlinear PnP: {nonlinear_pnp_error} px");
    assert!(nonlinear_on_linear_inliers <= linear_pnp_error + 1e-9, "refinement made image 3 worse");

    // With image 3 registered, re-triangulate its inlier tracks over all
    // three views (DLT over n views, then nonlinear): a consistent
    // three-view geometry fits them at the two-view level again, which
    // shows that PnP's residuals are the two-view structure's depth error.
    let p3 = image_from_world(&k, &pnp.cam_from_world);
    let three_view: Vec<f64> = points
        .iter()
        .filter_map(|(t, _, _, c)| {
            let x3 = tracks[*t].in_image(3)?;
            Some((c, x3))
        })
        .zip(&pnp.inlier_mask)
        .filter(|(_, m)| **m)
        .filter_map(|((c, x3), _)| {
            let views = [p1, p2, p3];
            let obs = [c.x1, c.x2, x3];
            let linear = triangulate_dlt(&views, &obs)?;
            let x = triangulate_nonlinear(&views, &obs, &linear)?;
            let errors = views.iter().zip(&obs).map(|(p, o)| project(p, &x).map_or(f64::INFINITY, |q| (q - o).norm()));
            Some(errors.sum::<f64>() / 3.0)
        })
        .collect();
    let three_view_error = mean_error(three_view.iter().copied());
    println!(
        "three-view triangulation of image 3's inliers: {} points, mean reprojection error {three_view_error:.3} px",
        three_view.len()
    );
    assert_eq!(three_view.len(), pnp.num_inliers);
    assert!(three_view_error < MAX_MEAN_ERROR_TRIANGULATION_PX, "three-view triangulation: {three_view_error} px");

    // Bundle adjustment over the three views: every point with its
    // observations in images 1 and 2, and in image 3 where PnP kept it.
    let mut inlier_in_three = pnp.inlier_mask.iter();
    let mut recon = Reconstruction::default();
    let camera = Camera::new(CameraModel::Pinhole, 1280, 960, vec![k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]])
        .expect("K is a valid PINHOLE camera");
    recon.cameras.insert(1, camera);
    for (id, pose) in [(1u32, Isometry3::identity()), (2, cam2_from_world), (3, pnp.cam_from_world)] {
        let cam_from_world = Rigid3 { rotation: pose.rotation, translation: pose.translation.vector };
        recon
            .images
            .insert(id, Image { name: format!("image{id}"), camera_id: 1, cam_from_world, keypoints: Vec::new() });
    }
    for (point_id, (t, _, xyz, c)) in points.iter().enumerate() {
        let mut observations = vec![(1u32, c.x1), (2, c.x2)];
        if let Some(x3) = tracks[*t].in_image(3) {
            if *inlier_in_three.next().expect("one mask entry per image-3 observation") {
                observations.push((3, x3));
            }
        }
        let mut track = Vec::new();
        for (image_id, xy) in observations {
            let image = recon.images.get_mut(&image_id).expect("inserted above");
            track.push(TrackElement { image_id, point2d_idx: image.keypoints.len() as u32 });
            image.keypoints.push(ReconKeypoint { xy, point3d_id: Some(point_id as u64) });
        }
        recon.points3d.insert(point_id as u64, Point3D { xyz: *xyz, rgb: [0, 0, 0], error: 0.0, track });
    }
    let config = BundleAdjustmentConfig::global(&recon, 1, 2);
    let ba = bundle_adjust(&mut recon, &config, &BundleAdjustmentOptions::default()).expect("bundle adjustment runs");
    println!(
        "bundle adjustment (3 views, {} points, {} residuals, {} iterations): mean reprojection error {:.3} px -> {:.3} px",
        recon.points3d.len(),
        ba.num_residuals,
        ba.iterations,
        ba.initial_mean_reprojection_error,
        ba.final_mean_reprojection_error
    );
    assert!(
        ba.final_mean_reprojection_error < MAX_MEAN_ERROR_TRIANGULATION_PX,
        "after BA: {} px",
        ba.final_mean_reprojection_error
    );
    assert!(ba.final_mean_reprojection_error <= ba.initial_mean_reprojection_error + 1e-9, "BA made it worse");

    let c2 = cam2_from_world.inverse() * Point3::origin();
    let c3 = pnp.cam_from_world.inverse() * Point3::origin();
    println!("camera centres in camera 1's frame (|c2| = 1): c2 = {:.3?}, c3 = {:.3?}", c2.coords, c3.coords);
}
