//! Scene normalisation, the one place the f64 SfM world meets the f32 NeRF:
//! a world-space cube (centre, side) that maps onto the unit cube the hash
//! grid and occupancy grid cover, and the pixel -> ray conversion through
//! [`crate::geometry::Camera`] (distortion included) and a `cam_from_world`
//! [`crate::geometry::Rigid3`]. The cube comes from a transforms.json the
//! way instant-ngp reads one (world scaled by `scale`, default 0.33, about
//! the origin, the box `aabb_scale` wide in those units), or from SfM
//! cameras and points.

use nalgebra::{Matrix3, Vector2, Vector3};

use std::collections::BTreeMap;

use super::render::Ray;
use crate::error::{Error, Result};
use crate::geometry::reconstruction::ImageId;
use crate::geometry::{Camera, Reconstruction, Rigid3};
use crate::io::image::DecodedImage;
use crate::io::json::Json;

/// One training image: its camera (any model `Camera` has), pose, and RGBA pixels.
#[derive(Debug, Clone)]
pub struct TrainView {
    pub camera: Camera,
    pub cam_from_world: Rigid3,
    pub image: DecodedImage,
}

/// instant-ngp's default world-to-NeRF scale for transforms.json scenes.
pub const NGP_DEFAULT_SCALE: f64 = 0.33;
/// Points beyond these quantiles on an axis are ignored when the SfM points
/// bound the scene: stray triangulations far away would waste the grid.
const POINT_QUANTILES: (f64, f64) = (0.02, 0.98);
/// The cube is this much wider than the bulk of the points, so surfaces at
/// the edge of the cloud and what lies just beyond still fit.
const POINT_MARGIN: f64 = 1.3;
/// Fewer SfM points than this do not bound a scene; the cameras do.
const MIN_POINTS: usize = 16;

/// Training views for the images of `recon` that `images` holds (keyed by
/// image id; they may be downscaled: each camera is scaled to its image,
/// whose aspect must match the camera's within a pixel), and the scene box
/// its points bound ([`SceneBox::from_reconstruction`]). What the page calls
/// after SfM, before [`super::trainer::Trainer::new`].
pub fn views_from_reconstruction(
    recon: &Reconstruction,
    images: &BTreeMap<ImageId, DecodedImage>,
) -> Result<(SceneBox, Vec<TrainView>)> {
    let mut views = Vec::new();
    for (id, image) in &recon.images {
        let Some(pixels) = images.get(id) else { continue };
        let camera = recon.cameras.get(&image.camera_id).ok_or_else(|| Error::InvalidInput {
            detail: format!(
                "image {} ({}) names camera {}, which the reconstruction lacks",
                id, image.name, image.camera_id
            ),
        })?;
        let scale = pixels.width as f64 / camera.width as f64;
        if (camera.height as f64 * scale - pixels.height as f64).abs() > 1.0 || pixels.width == 0 {
            return Err(Error::InvalidInput {
                detail: format!(
                    "image {} ({}) is {}x{} but its camera is {}x{}: downscale both sides by the same factor",
                    id, image.name, pixels.width, pixels.height, camera.width, camera.height
                ),
            });
        }
        views.push(TrainView {
            camera: camera.scaled(scale, pixels.width, pixels.height),
            cam_from_world: image.cam_from_world,
            image: pixels.clone(),
        });
    }
    if views.is_empty() {
        return Err(Error::InvalidInput {
            detail: format!(
                "none of the reconstruction's {} registered images was given pixels; pass them keyed by image id",
                recon.images.len()
            ),
        });
    }
    Ok((SceneBox::from_reconstruction(recon)?, views))
}

/// The world cube `[centre - side/2, centre + side/2]^3` that is the unit cube.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneBox {
    pub centre: Vector3<f64>,
    pub side: f64,
}

impl SceneBox {
    pub fn new(centre: Vector3<f64>, side: f64) -> Result<Self> {
        if !(side > 0.0 && side.is_finite() && centre.iter().all(|c| c.is_finite())) {
            return Err(Error::InvalidInput {
                detail: format!("scene box at {centre:?} with side {side}: the side must be positive and finite"),
            });
        }
        Ok(Self { centre, side })
    }

    /// instant-ngp's reading: the box spans `aabb_scale` in NeRF units about
    /// the world origin, one NeRF unit being `1 / scale` world units.
    pub fn from_aabb_scale(aabb_scale: f64, scale: f64) -> Result<Self> {
        if !(aabb_scale > 0.0 && scale > 0.0) {
            return Err(Error::InvalidInput {
                detail: format!("aabb_scale {aabb_scale} and scale {scale} must be positive"),
            });
        }
        Self::new(Vector3::zeros(), aabb_scale / scale)
    }

    /// From a transforms.json's `aabb_scale` (default 1) and `scale` (default 0.33).
    pub fn from_transforms_json(file_name: &str, text: &str) -> Result<Self> {
        let root = Json::parse(text).map_err(|e| Error::CorruptFile {
            file: file_name.to_string(),
            detail: format!("not valid JSON at {e}"),
        })?;
        let aabb_scale = root.get("aabb_scale").and_then(Json::as_f64).unwrap_or(1.0);
        let scale = root.get("scale").and_then(Json::as_f64).unwrap_or(NGP_DEFAULT_SCALE);
        Self::from_aabb_scale(aabb_scale, scale)
            .map_err(|e| Error::CorruptFile { file: file_name.to_string(), detail: e.to_string() })
    }

    /// From SfM: the bulk of the points (2-98% per axis, 30% margin) when
    /// there are enough of them, else the point nearest all optical axes
    /// with a side of the mean camera distance to it.
    pub fn from_cameras_and_points(cam_from_worlds: &[Rigid3], points: &[Vector3<f64>]) -> Result<Self> {
        if points.len() >= MIN_POINTS {
            let mut lo = Vector3::zeros();
            let mut hi = Vector3::zeros();
            for axis in 0..3 {
                let mut values: Vec<f64> = points.iter().map(|p| p[axis]).filter(|v| v.is_finite()).collect();
                if values.len() < MIN_POINTS {
                    return Err(Error::InvalidInput {
                        detail: format!(
                            "only {} SfM points have a finite coordinate on axis {axis}; the scene cannot be bounded",
                            values.len()
                        ),
                    });
                }
                values.sort_by(f64::total_cmp);
                let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
                lo[axis] = at(POINT_QUANTILES.0);
                hi[axis] = at(POINT_QUANTILES.1);
            }
            let side = (hi - lo).max() * POINT_MARGIN;
            return Self::new((lo + hi) / 2.0, side);
        }
        if cam_from_worlds.len() < 2 {
            return Err(Error::InvalidInput {
                detail: "a scene needs 16 or more SfM points or at least two cameras to be bounded".into(),
            });
        }
        // Least squares: sum (I - d d^T) (c - o) = 0 over the optical axes.
        let mut a = Matrix3::zeros();
        let mut b = Vector3::zeros();
        let mut centres = Vec::with_capacity(cam_from_worlds.len());
        for pose in cam_from_worlds {
            let origin = pose.origin_of_target_in_source();
            let dir = pose.rotation.inverse() * Vector3::z();
            let projector = Matrix3::identity() - dir * dir.transpose();
            a += projector;
            b += projector * origin;
            centres.push(origin);
        }
        let centre = a.try_inverse().map(|inv| inv * b).ok_or_else(|| Error::InvalidInput {
            detail: "the cameras all look the same way; give SfM points to bound the scene".into(),
        })?;
        let side = centres.iter().map(|c| (c - centre).norm()).sum::<f64>() / centres.len() as f64;
        Self::new(centre, side)
    }

    pub fn from_reconstruction(recon: &Reconstruction) -> Result<Self> {
        let poses: Vec<Rigid3> = recon.images.values().map(|image| image.cam_from_world).collect();
        let points: Vec<Vector3<f64>> = recon.points3d.values().map(|p| p.xyz).collect();
        Self::from_cameras_and_points(&poses, &points)
    }

    /// A world point in unit-cube coordinates.
    pub fn unit_from_world(&self, point_world: &Vector3<f64>) -> [f32; 3] {
        let u = (point_world - self.centre) / self.side + Vector3::repeat(0.5);
        [u.x as f32, u.y as f32, u.z as f32]
    }

    /// The ray through `pixel` (COLMAP pixel convention) in unit-cube coordinates.
    pub fn ray_through_pixel(&self, camera: &Camera, cam_from_world: &Rigid3, pixel: Vector2<f64>) -> Ray {
        let dir_world = cam_from_world.rotation.inverse() * camera.ray_from_img(&pixel);
        let origin_world = cam_from_world.origin_of_target_in_source();
        Ray {
            origin: self.unit_from_world(&origin_world),
            dir: [dir_world.x as f32, dir_world.y as f32, dir_world.z as f32],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn transforms_json_aabb_scale_sets_the_box_as_instant_ngp_does() {
        let lego = SceneBox::from_transforms_json("t.json", r#"{"camera_angle_x": 0.69, "frames": []}"#).unwrap();
        assert_eq!(lego.centre, Vector3::zeros());
        assert!((lego.side - 1.0 / 0.33).abs() < 1e-12);
        let fox = SceneBox::from_transforms_json("t.json", r#"{"aabb_scale": 4, "frames": []}"#).unwrap();
        assert!((fox.side - 4.0 / 0.33).abs() < 1e-12);
        assert_eq!(fox.unit_from_world(&Vector3::zeros()), [0.5, 0.5, 0.5]);
        assert!(SceneBox::from_transforms_json("t.json", r#"{"aabb_scale": -1}"#).is_err());
    }

    #[test]
    fn cameras_on_a_ring_centre_the_box_on_what_they_look_at() {
        let target = Vector3::new(1.0, -2.0, 0.5);
        let poses = crate::synthetic::scene::camera_ring(8, 4.0, 1.0, &target);
        let scene = SceneBox::from_cameras_and_points(&poses, &[]).unwrap();
        assert!((scene.centre - target).norm() < 1e-6, "centre {:?}", scene.centre);
        // A ray from each camera through its principal point passes the centre of the unit cube.
        let camera = Camera::simple_pinhole(100.0, 64, 48);
        for pose in &poses {
            let ray = scene.ray_through_pixel(&camera, pose, Vector2::new(32.0, 24.0));
            let to_centre = [0, 1, 2].map(|k| 0.5 - ray.origin[k]);
            let along: f32 = (0..3).map(|k| to_centre[k] * ray.dir[k]).sum();
            let miss: f32 = (0..3).map(|k| (to_centre[k] - along * ray.dir[k]).powi(2)).sum::<f32>().sqrt();
            assert!(miss < 1e-5, "ray misses the centre by {miss}");
        }
        let one = [Rigid3::new(UnitQuaternion::identity(), Vector3::zeros())];
        assert!(SceneBox::from_cameras_and_points(&one, &[]).is_err());
    }

    #[test]
    fn points_bound_the_box_and_outliers_do_not() {
        let mut points: Vec<Vector3<f64>> = (0..200)
            .map(|i| Vector3::new((i % 10) as f64 * 0.1, (i / 10 % 10) as f64 * 0.1, (i / 100) as f64))
            .collect();
        points.push(Vector3::new(1e6, 0.0, 0.0));
        let scene = SceneBox::from_cameras_and_points(&[], &points).unwrap();
        assert!((scene.centre - Vector3::new(0.45, 0.45, 0.5)).norm() < 0.06, "{:?}", scene.centre);
        assert!((scene.side - 1.3).abs() < 0.01, "side {}", scene.side);
    }
}
