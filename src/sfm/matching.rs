//! The per-pair stage: match the descriptors of each listed image pair and
//! verify the matches with the two-view geometry, keeping the inliers. The
//! pair list is an input, so the strategy that picks pairs (exhaustive here
//! for now, vocabulary trees or sequential elsewhere) stays separate.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector2};

use crate::error::{Error, Result};
use crate::estimators::two_view::{estimate_two_view_geometry, TwoViewGeometry, TwoViewOptions};
use crate::features::matching::{match_descriptors, MatchOptions};
use crate::geometry::reconstruction::{CameraId, ImageId};
use crate::geometry::Camera;

use super::tracks::ImagePairMatches;

/// One image's features as the matcher needs them.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageFeatures {
    pub camera_id: CameraId,
    /// Pixel positions (COLMAP convention), one per descriptor.
    pub keypoints: Vec<Vector2<f64>>,
    /// `DESCRIPTOR_LEN` bytes per keypoint.
    pub descriptors: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct PairMatchingOptions {
    pub matching: MatchOptions,
    pub two_view: TwoViewOptions,
}

/// A pair after verification: the inlier matches and the geometry.
#[derive(Debug, Clone)]
pub struct VerifiedPair {
    pub image_id1: ImageId,
    pub image_id2: ImageId,
    pub num_raw_matches: usize,
    /// Keypoint indices of the inliers of the geometry's model.
    pub inlier_matches: Vec<(u32, u32)>,
    pub geometry: TwoViewGeometry,
}

impl VerifiedPair {
    pub fn as_pair_matches(&self) -> ImagePairMatches {
        ImagePairMatches { image_id1: self.image_id1, image_id2: self.image_id2, matches: self.inlier_matches.clone() }
    }
}

/// Every unordered pair of `image_ids`, in order.
pub fn exhaustive_pairs(image_ids: &[ImageId]) -> Vec<(ImageId, ImageId)> {
    crate::features::pairs::exhaustive(image_ids.len())
        .into_iter()
        .map(|(a, b)| (image_ids[a as usize], image_ids[b as usize]))
        .collect()
}

/// Undistorted pixel (the pinhole K applied to the normalised point), so the
/// two-view estimators, which know only K, see lens distortion removed.
fn ideal_pixel(camera: &Camera, pixel: &Vector2<f64>) -> Vector2<f64> {
    let k: Matrix3<f64> = camera.calibration_matrix();
    let n = camera.cam_from_img(pixel);
    Vector2::new(k[(0, 0)] * n.x + k[(0, 2)], k[(1, 1)] * n.y + k[(1, 2)])
}

/// Verifies candidate matches (keypoint indices) between two images.
pub fn verify_matches(
    camera1: &Camera,
    keypoints1: &[Vector2<f64>],
    camera2: &Camera,
    keypoints2: &[Vector2<f64>],
    matches: &[(u32, u32)],
    options: &TwoViewOptions,
) -> Result<(Vec<(u32, u32)>, TwoViewGeometry)> {
    let mut points1 = Vec::with_capacity(matches.len());
    let mut points2 = Vec::with_capacity(matches.len());
    for &(a, b) in matches {
        let (Some(p1), Some(p2)) = (keypoints1.get(a as usize), keypoints2.get(b as usize)) else {
            return Err(Error::InvalidInput {
                detail: format!("match ({a}, {b}) names a keypoint that does not exist"),
            });
        };
        points1.push(ideal_pixel(camera1, p1));
        points2.push(ideal_pixel(camera2, p2));
    }
    let (k1, k2) = (camera1.calibration_matrix(), camera2.calibration_matrix());
    let geometry = estimate_two_view_geometry(&points1, &points2, Some((&k1, &k2)), options)?;
    let inliers = matches.iter().zip(&geometry.inlier_mask).filter(|(_, inlier)| **inlier).map(|(m, _)| *m).collect();
    Ok((inliers, geometry))
}

/// Matches and verifies every listed pair; pairs naming unknown images are
/// an error, pairs with too few matches come back with no inliers.
pub fn match_and_verify(
    cameras: &BTreeMap<CameraId, Camera>,
    images: &BTreeMap<ImageId, ImageFeatures>,
    pairs: &[(ImageId, ImageId)],
    options: &PairMatchingOptions,
) -> Result<Vec<VerifiedPair>> {
    let mut out = Vec::with_capacity(pairs.len());
    for &(id1, id2) in pairs {
        let missing = |id: ImageId| Error::InvalidInput {
            detail: format!("pair ({id1}, {id2}) names image {id}, which has no features"),
        };
        let image1 = images.get(&id1).ok_or_else(|| missing(id1))?;
        let image2 = images.get(&id2).ok_or_else(|| missing(id2))?;
        let camera_of = |image: &ImageFeatures| {
            cameras
                .get(&image.camera_id)
                .ok_or_else(|| Error::InvalidInput { detail: format!("camera {} is missing", image.camera_id) })
        };
        let (camera1, camera2) = (camera_of(image1)?, camera_of(image2)?);
        let raw = match_descriptors(&image1.descriptors, &image2.descriptors, &options.matching);
        let (inlier_matches, geometry) =
            verify_matches(camera1, &image1.keypoints, camera2, &image2.keypoints, &raw, &options.two_view)?;
        out.push(VerifiedPair { image_id1: id1, image_id2: id2, num_raw_matches: raw.len(), inlier_matches, geometry });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exhaustive_pairs_lists_each_unordered_pair_once() {
        assert_eq!(exhaustive_pairs(&[1, 2, 3]), vec![(1, 2), (1, 3), (2, 3)]);
        assert!(exhaustive_pairs(&[4]).is_empty());
    }

    #[test]
    fn unknown_images_and_keypoints_are_errors() {
        let cameras: BTreeMap<CameraId, Camera> = [(1, Camera::simple_pinhole(100.0, 64, 48))].into_iter().collect();
        let images: BTreeMap<ImageId, ImageFeatures> =
            [(1, ImageFeatures { camera_id: 1, keypoints: vec![], descriptors: vec![] })].into_iter().collect();
        assert!(match_and_verify(&cameras, &images, &[(1, 2)], &PairMatchingOptions::default()).is_err());
        let camera = &cameras[&1];
        assert!(verify_matches(camera, &[], camera, &[], &[(0, 0)], &TwoViewOptions::default()).is_err());
    }
}
