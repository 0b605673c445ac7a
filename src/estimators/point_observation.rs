//! What every absolute-pose solver fits: a 3D point and where it is seen,
//! and the reprojection residual they all score by. Its own file so that
//! P3P and the DLT (which runs P3P inside its RANSAC) share it without
//! naming each other in a circle.

use nalgebra::{Isometry3, Point3, Vector2, Vector3};

/// A 3D point and where it is seen, in normalised image coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointObservation {
    pub point_world: Vector3<f64>,
    pub point_image: Vector2<f64>,
}

/// Observed minus projected, `None` behind the camera.
pub fn reprojection_residual(cam_from_world: &Isometry3<f64>, s: &PointObservation) -> Option<Vector2<f64>> {
    let p = cam_from_world * Point3::from(s.point_world);
    (p.z > 0.0).then(|| Vector2::new(p.x / p.z, p.y / p.z) - s.point_image)
}
