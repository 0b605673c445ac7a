//! An orbit camera: it circles a target at a distance. Drag rotates, wheel
//! zooms, shift/right drag pans, reset returns to the framing it was given.
//! Matrices follow wgpu's conventions (right-handed world, y up, clip z in 0..1).

use glam::{Mat4, Vec3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbitCamera {
    pub target: Vec3,
    /// Rotation about the world y axis, radians.
    pub yaw: f32,
    /// Elevation above the xz plane, radians, kept inside (-pi/2, pi/2).
    pub pitch: f32,
    pub distance: f32,
    pub fov_y: f32,
    home: (Vec3, f32, f32, f32),
}

/// Radians turned per pixel dragged.
const ROTATE_PER_PX: f32 = 0.008;
/// Fractional zoom per wheel unit (one notch is about 100 units in browsers).
const ZOOM_PER_WHEEL_UNIT: f32 = 0.0015;
const PITCH_LIMIT: f32 = 1.54;

impl OrbitCamera {
    /// A camera looking at `target` from `distance`, slightly above.
    pub fn new(target: Vec3, distance: f32) -> Self {
        let (yaw, pitch) = (0.6, 0.35);
        Self { target, yaw, pitch, distance, fov_y: 50f32.to_radians(), home: (target, yaw, pitch, distance) }
    }

    /// Frames a bounding box so all of it is in view, and makes that the home view.
    pub fn framing(min: Vec3, max: Vec3) -> Self {
        let centre = (min + max) * 0.5;
        let radius = ((max - min).length() * 0.5).max(1e-3);
        let fov_y = 50f32.to_radians();
        Self::new(centre, radius / (fov_y * 0.5).sin() * 1.1)
    }

    /// A camera at `eye` looking at `target` (turning about it) with vertical
    /// field of view `fov_y`, made the home view; `None` when the two
    /// coincide or a number is not finite. Straight up or down is held
    /// short of the pole, as a drag is.
    pub fn looking(eye: Vec3, target: Vec3, fov_y: f32) -> Option<Self> {
        let offset = eye - target;
        let distance = offset.length();
        if !(eye.is_finite() && target.is_finite() && distance.is_finite() && distance > 1e-6) {
            return None;
        }
        if !(fov_y.is_finite() && fov_y > 1f32.to_radians() && fov_y < 170f32.to_radians()) {
            return None;
        }
        let pitch = (offset.y / distance).clamp(-1.0, 1.0).asin().clamp(-PITCH_LIMIT, PITCH_LIMIT);
        let yaw = offset.x.atan2(offset.z);
        Some(Self { target, yaw, pitch, distance, fov_y, home: (target, yaw, pitch, distance) })
    }

    pub fn eye(&self) -> Vec3 {
        let dir = Vec3::new(self.pitch.cos() * self.yaw.sin(), self.pitch.sin(), self.pitch.cos() * self.yaw.cos());
        self.target + dir * self.distance
    }

    pub fn view_from_world(&self) -> Mat4 {
        glam::camera::rh::view::look_at_mat4(self.eye(), self.target, Vec3::Y)
    }

    /// Reversed, infinite perspective: depth is 1 at the near plane and falls
    /// toward 0 far away, which spends float precision evenly over distance
    /// so overlapping points sort the same on every GPU and on the CPU.
    pub fn clip_from_world(&self, aspect: f32) -> Mat4 {
        let near = (self.distance * 0.01).max(1e-4);
        // WebGPU's NDC is DirectX's: y up, z in 0..1.
        glam::camera::rh::proj::directx::perspective_infinite_reverse(self.fov_y, aspect.max(1e-3), near)
            * self.view_from_world()
    }

    /// Drag by (dx, dy) pixels: turn around the target.
    pub fn rotate(&mut self, dx: f32, dy: f32) {
        self.yaw -= dx * ROTATE_PER_PX;
        self.pitch = (self.pitch + dy * ROTATE_PER_PX).clamp(-PITCH_LIMIT, PITCH_LIMIT);
    }

    /// Wheel by `delta` (positive = away): zoom out, multiplicatively.
    pub fn zoom(&mut self, delta: f32) {
        self.distance = (self.distance * (delta * ZOOM_PER_WHEEL_UNIT).exp()).clamp(1e-3, 1e6);
    }

    /// Shift/right drag by (dx, dy) pixels in a view `viewport_height` tall:
    /// move the target in the view plane so the scene follows the pointer.
    pub fn pan(&mut self, dx: f32, dy: f32, viewport_height: f32) {
        let world_per_px = 2.0 * self.distance * (self.fov_y * 0.5).tan() / viewport_height.max(1.0);
        let view = self.view_from_world();
        let right = Vec3::new(view.x_axis.x, view.y_axis.x, view.z_axis.x);
        let up = Vec3::new(view.x_axis.y, view.y_axis.y, view.z_axis.y);
        self.target += (-right * dx + up * dy) * world_per_px;
    }

    /// Back to the home view (double-click).
    pub fn reset(&mut self) {
        (self.target, self.yaw, self.pitch, self.distance) = self.home;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn project(camera: &OrbitCamera, p: Vec3) -> Vec3 {
        let clip = camera.clip_from_world(1.0) * p.extend(1.0);
        clip.truncate() / clip.w
    }

    #[test]
    fn target_projects_to_the_centre_and_framed_box_fits() {
        let camera = OrbitCamera::framing(Vec3::splat(-1.0), Vec3::splat(1.0));
        assert!(project(&camera, Vec3::ZERO).truncate().length() < 1e-5);
        for corner in 0..8 {
            let c = Vec3::new(
                if corner & 1 == 0 { -1.0 } else { 1.0 },
                if corner & 2 == 0 { -1.0 } else { 1.0 },
                if corner & 4 == 0 { -1.0 } else { 1.0 },
            );
            let ndc = project(&camera, c);
            assert!(ndc.x.abs() < 1.0 && ndc.y.abs() < 1.0 && (0.0..1.0).contains(&ndc.z), "{c} -> {ndc}");
        }
    }

    #[test]
    fn rotate_keeps_distance_and_reset_restores_home() {
        let mut camera = OrbitCamera::new(Vec3::new(1.0, 2.0, 3.0), 5.0);
        let home = camera;
        camera.rotate(120.0, -40.0);
        assert!(((camera.eye() - camera.target).length() - 5.0).abs() < 1e-4);
        assert_ne!(camera.eye(), home.eye());
        camera.rotate(0.0, 1e6); // pitch is clamped short of the pole
        assert!(camera.pitch < std::f32::consts::FRAC_PI_2);
        camera.zoom(300.0);
        assert!(camera.distance > 5.0);
        camera.reset();
        assert_eq!(camera, home);
    }

    #[test]
    fn looking_puts_the_eye_where_asked_and_makes_it_home() {
        let (eye, target) = (Vec3::new(1.5, 0.7, -2.0), Vec3::new(0.1, -0.2, 0.3));
        let mut camera = OrbitCamera::looking(eye, target, 0.6).unwrap();
        assert!((camera.eye() - eye).length() < 1e-5, "{} vs {eye}", camera.eye());
        assert_eq!((camera.target, camera.fov_y), (target, 0.6));
        assert!(project(&camera, target).truncate().length() < 1e-5);
        camera.rotate(80.0, 30.0);
        camera.reset();
        assert!((camera.eye() - eye).length() < 1e-5);
        assert!(OrbitCamera::looking(eye, eye, 0.6).is_none());
        assert!(OrbitCamera::looking(eye, target, f32::NAN).is_none());
        assert!(OrbitCamera::looking(Vec3::new(f32::INFINITY, 0.0, 0.0), target, 0.6).is_none());
        // Straight above: held short of the pole.
        let above = OrbitCamera::looking(Vec3::new(0.0, 3.0, 0.0), Vec3::ZERO, 0.6).unwrap();
        assert!(above.pitch <= PITCH_LIMIT && above.eye().is_finite());
    }

    #[test]
    fn pan_moves_the_target_with_the_pointer() {
        let mut camera = OrbitCamera::new(Vec3::ZERO, 4.0);
        let before = project(&camera, Vec3::ZERO);
        camera.pan(50.0, 0.0, 500.0);
        let after = project(&camera, Vec3::ZERO);
        // Dragging right by 50 px of 500 moves the world right by ~0.2 in NDC.
        assert!((after.x - before.x - 0.2).abs() < 0.02, "{before} -> {after}");
        assert!((after.y - before.y).abs() < 1e-4);
    }
}
