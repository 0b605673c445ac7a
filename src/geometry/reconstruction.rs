//! The reconstruction model, shaped like COLMAP's so that its files map onto
//! it one to one: cameras (intrinsics), images (a pose, 2D keypoints, each
//! perhaps linked to a 3D point) and 3D points (position, colour, mean
//! reprojection error and the track of observations that see it). It lives
//! in `geometry` so that every layer above, SfM and the exporters alike, can
//! name it.

use std::collections::BTreeMap;

use nalgebra::{Vector2, Vector3};

use super::camera::Camera;
use super::rigid::Rigid3;
use crate::error::{Error, Result};

pub type CameraId = u32;
pub type ImageId = u32;
pub type Point3DId = u64;

/// One 2D feature of an image, perhaps an observation of a 3D point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    /// Pixel coordinates (COLMAP's convention: the top-left pixel's centre is (0.5, 0.5)).
    pub xy: Vector2<f64>,
    pub point3d_id: Option<Point3DId>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub name: String,
    pub camera_id: CameraId,
    pub cam_from_world: Rigid3,
    pub keypoints: Vec<Keypoint>,
}

impl Image {
    /// The camera centre in world coordinates.
    pub fn centre_in_world(&self) -> Vector3<f64> {
        self.cam_from_world.origin_of_target_in_source()
    }
}

/// An observation of a 3D point: keypoint `point2d_idx` of image `image_id`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackElement {
    pub image_id: ImageId,
    pub point2d_idx: u32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Point3D {
    pub xyz: Vector3<f64>,
    pub rgb: [u8; 3],
    /// Mean reprojection error in pixels (COLMAP writes -1 when unknown).
    pub error: f64,
    pub track: Vec<TrackElement>,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Reconstruction {
    pub cameras: BTreeMap<CameraId, Camera>,
    pub images: BTreeMap<ImageId, Image>,
    pub points3d: BTreeMap<Point3DId, Point3D>,
}

impl Reconstruction {
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of keypoints linked to a 3D point, over all images.
    pub fn num_observations(&self) -> usize {
        self.images.values().flat_map(|image| &image.keypoints).filter(|k| k.point3d_id.is_some()).count()
    }

    /// Checks that every image names a camera, every track element names a
    /// keypoint that links back to its point, and every link has its track
    /// element. COLMAP assumes all of this when it reads a model.
    pub fn check(&self) -> Result<()> {
        let invalid =
            |detail: String| Err(Error::InvalidInput { detail: format!("inconsistent reconstruction: {detail}") });
        for (camera_id, camera) in &self.cameras {
            if let Err(e) = camera.check() {
                return invalid(format!("camera {camera_id}: {e}"));
            }
        }
        for (image_id, image) in &self.images {
            if !self.cameras.contains_key(&image.camera_id) {
                return invalid(format!("image {image_id} uses camera {} which does not exist", image.camera_id));
            }
            let pose = &image.cam_from_world;
            let q = pose.rotation.quaternion();
            if !(q.coords.iter().all(|v| v.is_finite())
                && (q.norm() - 1.0).abs() < 1e-6
                && pose.translation.iter().all(|v| v.is_finite()))
            {
                return invalid(format!("image {image_id} has pose {:?} / {:?}: a rotation needs a non-zero, finite quaternion and a finite translation", pose.wxyz(), pose.translation.as_slice()));
            }
            if let Some((idx, k)) =
                image.keypoints.iter().enumerate().find(|(_, k)| !k.xy.iter().all(|v| v.is_finite()))
            {
                return invalid(format!(
                    "keypoint {idx} of image {image_id} is at {:?}, not a finite position",
                    k.xy.as_slice()
                ));
            }
            for (idx, keypoint) in image.keypoints.iter().enumerate() {
                if let Some(point_id) = keypoint.point3d_id {
                    let linked = self.points3d.get(&point_id).is_some_and(|point| {
                        point.track.iter().any(|el| el.image_id == *image_id && el.point2d_idx as usize == idx)
                    });
                    if !linked {
                        return invalid(format!(
                            "keypoint {idx} of image {image_id} names point {point_id}, whose track does not list it"
                        ));
                    }
                }
            }
        }
        for (point_id, point) in &self.points3d {
            if !(point.xyz.iter().all(|v| v.is_finite()) && point.error.is_finite()) {
                return invalid(format!(
                    "point {point_id} is at {:?} with error {}: both must be finite numbers",
                    point.xyz.as_slice(),
                    point.error
                ));
            }
            for el in &point.track {
                let keypoint =
                    self.images.get(&el.image_id).and_then(|image| image.keypoints.get(el.point2d_idx as usize));
                if keypoint.and_then(|k| k.point3d_id) != Some(*point_id) {
                    return invalid(format!(
                        "point {point_id} lists keypoint {} of image {} which does not link back",
                        el.point2d_idx, el.image_id
                    ));
                }
            }
        }
        Ok(())
    }

    /// Reprojection error in pixels of one observation, `None` behind the camera.
    pub fn reprojection_error(&self, image_id: ImageId, point2d_idx: usize, point3d_id: Point3DId) -> Option<f64> {
        let image = self.images.get(&image_id)?;
        let camera = self.cameras.get(&image.camera_id)?;
        let point = self.points3d.get(&point3d_id)?;
        let keypoint = image.keypoints.get(point2d_idx)?;
        let projected = camera.img_from_cam(&image.cam_from_world.transform_point(&point.xyz))?;
        Some((projected - keypoint.xy).norm())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::Camera;

    fn tiny() -> Reconstruction {
        let mut recon = Reconstruction::new();
        recon.cameras.insert(1, Camera::simple_pinhole(100.0, 64, 48));
        let cam_from_world = Rigid3::new(Default::default(), Vector3::new(0.0, 0.0, 5.0));
        let keypoints = vec![
            Keypoint { xy: Vector2::new(32.0, 24.0), point3d_id: Some(7) },
            Keypoint { xy: Vector2::new(1.0, 2.0), point3d_id: None },
        ];
        recon.images.insert(3, Image { name: "a.png".into(), camera_id: 1, cam_from_world, keypoints });
        recon.points3d.insert(
            7,
            Point3D {
                xyz: Vector3::zeros(),
                rgb: [1, 2, 3],
                error: 0.0,
                track: vec![TrackElement { image_id: 3, point2d_idx: 0 }],
            },
        );
        recon
    }

    #[test]
    fn consistent_model_passes_and_broken_links_are_named() {
        let recon = tiny();
        recon.check().unwrap();
        assert_eq!(recon.num_observations(), 1);
        assert!(recon.reprojection_error(3, 0, 7).unwrap() < 1e-12);

        let mut dangling = recon.clone();
        dangling.points3d.get_mut(&7).unwrap().track[0].point2d_idx = 1;
        assert!(dangling.check().unwrap_err().to_string().contains("point 7"));

        let mut no_camera = recon;
        no_camera.images.get_mut(&3).unwrap().camera_id = 9;
        assert!(no_camera.check().unwrap_err().to_string().contains("camera 9"));
    }
}
