//! Synthetic reconstructions with exact truth: a point set, cameras on a ring
//! or at random around it, and the projections, clean and with Gaussian pixel
//! noise plus a chosen fraction of outliers (uniformly random pixels, as a
//! wrong match would give). World up is +z. Everything is seeded.

use std::collections::BTreeMap;

use nalgebra::{Vector2, Vector3};

use super::rng::Rng;
use crate::error::{Error, Result};
use crate::geometry::reconstruction::ImageId;
use crate::geometry::{look_at, Camera, Image, Keypoint, Point3D, Reconstruction, Rigid3, TrackElement};

/// Where the cameras stand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraLayout {
    /// Evenly spaced on a horizontal circle around the origin, looking at it.
    Ring { radius: f64, height: f64 },
    /// Uniformly random directions (upper hemisphere) at a random distance, looking at the origin.
    Random { min_radius: f64, max_radius: f64 },
}

#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticSceneOptions {
    pub seed: u64,
    pub num_points: usize,
    pub num_images: usize,
    pub layout: CameraLayout,
    /// One camera shared by all images.
    pub camera: Camera,
    /// Points are uniform in the cube [-half, half]^3.
    pub point_half_extent: f64,
    /// Standard deviation of the pixel noise added to each observation.
    pub pixel_noise_sigma: f64,
    /// Fraction of observations replaced by a uniformly random pixel.
    pub outlier_fraction: f64,
}

impl Default for SyntheticSceneOptions {
    fn default() -> Self {
        Self {
            seed: 42,
            num_points: 200,
            num_images: 12,
            layout: CameraLayout::Ring { radius: 6.0, height: 2.0 },
            camera: Camera::simple_pinhole(500.0, 640, 480),
            point_half_extent: 1.0,
            pixel_noise_sigma: 0.5,
            outlier_fraction: 0.1,
        }
    }
}

impl SyntheticSceneOptions {
    pub fn check(&self) -> Result<()> {
        let bad = |detail: &str| Err(Error::InvalidInput { detail: format!("synthetic scene options: {detail}") });
        if self.num_images < 2 {
            return bad("need at least 2 images");
        }
        if !(0.0..=1.0).contains(&self.outlier_fraction) {
            return bad("outlier_fraction must be in [0, 1]");
        }
        // Written so that NaN fails too.
        let sigma_ok = self.pixel_noise_sigma >= 0.0;
        let extent_ok = self.point_half_extent > 0.0;
        if !sigma_ok || !extent_ok {
            return bad("pixel_noise_sigma must be >= 0 and point_half_extent > 0");
        }
        self.camera.check()
    }
}

/// The truth and what a feature pipeline would have observed of it.
#[derive(Debug, Clone)]
pub struct SyntheticScene {
    /// Exact keypoints (the projections).
    pub truth: Reconstruction,
    /// Same ids, poses and tracks; keypoints with noise and outliers.
    pub observed: Reconstruction,
    /// Per image, per keypoint: true where the observation is an outlier.
    pub outlier_mask: BTreeMap<ImageId, Vec<bool>>,
}

/// `cam_from_world` for `count` cameras evenly spaced on a horizontal ring.
pub fn camera_ring(count: usize, radius: f64, height: f64, target: &Vector3<f64>) -> Vec<Rigid3> {
    (0..count)
        .map(|i| {
            let angle = std::f64::consts::TAU * i as f64 / count as f64;
            let eye = target + Vector3::new(radius * angle.cos(), radius * angle.sin(), height);
            look_at(&eye, target, &Vector3::z())
        })
        .collect()
}

/// `cam_from_world` for `count` cameras at random around `target`, above its
/// horizon (elevation 10 to 70 degrees) so the up vector is never the view direction.
pub fn random_cameras(
    rng: &mut Rng,
    count: usize,
    min_radius: f64,
    max_radius: f64,
    target: &Vector3<f64>,
) -> Vec<Rigid3> {
    (0..count)
        .map(|_| {
            let azimuth = rng.uniform(0.0, std::f64::consts::TAU);
            let elevation = rng.uniform(10f64.to_radians(), 70f64.to_radians());
            let radius = rng.uniform(min_radius, max_radius);
            let dir = Vector3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin());
            look_at(&(target + dir * radius), target, &Vector3::z())
        })
        .collect()
}

/// Points uniform in the cube [-half_extent, half_extent]^3.
pub fn random_points(rng: &mut Rng, count: usize, half_extent: f64) -> Vec<Vector3<f64>> {
    (0..count)
        .map(|_| {
            Vector3::new(
                rng.uniform(-half_extent, half_extent),
                rng.uniform(-half_extent, half_extent),
                rng.uniform(-half_extent, half_extent),
            )
        })
        .collect()
}

fn in_image(camera: &Camera, pixel: &Vector2<f64>) -> bool {
    pixel.x >= 0.0 && pixel.y >= 0.0 && pixel.x < camera.width as f64 && pixel.y < camera.height as f64
}

/// Builds the scene. Points seen by fewer than two cameras are left out, so
/// every point has a track a triangulator could use. Image ids start at 1,
/// point ids at 1, the camera id is 1 (COLMAP's habit).
pub fn synthetic_scene(options: &SyntheticSceneOptions) -> Result<SyntheticScene> {
    options.check()?;
    let mut rng = Rng::new(options.seed);
    let target = Vector3::zeros();
    let poses = match options.layout {
        CameraLayout::Ring { radius, height } => camera_ring(options.num_images, radius, height, &target),
        CameraLayout::Random { min_radius, max_radius } => {
            random_cameras(&mut rng, options.num_images, min_radius, max_radius, &target)
        }
    };
    let points = random_points(&mut rng, options.num_points, options.point_half_extent);
    let camera = &options.camera;

    let mut truth = Reconstruction::new();
    truth.cameras.insert(1, camera.clone());
    for (i, cam_from_world) in poses.iter().enumerate() {
        let image_id = i as ImageId + 1;
        truth.images.insert(
            image_id,
            Image {
                name: format!("synthetic_{image_id:03}.png"),
                camera_id: 1,
                cam_from_world: *cam_from_world,
                keypoints: Vec::new(),
            },
        );
    }
    let mut observed = truth.clone();
    let mut outlier_mask: BTreeMap<ImageId, Vec<bool>> = truth.images.keys().map(|id| (*id, Vec::new())).collect();

    let mut next_point_id = 1u64;
    for xyz in points {
        let rgb = [rng.below(256) as u8, rng.below(256) as u8, rng.below(256) as u8];
        let seen: Vec<(ImageId, Vector2<f64>)> = truth
            .images
            .iter()
            .filter_map(|(id, image)| {
                let pixel = camera.img_from_cam(&image.cam_from_world.transform_point(&xyz))?;
                in_image(camera, &pixel).then_some((*id, pixel))
            })
            .collect();
        if seen.len() < 2 {
            continue;
        }
        let point_id = next_point_id;
        next_point_id += 1;
        let mut track = Vec::with_capacity(seen.len());
        for (image_id, pixel) in seen {
            let Some(true_image) = truth.images.get_mut(&image_id) else { continue };
            let point2d_idx = true_image.keypoints.len() as u32;
            true_image.keypoints.push(Keypoint { xy: pixel, point3d_id: Some(point_id) });
            let is_outlier = rng.chance(options.outlier_fraction);
            let noisy = if is_outlier {
                Vector2::new(rng.uniform(0.0, camera.width as f64), rng.uniform(0.0, camera.height as f64))
            } else {
                pixel + Vector2::new(rng.normal(), rng.normal()) * options.pixel_noise_sigma
            };
            if let Some(observed_image) = observed.images.get_mut(&image_id) {
                observed_image.keypoints.push(Keypoint { xy: noisy, point3d_id: Some(point_id) });
            }
            if let Some(mask) = outlier_mask.get_mut(&image_id) {
                mask.push(is_outlier);
            }
            track.push(TrackElement { image_id, point2d_idx });
        }
        let point = Point3D { xyz, rgb, error: 0.0, track };
        truth.points3d.insert(point_id, point.clone());
        observed.points3d.insert(point_id, point);
    }
    Ok(SyntheticScene { truth, observed, outlier_mask })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A clean projection reprojects to its keypoint to rounding.
    const CLEAN_REPROJECTION_PX: f64 = 1e-9;

    #[test]
    fn truth_reprojects_exactly_and_models_are_consistent() {
        let scene = synthetic_scene(&SyntheticSceneOptions::default()).unwrap();
        scene.truth.check().unwrap();
        scene.observed.check().unwrap();
        assert!(scene.truth.points3d.len() > 150, "{} points", scene.truth.points3d.len());
        for (point_id, point) in &scene.truth.points3d {
            assert!(point.track.len() >= 2);
            for el in &point.track {
                let err = scene.truth.reprojection_error(el.image_id, el.point2d_idx as usize, *point_id).unwrap();
                assert!(err < CLEAN_REPROJECTION_PX, "{err}");
            }
        }
    }

    #[test]
    fn noise_has_the_chosen_sigma_and_outliers_the_chosen_fraction() {
        let options = SyntheticSceneOptions {
            num_points: 600,
            pixel_noise_sigma: 1.5,
            outlier_fraction: 0.2,
            ..Default::default()
        };
        let scene = synthetic_scene(&options).unwrap();
        let (mut inlier_sq, mut inliers, mut outliers, mut total) = (0.0, 0usize, 0usize, 0usize);
        for (image_id, mask) in &scene.outlier_mask {
            let truth = &scene.truth.images[image_id].keypoints;
            let seen = &scene.observed.images[image_id].keypoints;
            for ((t, s), outlier) in truth.iter().zip(seen).zip(mask) {
                total += 1;
                if *outlier {
                    outliers += 1;
                } else {
                    inliers += 1;
                    inlier_sq += (t.xy - s.xy).norm_squared();
                }
            }
        }
        // Thousands of observations: sigma within 5 %, fraction within 0.03.
        let sigma = (inlier_sq / (2.0 * inliers as f64)).sqrt();
        assert!((sigma - 1.5).abs() < 0.075, "sigma {sigma}");
        let fraction = outliers as f64 / total as f64;
        assert!((fraction - 0.2).abs() < 0.03, "fraction {fraction} of {total}");
    }

    #[test]
    fn layouts_look_at_the_centre_and_seeds_repeat() {
        let ring = camera_ring(8, 5.0, 1.0, &Vector3::zeros());
        for pose in &ring {
            let centre = pose.origin_of_target_in_source();
            assert!(
                ((centre.x.powi(2) + centre.y.powi(2)).sqrt() - 5.0).abs() < 1e-12 && (centre.z - 1.0).abs() < 1e-12
            );
        }
        let options = SyntheticSceneOptions {
            layout: CameraLayout::Random { min_radius: 4.0, max_radius: 8.0 },
            ..Default::default()
        };
        let a = synthetic_scene(&options).unwrap();
        let b = synthetic_scene(&options).unwrap();
        assert_eq!(a.observed, b.observed);
        for image in a.truth.images.values() {
            let r = image.centre_in_world().norm();
            assert!((4.0..8.0).contains(&r), "{r}");
        }
        assert!(synthetic_scene(&SyntheticSceneOptions { outlier_fraction: 1.5, ..Default::default() }).is_err());
    }
}
