//! Camera models with COLMAP's ids, names and parameter order, so that a
//! model written here means the same thing in COLMAP, and back. Each model
//! maps a point in camera coordinates (x right, y down, z forward) to a pixel
//! (origin at the top-left corner of the top-left pixel, as COLMAP), and back
//! by iterative undistortion. The analytic Jacobians are what bundle
//! adjustment differentiates through; tests check them against finite differences.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, SMatrix, Vector2, Vector3};

use crate::error::{Error, Result};

/// Points closer to the image plane than this (in camera z) do not project:
/// they are behind the camera or at its centre.
pub const MIN_PROJECTION_DEPTH: f64 = 1e-12;

/// Undistortion stops when a Newton step moves less than this (normalised
/// image units, so about 1e-9 px at a 1000 px focal length).
const UNDISTORT_STEP_TOL: f64 = 1e-12;
const UNDISTORT_MAX_ITERATIONS: usize = 100;

/// The most parameters a model has (OPENCV's eight).
pub const MAX_CAMERA_PARAMS: usize = 8;
/// The most distortion parameters a model has (OPENCV's k1, k2, p1, p2).
const MAX_DISTORTION_PARAMS: usize = 4;

/// d pixel / d params, a column per parameter in the model's order; the
/// columns past [`CameraModel::num_params`] are zero. Fixed size, so bundle
/// adjustment's millions of projections allocate nothing.
pub type ParamJacobian = SMatrix<f64, 2, MAX_CAMERA_PARAMS>;

/// COLMAP's camera models, with COLMAP's numeric ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CameraModel {
    /// f, cx, cy
    SimplePinhole = 0,
    /// fx, fy, cx, cy
    Pinhole = 1,
    /// f, cx, cy, k
    SimpleRadial = 2,
    /// f, cx, cy, k1, k2
    Radial = 3,
    /// fx, fy, cx, cy, k1, k2, p1, p2
    Opencv = 4,
}

impl CameraModel {
    pub const ALL: [CameraModel; 5] =
        [Self::SimplePinhole, Self::Pinhole, Self::SimpleRadial, Self::Radial, Self::Opencv];

    pub fn id(self) -> i32 {
        self as i32
    }

    pub fn from_id(id: i32) -> Option<Self> {
        Self::ALL.into_iter().find(|model| model.id() == id)
    }

    /// The name COLMAP writes in `cameras.txt`.
    pub fn name(self) -> &'static str {
        match self {
            Self::SimplePinhole => "SIMPLE_PINHOLE",
            Self::Pinhole => "PINHOLE",
            Self::SimpleRadial => "SIMPLE_RADIAL",
            Self::Radial => "RADIAL",
            Self::Opencv => "OPENCV",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|model| model.name() == name)
    }

    /// Parameter names in COLMAP's order.
    pub fn param_names(self) -> &'static [&'static str] {
        match self {
            Self::SimplePinhole => &["f", "cx", "cy"],
            Self::Pinhole => &["fx", "fy", "cx", "cy"],
            Self::SimpleRadial => &["f", "cx", "cy", "k"],
            Self::Radial => &["f", "cx", "cy", "k1", "k2"],
            Self::Opencv => &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"],
        }
    }

    pub fn num_params(self) -> usize {
        self.param_names().len()
    }

    /// Whether one focal length serves both axes.
    fn single_focal(self) -> bool {
        matches!(self, Self::SimplePinhole | Self::SimpleRadial | Self::Radial)
    }

    /// Index of the first distortion parameter.
    fn first_distortion_index(self) -> usize {
        if self.single_focal() {
            3
        } else {
            4
        }
    }
}

/// Intrinsics of one physical camera at one image size.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub model: CameraModel,
    pub width: u32,
    pub height: u32,
    /// In [`CameraModel::param_names`] order.
    pub params: Vec<f64>,
    /// True when the focal length is a guess (no usable EXIF) that bundle
    /// adjustment should refine. Not stored by COLMAP's formats.
    pub focal_is_prior: bool,
}

impl Camera {
    /// Checks the parameter count and that focal lengths are positive and finite.
    pub fn new(model: CameraModel, width: u32, height: u32, params: Vec<f64>) -> Result<Self> {
        let camera = Self { model, width, height, params, focal_is_prior: false };
        camera.check()?;
        Ok(camera)
    }

    pub fn simple_pinhole(focal_px: f64, width: u32, height: u32) -> Self {
        Self {
            model: CameraModel::SimplePinhole,
            width,
            height,
            params: vec![focal_px, width as f64 / 2.0, height as f64 / 2.0],
            focal_is_prior: false,
        }
    }

    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Self {
        Self { model: CameraModel::Pinhole, width, height, params: vec![fx, fy, cx, cy], focal_is_prior: false }
    }

    pub fn check(&self) -> Result<()> {
        if self.params.len() != self.model.num_params() {
            return Err(Error::InvalidInput {
                detail: format!(
                    "a {} camera takes {} parameters ({}), got {}",
                    self.model.name(),
                    self.model.num_params(),
                    self.model.param_names().join(", "),
                    self.params.len()
                ),
            });
        }
        if self.params.iter().any(|p| !p.is_finite()) || self.focal_xy().iter().any(|f| *f <= 0.0) {
            return Err(Error::InvalidInput {
                detail: format!(
                    "{} camera parameters {:?} must be finite with positive focal lengths",
                    self.model.name(),
                    self.params
                ),
            });
        }
        Ok(())
    }

    /// (fx, fy) in pixels.
    pub fn focal_xy(&self) -> Vector2<f64> {
        if self.model.single_focal() {
            Vector2::new(self.params[0], self.params[0])
        } else {
            Vector2::new(self.params[0], self.params[1])
        }
    }

    /// Mean focal length in pixels.
    pub fn focal_px(&self) -> f64 {
        let f = self.focal_xy();
        0.5 * (f.x + f.y)
    }

    pub fn principal_point(&self) -> Vector2<f64> {
        let i = if self.model.single_focal() { 1 } else { 2 };
        Vector2::new(self.params[i], self.params[i + 1])
    }

    /// Moves the principal point to `at` (pixels).
    pub fn set_principal_point(&mut self, at: Vector2<f64>) {
        let i = if self.model.single_focal() { 1 } else { 2 };
        self.params[i] = at.x;
        self.params[i + 1] = at.y;
    }

    /// The pinhole part as a matrix `K` (distortion left out).
    pub fn calibration_matrix(&self) -> Matrix3<f64> {
        let f = self.focal_xy();
        let c = self.principal_point();
        Matrix3::new(f.x, 0.0, c.x, 0.0, f.y, c.y, 0.0, 0.0, 1.0)
    }

    fn distortion(&self) -> &[f64] {
        &self.params[self.model.first_distortion_index()..]
    }

    /// The distortion coefficients (k1, k2, p1, p2), zero where the model has none.
    fn coefficients(&self) -> (f64, f64, f64, f64) {
        let dist = self.distortion();
        match self.model {
            CameraModel::SimplePinhole | CameraModel::Pinhole => (0.0, 0.0, 0.0, 0.0),
            CameraModel::SimpleRadial => (dist[0], 0.0, 0.0, 0.0),
            CameraModel::Radial => (dist[0], dist[1], 0.0, 0.0),
            CameraModel::Opencv => (dist[0], dist[1], dist[2], dist[3]),
        }
    }

    /// Distorts normalised coordinates (the point alone).
    fn distort_point(&self, uv: &Vector2<f64>) -> Vector2<f64> {
        let (u, v) = (uv.x, uv.y);
        let r2 = u * u + v * v;
        let (k1, k2, p1, p2) = self.coefficients();
        let radial = k1 * r2 + k2 * r2 * r2;
        let tangential_u = 2.0 * p1 * u * v + p2 * (r2 + 2.0 * u * u);
        let tangential_v = 2.0 * p2 * u * v + p1 * (r2 + 2.0 * v * v);
        Vector2::new(u * (1.0 + radial) + tangential_u, v * (1.0 + radial) + tangential_v)
    }

    /// Distorts normalised coordinates; returns the distorted point, its
    /// Jacobian with respect to the undistorted point, and with respect to
    /// the distortion parameters (a column each, zero past the model's own).
    fn distort(&self, uv: &Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>, SMatrix<f64, 2, MAX_DISTORTION_PARAMS>) {
        let (u, v) = (uv.x, uv.y);
        let r2 = u * u + v * v;
        let n = self.distortion().len();
        let (k1, k2, p1, p2) = self.coefficients();
        let radial = k1 * r2 + k2 * r2 * r2;
        let d_radial_d_r2 = k1 + 2.0 * k2 * r2;
        let distorted = self.distort_point(uv);
        // d r2 / du = 2u, d r2 / dv = 2v.
        let d_uv = Matrix2::new(
            1.0 + radial + u * d_radial_d_r2 * 2.0 * u + 2.0 * p1 * v + 6.0 * p2 * u,
            u * d_radial_d_r2 * 2.0 * v + 2.0 * p1 * u + 2.0 * p2 * v,
            v * d_radial_d_r2 * 2.0 * u + 2.0 * p2 * v + 2.0 * p1 * u,
            1.0 + radial + v * d_radial_d_r2 * 2.0 * v + 2.0 * p2 * u + 6.0 * p1 * v,
        );
        let mut d_params = SMatrix::<f64, 2, MAX_DISTORTION_PARAMS>::zeros();
        if n >= 1 {
            d_params.set_column(0, &Vector2::new(u * r2, v * r2));
        }
        if n >= 2 {
            d_params.set_column(1, &Vector2::new(u * r2 * r2, v * r2 * r2));
        }
        if n >= 4 {
            d_params.set_column(2, &Vector2::new(2.0 * u * v, r2 + 2.0 * v * v));
            d_params.set_column(3, &Vector2::new(r2 + 2.0 * u * u, 2.0 * u * v));
        }
        (distorted, d_uv, d_params)
    }

    /// Pixel of a point in camera coordinates; `None` behind the camera.
    pub fn img_from_cam(&self, point_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        if point_cam.z < MIN_PROJECTION_DEPTH {
            return None;
        }
        let uv = Vector2::new(point_cam.x / point_cam.z, point_cam.y / point_cam.z);
        Some(self.focal_xy().component_mul(&self.distort_point(&uv)) + self.principal_point())
    }

    /// The pixel, its Jacobian with respect to the camera-frame point (2x3),
    /// and with respect to the parameters (in parameter order; see [`ParamJacobian`]).
    pub fn img_from_cam_with_jacobians(
        &self,
        point_cam: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>, ParamJacobian)> {
        if point_cam.z < MIN_PROJECTION_DEPTH {
            return None;
        }
        let inv_z = 1.0 / point_cam.z;
        let uv = Vector2::new(point_cam.x * inv_z, point_cam.y * inv_z);
        let d_uv_d_point = Matrix2x3::new(inv_z, 0.0, -uv.x * inv_z, 0.0, inv_z, -uv.y * inv_z);
        let (distorted, d_dist_d_uv, d_dist_d_k) = self.distort(&uv);
        let focal = self.focal_xy();
        let focal_diag = Matrix2::from_diagonal(&focal);
        let pixel = focal.component_mul(&distorted) + self.principal_point();
        let d_pixel_d_point = focal_diag * d_dist_d_uv * d_uv_d_point;

        let mut d_pixel_d_params = ParamJacobian::zeros();
        let first_pp = if self.model.single_focal() {
            d_pixel_d_params.set_column(0, &distorted);
            1
        } else {
            d_pixel_d_params.set_column(0, &Vector2::new(distorted.x, 0.0));
            d_pixel_d_params.set_column(1, &Vector2::new(0.0, distorted.y));
            2
        };
        d_pixel_d_params.set_column(first_pp, &Vector2::new(1.0, 0.0));
        d_pixel_d_params.set_column(first_pp + 1, &Vector2::new(0.0, 1.0));
        let first_k = self.model.first_distortion_index();
        let d_pixel_d_k = focal_diag * d_dist_d_k;
        for j in 0..self.distortion().len() {
            d_pixel_d_params.set_column(first_k + j, &d_pixel_d_k.column(j));
        }
        Some((pixel, d_pixel_d_point, d_pixel_d_params))
    }

    /// Normalised image coordinates (the point on the z = 1 plane) of a
    /// pixel, undoing distortion by Newton iteration.
    pub fn cam_from_img(&self, pixel: &Vector2<f64>) -> Vector2<f64> {
        let target = (pixel - self.principal_point()).component_div(&self.focal_xy());
        if matches!(self.model, CameraModel::SimplePinhole | CameraModel::Pinhole) {
            return target;
        }
        let mut uv = target;
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let (distorted, jacobian, _) = self.distort(&uv);
            let Some(inverse) = jacobian.try_inverse() else { break };
            let step = inverse * (distorted - target);
            uv -= step;
            if step.norm() < UNDISTORT_STEP_TOL {
                break;
            }
        }
        uv
    }

    /// Unit viewing ray of a pixel in camera coordinates.
    pub fn ray_from_img(&self, pixel: &Vector2<f64>) -> Vector3<f64> {
        self.cam_from_img(pixel).push(1.0).normalize()
    }

    /// The same camera for an image scaled by `scale` (e.g. a downscaled
    /// working copy): focal lengths and principal point scale, distortion
    /// (defined on normalised coordinates) does not.
    pub fn scaled(&self, scale: f64, width: u32, height: u32) -> Self {
        let mut out = self.clone();
        out.width = width;
        out.height = height;
        for p in out.params.iter_mut().take(self.model.first_distortion_index()) {
            *p *= scale;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central differences with this step have truncation error ~h^2 times
    /// the third derivative and roundoff ~1e-16 / h; 1e-6 balances them.
    const FD_STEP: f64 = 1e-6;
    /// Relative agreement expected between analytic and central-difference
    /// Jacobians at that step (observed ~1e-9; margin for the distortion terms).
    const FD_REL_TOL: f64 = 1e-6;
    /// Unprojecting a projected pixel comes back within this, in pixels.
    const ROUND_TRIP_PX_TOL: f64 = 1e-8;

    fn cameras() -> Vec<Camera> {
        vec![
            Camera::new(CameraModel::SimplePinhole, 640, 480, vec![500.0, 320.0, 240.0]).unwrap(),
            Camera::new(CameraModel::Pinhole, 640, 480, vec![510.0, 490.0, 318.0, 242.0]).unwrap(),
            Camera::new(CameraModel::SimpleRadial, 640, 480, vec![505.0, 321.0, 239.0, -0.08]).unwrap(),
            Camera::new(CameraModel::Radial, 640, 480, vec![505.0, 321.0, 239.0, -0.1, 0.03]).unwrap(),
            Camera::new(CameraModel::Opencv, 640, 480, vec![510.0, 495.0, 322.0, 238.0, -0.12, 0.04, 0.002, -0.0015])
                .unwrap(),
        ]
    }

    fn points() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(0.1, -0.2, 2.0),
            Vector3::new(-0.5, 0.3, 1.5),
            Vector3::new(0.02, 0.01, 4.0),
            Vector3::new(0.6, 0.4, 1.8),
        ]
    }

    fn assert_close(analytic: f64, numeric: f64, what: &str) {
        let scale = analytic.abs().max(numeric.abs()).max(1.0);
        assert!(
            (analytic - numeric).abs() <= FD_REL_TOL * scale,
            "{what}: analytic {analytic} vs finite difference {numeric}"
        );
    }

    #[test]
    fn ids_names_and_parameter_counts_match_colmap() {
        let expected =
            [(0, "SIMPLE_PINHOLE", 3), (1, "PINHOLE", 4), (2, "SIMPLE_RADIAL", 4), (3, "RADIAL", 5), (4, "OPENCV", 8)];
        for (id, name, count) in expected {
            let model = CameraModel::from_id(id).unwrap();
            assert_eq!((model.name(), model.num_params()), (name, count));
            assert_eq!(CameraModel::from_name(name), Some(model));
        }
        assert_eq!(CameraModel::from_id(5), None);
        assert!(Camera::new(CameraModel::Pinhole, 10, 10, vec![1.0, 2.0, 3.0]).is_err());
        assert!(Camera::new(CameraModel::SimplePinhole, 10, 10, vec![-1.0, 2.0, 3.0]).is_err());
    }

    #[test]
    fn pinhole_projection_is_k_times_the_point() {
        let camera = &cameras()[1];
        let point = Vector3::new(0.4, -0.2, 2.0);
        let pixel = camera.img_from_cam(&point).unwrap();
        let homogeneous = camera.calibration_matrix() * point;
        assert!((pixel - homogeneous.xy() / homogeneous.z).norm() < 1e-12);
        assert!(camera.img_from_cam(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn unproject_inverts_project_for_every_model() {
        for camera in cameras() {
            for point in points() {
                let pixel = camera.img_from_cam(&point).unwrap();
                let uv = camera.cam_from_img(&pixel);
                let reprojected = camera.img_from_cam(&uv.push(1.0)).unwrap();
                assert!(
                    (reprojected - pixel).norm() < ROUND_TRIP_PX_TOL,
                    "{:?}: {pixel} -> {reprojected}",
                    camera.model
                );
                let expected = point.xy() / point.z;
                assert!((uv - expected).norm() < ROUND_TRIP_PX_TOL / camera.focal_px(), "{:?}", camera.model);
            }
        }
    }

    #[test]
    fn point_jacobian_matches_finite_differences() {
        for camera in cameras() {
            for point in points() {
                let (_, d_point, _) = camera.img_from_cam_with_jacobians(&point).unwrap();
                for axis in 0..3 {
                    let mut plus = point;
                    let mut minus = point;
                    plus[axis] += FD_STEP;
                    minus[axis] -= FD_STEP;
                    let numeric =
                        (camera.img_from_cam(&plus).unwrap() - camera.img_from_cam(&minus).unwrap()) / (2.0 * FD_STEP);
                    for row in 0..2 {
                        assert_close(
                            d_point[(row, axis)],
                            numeric[row],
                            &format!("{:?} d pixel[{row}] / d point[{axis}]", camera.model),
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn parameter_jacobian_matches_finite_differences() {
        for camera in cameras() {
            for point in points() {
                let (_, _, d_params) = camera.img_from_cam_with_jacobians(&point).unwrap();
                let unused = d_params.columns(camera.model.num_params(), MAX_CAMERA_PARAMS - camera.model.num_params());
                assert!(unused.iter().all(|v| *v == 0.0), "{:?}: columns past its parameters", camera.model);
                for j in 0..camera.params.len() {
                    let mut plus = camera.clone();
                    let mut minus = camera.clone();
                    plus.params[j] += FD_STEP;
                    minus.params[j] -= FD_STEP;
                    let numeric =
                        (plus.img_from_cam(&point).unwrap() - minus.img_from_cam(&point).unwrap()) / (2.0 * FD_STEP);
                    for row in 0..2 {
                        let name = camera.model.param_names()[j];
                        assert_close(
                            d_params[(row, j)],
                            numeric[row],
                            &format!("{:?} d pixel[{row}] / d {name}", camera.model),
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn scaling_a_camera_scales_its_pixels() {
        let camera = &cameras()[4];
        let half = camera.scaled(0.5, 320, 240);
        let point = points()[1];
        let full_px = camera.img_from_cam(&point).unwrap();
        let half_px = half.img_from_cam(&point).unwrap();
        assert!((full_px * 0.5 - half_px).norm() < 1e-9);
    }
}
