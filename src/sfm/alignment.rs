//! Similarity alignment (Umeyama 1991) of one set of points onto another, and
//! the pose-error figures that compare a reconstruction with a reference
//! after such an alignment: SfM fixes poses only up to a similarity, so
//! errors are meaningful only once that freedom is taken out.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::geometry::reconstruction::ImageId;
use crate::geometry::{Reconstruction, Rigid3};

/// `x_tgt = scale * rotation * x_src + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sim3 {
    pub scale: f64,
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Sim3 {
    pub fn transform_point(&self, point: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * point) + self.translation
    }

    /// `cam_from_world` for a world moved by this similarity (`tgt_from_src`):
    /// the camera keeps its rotation relative to the scene, the translation scales.
    pub fn transform_pose(&self, cam_from_src: &Rigid3) -> Rigid3 {
        let rotation = cam_from_src.rotation * self.rotation.inverse();
        let translation = self.scale * cam_from_src.translation - rotation * self.translation;
        Rigid3::new(rotation, translation)
    }
}

/// The least-squares similarity `tgt_from_src`; `None` for fewer than three
/// points or a degenerate (collinear or coincident) source set.
pub fn umeyama(src: &[Vector3<f64>], tgt: &[Vector3<f64>]) -> Option<Sim3> {
    if src.len() < 3 || src.len() != tgt.len() {
        return None;
    }
    let n = src.len() as f64;
    let mean_src = src.iter().sum::<Vector3<f64>>() / n;
    let mean_tgt = tgt.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    let mut var_src = 0.0;
    for (s, t) in src.iter().zip(tgt) {
        let ds = s - mean_src;
        cov += (t - mean_tgt) * ds.transpose();
        var_src += ds.norm_squared();
    }
    cov /= n;
    var_src /= n;
    if !(var_src > 0.0) {
        return None;
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u.determinant() * v_t.determinant()) < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let rotation = u * d * v_t;
    let scale = (svd.singular_values.component_mul(&d.diagonal())).sum() / var_src;
    let rotation = UnitQuaternion::from_matrix(&rotation);
    let translation = mean_tgt - scale * (rotation * mean_src);
    Some(Sim3 { scale, rotation, translation })
}

/// Pose errors of `estimate` against `reference` over the images both hold (by id).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseErrors {
    pub reference_from_estimate: Sim3,
    /// Per image: rotation error, degrees.
    pub rotation_error_deg: BTreeMap<ImageId, f64>,
    /// Per image: centre distance after alignment, in the reference's units.
    pub centre_error: BTreeMap<ImageId, f64>,
    /// The largest distance of a reference centre from their mean (the scene's extent).
    pub reference_extent: f64,
}

impl PoseErrors {
    pub fn median_rotation_error_deg(&self) -> f64 {
        median(self.rotation_error_deg.values().copied().collect())
    }
    pub fn max_rotation_error_deg(&self) -> f64 {
        self.rotation_error_deg.values().copied().fold(0.0, f64::max)
    }
    pub fn max_relative_centre_error(&self) -> f64 {
        self.centre_error.values().copied().fold(0.0, f64::max) / self.reference_extent.max(f64::MIN_POSITIVE)
    }
}

pub fn median(mut values: Vec<f64>) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// Aligns the camera centres of `estimate` to those of `reference` and
/// measures rotation and centre errors; `None` with fewer than three common images.
pub fn pose_errors(estimate: &Reconstruction, reference: &Reconstruction) -> Option<PoseErrors> {
    let common: Vec<ImageId> = estimate.images.keys().filter(|id| reference.images.contains_key(id)).copied().collect();
    let src: Vec<Vector3<f64>> = common.iter().map(|id| estimate.images[id].centre_in_world()).collect();
    let tgt: Vec<Vector3<f64>> = common.iter().map(|id| reference.images[id].centre_in_world()).collect();
    let sim = umeyama(&src, &tgt)?;
    let mean_tgt = tgt.iter().sum::<Vector3<f64>>() / tgt.len() as f64;
    let reference_extent = tgt.iter().map(|t| (t - mean_tgt).norm()).fold(0.0, f64::max);
    let mut rotation_error_deg = BTreeMap::new();
    let mut centre_error = BTreeMap::new();
    for (i, id) in common.iter().enumerate() {
        let aligned = sim.transform_pose(&estimate.images[id].cam_from_world);
        let truth = &reference.images[id].cam_from_world;
        rotation_error_deg.insert(*id, aligned.rotation.angle_to(&truth.rotation).to_degrees());
        centre_error.insert(*id, (sim.transform_point(&src[i]) - tgt[i]).norm());
    }
    Some(PoseErrors { reference_from_estimate: sim, rotation_error_deg, centre_error, reference_extent })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact data: the recovered similarity matches to rounding.
    const EXACT_TOL: f64 = 1e-9;

    #[test]
    fn umeyama_recovers_a_known_similarity() {
        let truth = Sim3 {
            scale: 2.5,
            rotation: UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 0.9)),
            translation: Vector3::new(1.0, -2.0, 0.5),
        };
        let src: Vec<Vector3<f64>> =
            (0..10).map(|i| Vector3::new((i as f64).sin(), (i as f64 * 0.7).cos(), i as f64 * 0.1)).collect();
        let tgt: Vec<Vector3<f64>> = src.iter().map(|p| truth.transform_point(p)).collect();
        let sim = umeyama(&src, &tgt).unwrap();
        assert!((sim.scale - truth.scale).abs() < EXACT_TOL);
        assert!(sim.rotation.angle_to(&truth.rotation) < EXACT_TOL);
        assert!((sim.translation - truth.translation).norm() < EXACT_TOL);
        assert!(umeyama(&src[..2], &tgt[..2]).is_none());
    }

    #[test]
    fn transformed_poses_see_transformed_points_identically() {
        let sim = Sim3 {
            scale: 0.5,
            rotation: UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.4, -0.3)),
            translation: Vector3::new(0.2, 0.0, 3.0),
        };
        let pose =
            Rigid3::new(UnitQuaternion::from_scaled_axis(Vector3::new(-0.5, 0.2, 0.1)), Vector3::new(0.3, 0.1, 4.0));
        let point = Vector3::new(0.4, -0.7, 1.1);
        let before = pose.transform_point(&point);
        let after = sim.transform_pose(&pose).transform_point(&sim.transform_point(&point));
        assert!((after - sim.scale * before).norm() < EXACT_TOL);
    }
}
