//! A reconstruction as the orbit view shows it: the coloured sparse points
//! and each registered camera as a small frustum drawn in dotted lines, in a
//! display frame where the cameras' mean "up" is +y, the scene's centre is
//! the origin and the cameras sit about [`CAMERA_RADIUS`] away, whatever
//! scale and orientation SfM happened to choose.

use glam::Vec3;
use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};

use super::cloud::PointCloud;
use crate::geometry::Reconstruction;

/// Median distance of the cameras from the scene centre, in display units
/// (the preview ring of photo cards has the same radius).
pub const CAMERA_RADIUS: f32 = 1.6;
/// Depth of each drawn frustum, as a fraction of [`CAMERA_RADIUS`].
const FRUSTUM_DEPTH: f32 = 0.12;
/// Spacing of the dots along frustum edges, display units.
const FRUSTUM_DOT_SPACING: f32 = 0.006;
pub const FRUSTUM_RGBA: [u8; 4] = [255, 160, 40, 255];
/// The newest camera stands out while the model grows.
pub const NEWEST_FRUSTUM_RGBA: [u8; 4] = [255, 255, 255, 255];
/// Points farther from the centre than this many times the cameras' median
/// distance are strays and not drawn.
const MAX_POINT_RADIUS: f64 = 4.0;

/// World (SfM) to display: `display = scale * rotation * (world - centre)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisplayFrame {
    pub centre: Vector3<f64>,
    pub rotation: Matrix3<f64>,
    pub scale: f64,
}

impl DisplayFrame {
    pub fn apply(&self, world: &Vector3<f64>) -> Vec3 {
        let p = self.rotation * (world - self.centre) * self.scale;
        Vec3::new(p.x as f32, p.y as f32, p.z as f32)
    }

    /// The frame as 13 numbers (centre, rotation column by column, scale),
    /// to send to another worker.
    pub fn to_floats(&self) -> [f64; 13] {
        let mut out = [0.0; 13];
        out[..3].copy_from_slice(self.centre.as_slice());
        out[3..12].copy_from_slice(self.rotation.as_slice());
        out[12] = self.scale;
        out
    }

    /// The frame [`DisplayFrame::to_floats`] wrote, if `floats` is one:
    /// 13 finite numbers with a positive scale.
    pub fn from_floats(floats: &[f64]) -> Option<Self> {
        if floats.len() != 13 || !floats.iter().all(|f| f.is_finite()) || floats[12] <= 0.0 {
            return None;
        }
        Some(Self {
            centre: Vector3::from_column_slice(&floats[..3]),
            rotation: Matrix3::from_column_slice(&floats[3..12]),
            scale: floats[12],
        })
    }

    /// World (SfM) coordinates of a display point: the inverse of [`DisplayFrame::apply`].
    pub fn world_of(&self, display: Vec3) -> Vector3<f64> {
        self.centre
            + self.rotation.transpose() * Vector3::new(display.x as f64, display.y as f64, display.z as f64)
                / self.scale
    }

    /// The pinhole camera and `cam_from_world` pose (COLMAP axes) that see
    /// the world as the orbit view does from `eye` looking at `target` (both
    /// in display units, display +y up) with vertical field of view `fov_y`,
    /// `width` x `height` pixels: pixel (x, y) of a render is the canvas's.
    pub fn world_camera(
        &self,
        eye: Vec3,
        target: Vec3,
        fov_y: f32,
        width: u32,
        height: u32,
    ) -> (crate::geometry::Camera, crate::geometry::Rigid3) {
        let (eye, target) = (self.world_of(eye), self.world_of(target));
        let up = self.rotation.transpose() * Vector3::y();
        let pose = crate::geometry::rigid::look_at(&eye, &target, &up);
        let focal = height as f64 * 0.5 / (fov_y as f64 * 0.5).tan();
        (crate::geometry::Camera::pinhole(focal, focal, width as f64 * 0.5, height as f64 * 0.5, width, height), pose)
    }

    /// The orbit view's eye, target and vertical field of view (display
    /// units) that see what a photo from `camera` at `cam_from_world` saw:
    /// the eye at the photo's centre, looking down its optical axis at the
    /// axis's point nearest the display origin (the points' centre, which the
    /// orbit then turns about), with the photo's vertical field of view. The
    /// photo's roll is not kept (the orbit's up is display +y, which the
    /// frame aligned with the photos' mean up). `None` for a degenerate camera
    /// or a photo looking away from the scene.
    pub fn photo_shot(
        &self,
        camera: &crate::geometry::Camera,
        cam_from_world: &crate::geometry::Rigid3,
    ) -> Option<(Vec3, Vec3, f32)> {
        let world_from_cam = cam_from_world.inverse();
        let centre = world_from_cam.translation;
        let axis = (self.rotation * (world_from_cam.rotation * Vector3::z())).try_normalize(1e-12)?;
        let eye = self.rotation * (centre - self.centre) * self.scale;
        // Along the axis to the point nearest the origin; a photo looking away
        // from the scene has none ahead of it.
        let along = -eye.dot(&axis);
        if !(along.is_finite() && along > 1e-6 * eye.norm().max(1e-9)) {
            return None;
        }
        let target = eye + axis * along;
        let fy = camera.focal_xy().y;
        let fov_y = 2.0 * (f64::from(camera.height) * 0.5 / fy).atan();
        if !(fov_y.is_finite() && fov_y > 0.0 && eye.iter().chain(target.iter()).all(|v| v.is_finite())) {
            return None;
        }
        let v = |p: Vector3<f64>| Vec3::new(p.x as f32, p.y as f32, p.z as f32);
        Some((v(eye), v(target), fov_y as f32))
    }

    /// The frame for a model: centre at the per-axis median of the points
    /// (the cameras' when there are too few), up from the cameras, scale from
    /// the cameras' distances.
    pub fn of(recon: &Reconstruction) -> Self {
        let centres: Vec<Vector3<f64>> = recon.images.values().map(|im| im.centre_in_world()).collect();
        let points: Vec<Vector3<f64>> = recon.points3d.values().map(|p| p.xyz).collect();
        let basis = if points.len() >= 8 { &points } else { &centres };
        let centre = if basis.is_empty() {
            Vector3::zeros()
        } else {
            Vector3::from_fn(|axis, _| median(basis.iter().map(|p| p[axis]).collect()))
        };
        // COLMAP cameras look down +z with +y down in the image, so a camera's
        // up in the world is minus its second row of cam_from_world's rotation.
        let up: Vector3<f64> =
            recon.images.values().map(|im| -im.cam_from_world.rotation_matrix().row(1).transpose()).sum();
        let rotation = match up.try_normalize(1e-9) {
            Some(up) => Rotation3::rotation_between(&up, &Vector3::y())
                .map(|r| *r.matrix())
                .unwrap_or_else(|| Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))),
            None => Matrix3::identity(),
        };
        let spread = median(centres.iter().map(|c| (c - centre).norm()).collect());
        let spread =
            if spread > 1e-9 { spread } else { median(points.iter().map(|p| (p - centre).norm()).collect()).max(1e-9) };
        Self { centre, rotation, scale: CAMERA_RADIUS as f64 / spread }
    }
}

fn median(mut values: Vec<f64>) -> f64 {
    values.retain(|v| v.is_finite());
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn dotted_line(cloud: &mut PointCloud, a: Vec3, b: Vec3, color: [u8; 4]) {
    let steps = ((b - a).length() / FRUSTUM_DOT_SPACING).ceil().max(1.0) as usize;
    for i in 0..=steps {
        cloud.push(a.lerp(b, i as f32 / steps as f32), color);
    }
}

/// The points and camera frusta of `recon` in its [`DisplayFrame`]; the
/// camera `newest` (the one that just registered) is drawn in white.
pub fn model_cloud(recon: &Reconstruction, newest: Option<u32>) -> (PointCloud, DisplayFrame) {
    let frame = DisplayFrame::of(recon);
    let mut cloud = PointCloud::default();
    let max_radius = (MAX_POINT_RADIUS * CAMERA_RADIUS as f64 / frame.scale).max(0.0);
    for point in recon.points3d.values() {
        if (point.xyz - frame.centre).norm() <= max_radius {
            cloud.push(frame.apply(&point.xyz), [point.rgb[0], point.rgb[1], point.rgb[2], 255]);
        }
    }
    let depth = FRUSTUM_DEPTH * CAMERA_RADIUS;
    // Past MAX_DRAWN_FRUSTA cameras each is one dot (a frustum is ~260 dots).
    let dots_only = recon.images.len() as u64 > crate::limits::MAX_DRAWN_FRUSTA;
    for (id, image) in &recon.images {
        let Some(camera) = recon.cameras.get(&image.camera_id) else { continue };
        let color = if Some(*id) == newest { NEWEST_FRUSTUM_RGBA } else { FRUSTUM_RGBA };
        let world_from_cam = image.cam_from_world.inverse();
        let apex = frame.apply(&image.centre_in_world());
        if dots_only && Some(*id) != newest {
            cloud.push(apex, color);
            continue;
        }
        let (w, h) = (camera.width as f64, camera.height as f64);
        let corners: Vec<Vec3> = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
            .iter()
            .map(|&(x, y)| {
                let ray = camera.ray_from_img(&Vector2::new(x, y));
                let ray = if ray.z.abs() > 1e-9 { ray / ray.z } else { ray };
                let tip = frame.apply(&world_from_cam.transform_point(&ray));
                apex + (tip - apex).normalize_or_zero() * depth
            })
            .collect();
        for i in 0..4 {
            dotted_line(&mut cloud, apex, corners[i], color);
            dotted_line(&mut cloud, corners[i], corners[(i + 1) % 4], color);
        }
        // A tick on the top edge says which way is up in the photo.
        let top_mid = (corners[0] + corners[1]) * 0.5;
        let up = (corners[0] - corners[3]).normalize_or_zero() * depth * 0.3;
        dotted_line(&mut cloud, top_mid, top_mid + up, color);
    }
    (cloud, frame)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::reconstruction::{Image, Point3D};
    use crate::geometry::{Camera, Rigid3};
    use crate::synthetic::scene::camera_ring;

    /// A ring of cameras around the origin looking in, in a world that is
    /// rotated, shifted and scaled arbitrarily, with a blob of points at the centre.
    fn ring_model(world_from_truth: &Rigid3, scale: f64) -> Reconstruction {
        let mut recon = Reconstruction::new();
        recon.cameras.insert(1, Camera::simple_pinhole(500.0, 640, 480));
        let truth_from_world = world_from_truth.inverse();
        for (i, cam_from_truth) in camera_ring(8, 4.0, 1.0, &Vector3::zeros()).into_iter().enumerate() {
            // cam_from_world = cam_from_truth * truth_from_world, with the world scaled.
            let composed = cam_from_truth * truth_from_world;
            let cam_from_world = Rigid3::new(composed.rotation, composed.translation * scale);
            recon.images.insert(
                i as u32 + 1,
                Image { name: format!("{i}.png"), camera_id: 1, cam_from_world, keypoints: vec![] },
            );
        }
        for k in 0..50 {
            let t = k as f64 / 50.0;
            let truth = Vector3::new(t - 0.5, (t * 7.0).sin() * 0.2, (t * 3.0).cos() * 0.2);
            let world = world_from_truth.transform_point(&truth) * scale;
            recon.points3d.insert(k + 1, Point3D { xyz: world, rgb: [10, 200, 30], error: 0.5, track: vec![] });
        }
        recon
    }

    /// [`ring_model`] in a rotated, shifted world scaled 7 times, and its frame.
    fn twisted_ring() -> (Reconstruction, DisplayFrame) {
        let twist =
            Rigid3::new(nalgebra::UnitQuaternion::from_euler_angles(0.3, 1.1, -0.8), Vector3::new(3.0, 1.0, -2.0));
        let recon = ring_model(&twist, 7.0);
        let frame = DisplayFrame::of(&recon);
        (recon, frame)
    }

    #[test]
    fn world_camera_sees_each_point_where_the_orbit_view_draws_it() {
        let (recon, frame) = twisted_ring();
        let orbit = crate::view::OrbitCamera::new(Vec3::new(0.1, 0.2, -0.1), 3.0);
        let (w, h) = (320u32, 200u32);
        let clip_from_display = orbit.clip_from_world(w as f32 / h as f32);
        let (camera, pose) = frame.world_camera(orbit.eye(), orbit.target, orbit.fov_y, w, h);
        for point in recon.points3d.values() {
            let clip = clip_from_display * frame.apply(&point.xyz).extend(1.0);
            let ndc = clip.truncate() / clip.w;
            let canvas = (f64::from((ndc.x + 1.0) * 0.5 * w as f32), f64::from((1.0 - ndc.y) * 0.5 * h as f32));
            let pixel = camera.img_from_cam(&pose.transform_point(&point.xyz)).expect("in front");
            assert!((pixel.x - canvas.0).abs() < 0.01 && (pixel.y - canvas.1).abs() < 0.01, "{pixel:?} vs {canvas:?}");
        }
        let back = frame.world_of(frame.apply(&recon.points3d[&1].xyz));
        assert!((back - recon.points3d[&1].xyz).norm() < 1e-4);
    }

    #[test]
    fn a_photos_shot_sees_the_points_where_the_photo_did() {
        let (recon, frame) = twisted_ring();
        let photo_camera = &recon.cameras[&1];
        for image in recon.images.values() {
            let (eye, target, fov_y) = frame.photo_shot(photo_camera, &image.cam_from_world).expect("a shot");
            let orbit = crate::view::OrbitCamera::looking(eye, target, fov_y).expect("an orbit camera");
            // The orbit camera rebuilt from its angles, as the page draws it.
            let (camera, pose) = frame.world_camera(orbit.eye(), orbit.target, orbit.fov_y, 640, 480);
            assert!((pose.inverse().translation - image.centre_in_world()).norm() < 1e-3 * 7.0);
            for point in recon.points3d.values() {
                let seen = photo_camera.img_from_cam(&image.cam_from_world.transform_point(&point.xyz)).unwrap();
                let drawn = camera.img_from_cam(&pose.transform_point(&point.xyz)).unwrap();
                assert!((seen - drawn).norm() < 0.05, "{} sees {seen:?}, the shot {drawn:?}", image.name);
            }
        }
        // A photo turned away from the scene has no shot.
        let image = &recon.images[&1];
        let away = Rigid3::new(
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI)
                * image.cam_from_world.rotation,
            Vector3::zeros(),
        );
        let away = Rigid3::new(away.rotation, -(away.rotation * image.centre_in_world()));
        assert!(frame.photo_shot(photo_camera, &away).is_none());
    }

    #[test]
    fn any_world_frame_displays_upright_centred_and_at_the_ring_radius() {
        let twist =
            Rigid3::new(nalgebra::UnitQuaternion::from_euler_angles(0.7, -1.9, 2.4), Vector3::new(30.0, -4.0, 12.0));
        for (world_from_truth, scale) in [(Rigid3::identity(), 1.0), (twist, 0.01), (twist, 250.0)] {
            let recon = ring_model(&world_from_truth, scale);
            let (cloud, frame) = model_cloud(&recon, Some(3));
            for image in recon.images.values() {
                let c = frame.apply(&image.centre_in_world());
                assert!((c.length() - CAMERA_RADIUS).abs() < 0.05, "camera at {c} (scale {scale})");
                // The ring's cameras sit 1 unit above the points' plane in truth: above in the display too.
                assert!(c.y > 0.2, "camera below the scene: {c}");
            }
            let green: Vec<Vec3> = cloud
                .positions
                .iter()
                .zip(&cloud.colors)
                .filter(|(_, c)| **c == [10, 200, 30, 255])
                .map(|(p, _)| Vec3::from(*p))
                .collect();
            assert_eq!(green.len(), 50);
            assert!(green.iter().all(|p| p.length() < 0.3), "points are centred");
            assert!(cloud.colors.contains(&NEWEST_FRUSTUM_RGBA));
            assert!(cloud.colors.iter().filter(|c| **c == FRUSTUM_RGBA).count() > 7 * 40, "seven dotted frusta");
        }
    }

    #[test]
    fn a_stray_point_far_away_is_not_drawn() {
        let mut recon = ring_model(&Rigid3::identity(), 1.0);
        recon
            .points3d
            .insert(999, Point3D { xyz: Vector3::new(1e4, 0.0, 0.0), rgb: [1, 2, 3], error: 1.0, track: vec![] });
        let (cloud, _) = model_cloud(&recon, None);
        assert!(!cloud.colors.contains(&[1, 2, 3, 255]));
        assert!(cloud.positions.iter().all(|p| p.iter().all(|v| v.is_finite())));
    }

    #[test]
    fn an_empty_model_draws_nothing_and_does_not_fail() {
        let (cloud, frame) = model_cloud(&Reconstruction::new(), None);
        assert!(cloud.is_empty());
        assert!(frame.scale.is_finite());
    }
}
