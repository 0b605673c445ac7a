//! Rigid transforms named for what they map: a `Rigid3` held in a variable
//! called `cam_from_world` takes world points into the camera frame, and
//! `cam_from_world * world_from_obj` reads as `cam_from_obj`, so a wrong
//! product reads wrong. Rotations are unit quaternions in COLMAP's
//! convention: Hamilton product, stored and written as (w, x, y, z).

use std::ops::Mul;

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// A quaternion whose norm is this close to 1 is unit to rounding: products
/// and normalisations of f64 quaternions land within a few ulps.
const UNIT_NORM_TOL: f64 = 8.0 * f64::EPSILON;

/// `x_tgt = rotation * x_src + translation`, named for what it maps:
/// a `cam_from_world` takes world points into the camera's frame.
///
/// ```
/// use instant3d::geometry::Rigid3;
/// use nalgebra::{UnitQuaternion, Vector3};
///
/// // A camera 5 units back along z, turned a quarter turn about y.
/// let world_from_cam = Rigid3::new(UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.0), Vector3::new(0.0, 0.0, -5.0));
/// let cam_from_world = world_from_cam.inverse();
/// // The camera's centre is where `world_from_cam` puts the camera's origin.
/// let centre = cam_from_world.origin_of_target_in_source();
/// assert!((centre - Vector3::new(0.0, 0.0, -5.0)).norm() < 1e-12);
/// // Products read like the names: cam_from_world * world_from_cam = cam_from_cam.
/// let identity = cam_from_world * world_from_cam;
/// let p = Vector3::new(1.0, 2.0, 3.0);
/// assert!((identity.transform_point(&p) - p).norm() < 1e-12);
/// // A world point in front of the camera lands on its +z axis.
/// let ahead = world_from_cam.transform_point(&Vector3::new(0.0, 0.0, 2.0));
/// assert!((cam_from_world.transform_point(&ahead) - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-12);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid3 {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Default for Rigid3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Rigid3 {
    pub fn identity() -> Self {
        Self { rotation: UnitQuaternion::identity(), translation: Vector3::zeros() }
    }

    pub fn new(rotation: UnitQuaternion<f64>, translation: Vector3<f64>) -> Self {
        Self { rotation, translation }
    }

    /// From a COLMAP quaternion `[qw, qx, qy, qz]` and a translation. A
    /// quaternion that is unit to rounding is kept bit for bit, so a file
    /// round trip is exact; others are normalised, as COLMAP does on reading.
    pub fn from_wxyz(qvec_wxyz: [f64; 4], translation: Vector3<f64>) -> Self {
        let [w, x, y, z] = qvec_wxyz;
        let q = Quaternion::new(w, x, y, z);
        let rotation = if (q.norm() - 1.0).abs() <= UNIT_NORM_TOL {
            UnitQuaternion::new_unchecked(q)
        } else {
            UnitQuaternion::from_quaternion(q)
        };
        Self { rotation, translation }
    }

    /// The quaternion as COLMAP writes it: `[qw, qx, qy, qz]`.
    pub fn wxyz(&self) -> [f64; 4] {
        let q = self.rotation.quaternion();
        [q.w, q.i, q.j, q.k]
    }

    /// From a rotation matrix that may be slightly off orthonormal (as
    /// measured or printed calibrations are): projected onto the nearest rotation.
    ///
    /// The projection is the polar factor `U V^T` of the SVD. (An iteration
    /// started from the identity, as `Rotation3::from_matrix_eps` does, has
    /// an exact 180-degree turn as a fixed point and returned the identity
    /// for it: NeRF-synthetic's lego test view r_0 looked the wrong way.)
    pub fn from_matrix_translation(rotation: &Matrix3<f64>, translation: Vector3<f64>) -> Self {
        let svd = rotation.svd(true, true);
        let nearest = match (svd.u, svd.v_t) {
            (Some(mut u), Some(v_t)) => {
                if (u * v_t).determinant() < 0.0 {
                    u.column_mut(2).neg_mut();
                }
                Rotation3::from_matrix_unchecked(u * v_t)
            }
            _ => Rotation3::from_matrix_eps(rotation, 1e-15, 100, Rotation3::identity()),
        };
        Self { rotation: UnitQuaternion::from_rotation_matrix(&nearest), translation }
    }

    /// From a 4x4 homogeneous matrix (its last row is ignored).
    pub fn from_matrix4(matrix: &Matrix4<f64>) -> Self {
        let rotation: Matrix3<f64> = matrix.fixed_view::<3, 3>(0, 0).into_owned();
        Self::from_matrix_translation(&rotation, matrix.fixed_view::<3, 1>(0, 3).into_owned())
    }

    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.rotation.to_rotation_matrix().into_inner()
    }

    /// `[R | t]`, the 3x4 form used by projection matrices.
    pub fn matrix3x4(&self) -> Matrix3x4<f64> {
        let mut out = Matrix3x4::zeros();
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation_matrix());
        out.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        out
    }

    pub fn matrix4(&self) -> Matrix4<f64> {
        let mut out = Matrix4::identity();
        out.fixed_view_mut::<3, 4>(0, 0).copy_from(&self.matrix3x4());
        out
    }

    /// Maps a point of the source frame into the target frame.
    pub fn transform_point(&self, point_src: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * point_src + self.translation
    }

    /// Maps a direction (no translation).
    pub fn transform_vector(&self, vector_src: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * vector_src
    }

    /// `src_from_tgt` for a `tgt_from_src`.
    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.inverse();
        Self { rotation, translation: -(rotation * self.translation) }
    }

    /// For a `cam_from_world`: where the camera centre is in the world.
    pub fn origin_of_target_in_source(&self) -> Vector3<f64> {
        -(self.rotation.inverse() * self.translation)
    }
}

/// `a_from_b * b_from_c = a_from_c`.
impl Mul for Rigid3 {
    type Output = Rigid3;
    fn mul(self, b_from_c: Rigid3) -> Rigid3 {
        Rigid3 {
            rotation: self.rotation * b_from_c.rotation,
            translation: self.rotation * b_from_c.translation + self.translation,
        }
    }
}

impl Mul<&Vector3<f64>> for &Rigid3 {
    type Output = Vector3<f64>;
    fn mul(self, point_src: &Vector3<f64>) -> Vector3<f64> {
        self.transform_point(point_src)
    }
}

/// `cam_from_world` for a camera at `eye` looking at `target`, in COLMAP's
/// camera axes (x right, y down, z forward). `up` is the world's up
/// direction; it must not be parallel to the viewing direction.
pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Rigid3 {
    let forward = (target - eye).normalize();
    let right = forward.cross(up).normalize();
    let down = forward.cross(&right);
    // Rows of cam_from_world's rotation are the camera axes in world coordinates.
    let rotation = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
    Rigid3 { rotation, translation: -(rotation * eye) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_turns_and_noisy_matrices_come_back_as_the_nearest_rotation() {
        let half_turns = [
            Vector3::x_axis(),
            Vector3::y_axis(),
            Vector3::z_axis(),
            nalgebra::Unit::new_normalize(Vector3::new(1.0, -2.0, 0.5)),
        ];
        for axis in half_turns {
            let truth = Rotation3::from_axis_angle(&axis, std::f64::consts::PI);
            let back = Rigid3::from_matrix_translation(truth.matrix(), Vector3::zeros());
            assert!((back.rotation_matrix() - truth.matrix()).norm() < 1e-12, "half turn about {axis:?}");
        }
        let truth = Rotation3::from_euler_angles(0.3, -1.1, 2.0);
        let noisy = truth.matrix() + Matrix3::new(1e-4, -2e-4, 0.0, 3e-4, 0.0, 1e-4, 0.0, -1e-4, 2e-4);
        let back = Rigid3::from_matrix_translation(&noisy, Vector3::zeros());
        assert!((back.rotation_matrix() - truth.matrix()).norm() < 1e-3);
        assert!((back.rotation_matrix().determinant() - 1.0).abs() < 1e-12);
    }

    /// Products of a few rotations stay within a few ulps of exact.
    const EXACT_TOL: f64 = 1e-12;

    fn sample() -> Rigid3 {
        Rigid3::from_wxyz([0.9, 0.1, -0.3, 0.2], Vector3::new(1.0, -2.0, 0.5))
    }

    #[test]
    fn quaternion_is_hamilton_wxyz() {
        // 90 degrees about z, written as COLMAP would: (cos 45, 0, 0, sin 45).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let rot_z = Rigid3::from_wxyz([h, 0.0, 0.0, h], Vector3::zeros());
        let mapped = rot_z.transform_point(&Vector3::x());
        assert!((mapped - Vector3::y()).norm() < EXACT_TOL, "{mapped}");
        // Hamilton: (rot_z * rot_x) applies x first.
        let rot_x = Rigid3::from_wxyz([h, h, 0.0, 0.0], Vector3::zeros());
        let both = rot_z * rot_x;
        let mapped = both.transform_point(&Vector3::y());
        // x-rotation takes y to z; z-rotation keeps z.
        assert!((mapped - Vector3::z()).norm() < EXACT_TOL, "{mapped}");
        assert!((rot_z.wxyz()[0] - h).abs() < EXACT_TOL && (rot_z.wxyz()[3] - h).abs() < EXACT_TOL);
        // A non-unit quaternion is normalised; a unit one kept bit for bit.
        let scaled = Rigid3::from_wxyz([2.0, 0.0, 0.0, 0.0], Vector3::zeros());
        assert_eq!(scaled.wxyz(), [1.0, 0.0, 0.0, 0.0]);
        let q = sample().wxyz();
        assert_eq!(Rigid3::from_wxyz(q, Vector3::zeros()).wxyz(), q);
    }

    #[test]
    fn inverse_and_composition_agree() {
        let a_from_b = sample();
        let b_from_a = a_from_b.inverse();
        let identity = a_from_b * b_from_a;
        assert!(identity.translation.norm() < EXACT_TOL);
        assert!(identity.rotation.angle() < EXACT_TOL);
        let p = Vector3::new(0.3, 0.7, -1.1);
        let via_matrix = a_from_b.matrix4() * p.push(1.0);
        assert!((via_matrix.xyz() - a_from_b.transform_point(&p)).norm() < EXACT_TOL);
        let back = Rigid3::from_matrix4(&a_from_b.matrix4());
        assert!((back.transform_point(&p) - a_from_b.transform_point(&p)).norm() < EXACT_TOL);
    }

    #[test]
    fn look_at_puts_the_target_on_the_optical_axis() {
        let eye = Vector3::new(3.0, -4.0, 2.0);
        let cam_from_world = look_at(&eye, &Vector3::zeros(), &Vector3::z());
        let target_cam = cam_from_world.transform_point(&Vector3::zeros());
        assert!(target_cam.x.abs() < EXACT_TOL && target_cam.y.abs() < EXACT_TOL);
        assert!((target_cam.z - eye.norm()).abs() < EXACT_TOL);
        assert!((cam_from_world.origin_of_target_in_source() - eye).norm() < EXACT_TOL);
        // World up appears as image up, i.e. negative camera y.
        let above = cam_from_world.transform_point(&Vector3::new(0.0, 0.0, 1.0));
        assert!(above.y < 0.0);
    }
}
