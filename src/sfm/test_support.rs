//! Scenes for the tests of self-calibration and of the sanity checks: any
//! camera poses and points, projected by a true camera with noise, every
//! pair's shared points as candidate matches, verified (as real matches are)
//! with the camera the mapper is told about, which may be wrong.

use std::collections::BTreeMap;

use nalgebra::{UnitQuaternion, Vector2, Vector3};

use super::mapper::MapperImage;
use super::matching::{verify_matches, VerifiedPair};
use crate::estimators::two_view::TwoViewOptions;
use crate::geometry::reconstruction::{CameraId, ImageId};
use crate::geometry::{look_at, Camera, Image, Keypoint, Reconstruction, Rigid3};
use crate::synthetic::Rng;

pub struct TestScene {
    /// True poses (and the true camera) for scoring.
    pub truth: Reconstruction,
    /// The camera the mapper is given.
    pub cameras: BTreeMap<CameraId, Camera>,
    pub images: BTreeMap<ImageId, MapperImage>,
    pub pairs: Vec<VerifiedPair>,
}

/// Pairs with fewer shared points are not verified.
const MIN_SHARED: usize = 30;

/// `eye` looking at `target`, turned by `roll` radians about its optical axis.
pub fn posed(eye: &Vector3<f64>, target: &Vector3<f64>, roll: f64) -> Rigid3 {
    let rotation = UnitQuaternion::from_scaled_axis(Vector3::z() * roll) * look_at(eye, target, &Vector3::z()).rotation;
    Rigid3::new(rotation, -(rotation * eye))
}

/// Projects `points` into each pose with `true_camera` (Gaussian noise of
/// `noise_px`), and verifies every pair with `given` (camera id 1).
pub fn build(
    true_camera: &Camera,
    given: &Camera,
    poses: &[Rigid3],
    points: &[Vector3<f64>],
    noise_px: f64,
    seed: u64,
) -> TestScene {
    let mut rng = Rng::new(seed);
    let mut truth = Reconstruction::new();
    truth.cameras.insert(1, true_camera.clone());
    let mut images = BTreeMap::new();
    // Per image: point index -> keypoint index.
    let mut seen: Vec<BTreeMap<usize, u32>> = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        let id = k as ImageId + 1;
        let mut keypoints = Vec::new();
        let mut index = BTreeMap::new();
        for (p, point) in points.iter().enumerate() {
            let Some(pixel) = true_camera.img_from_cam(&pose.transform_point(point)) else { continue };
            if pixel.x < 0.0
                || pixel.y < 0.0
                || pixel.x >= f64::from(true_camera.width)
                || pixel.y >= f64::from(true_camera.height)
            {
                continue;
            }
            index.insert(p, keypoints.len() as u32);
            keypoints.push(pixel + Vector2::new(rng.normal(), rng.normal()) * noise_px);
        }
        truth.images.insert(
            id,
            Image {
                name: format!("{id}.png"),
                camera_id: 1,
                cam_from_world: *pose,
                keypoints: keypoints.iter().map(|xy| Keypoint { xy: *xy, point3d_id: None }).collect(),
            },
        );
        images.insert(id, MapperImage { name: format!("{id}.png"), camera_id: 1, keypoints, colors: Vec::new() });
        seen.push(index);
    }
    let mut pairs = Vec::new();
    for a in 0..poses.len() {
        for b in a + 1..poses.len() {
            let matches: Vec<(u32, u32)> =
                seen[a].iter().filter_map(|(p, ka)| seen[b].get(p).map(|kb| (*ka, *kb))).collect();
            if matches.len() < MIN_SHARED {
                continue;
            }
            let (ia, ib) = (a as ImageId + 1, b as ImageId + 1);
            let (inlier_matches, geometry) = verify_matches(
                given,
                &images[&ia].keypoints,
                given,
                &images[&ib].keypoints,
                &matches,
                &TwoViewOptions::default(),
            )
            .unwrap();
            pairs.push(VerifiedPair {
                image_id1: ia,
                image_id2: ib,
                num_raw_matches: matches.len(),
                inlier_matches,
                geometry,
            });
        }
    }
    TestScene { truth, cameras: [(1, given.clone())].into_iter().collect(), images, pairs }
}
