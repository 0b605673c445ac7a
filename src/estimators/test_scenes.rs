//! Small synthetic two-view scenes with known truth, private to the
//! estimator tests: a pinhole camera K, cam1 at the origin, cam2 moved by a
//! known `cam2_from_cam1`, pixel noise and gross outliers.

use super::{Correspondence, SplitMix64};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector2, Vector3};

pub const WIDTH: f64 = 640.0;
pub const HEIGHT: f64 = 480.0;
pub const FOCAL_PX: f64 = 800.0;

pub fn intrinsics() -> Matrix3<f64> {
    Matrix3::new(FOCAL_PX, 0.0, WIDTH / 2.0, 0.0, FOCAL_PX, HEIGHT / 2.0, 0.0, 0.0, 1.0)
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Structure {
    /// Points spread through a volume, depths 4..8.
    General,
    /// Points on one tilted plane.
    Planar,
    /// General points but cam2 only rotates (no baseline).
    PureRotation,
}

pub struct TwoViewScene {
    pub k: Matrix3<f64>,
    pub cam2_from_cam1: Isometry3<f64>,
    /// In cam1's frame (= world). Meaningless for outliers.
    pub points: Vec<Vector3<f64>>,
    pub px1: Vec<Vector2<f64>>,
    pub px2: Vec<Vector2<f64>>,
    pub is_inlier: Vec<bool>,
}

pub fn gaussian(rng: &mut SplitMix64) -> f64 {
    // Box-Muller.
    let u1 = rng.unit_f64().max(1e-300);
    let u2 = rng.unit_f64();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

pub fn random_unit(rng: &mut SplitMix64) -> Vector3<f64> {
    loop {
        let v = Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng));
        if v.norm() > 1e-6 {
            return v.normalize();
        }
    }
}

pub fn project(k: &Matrix3<f64>, p_cam: &Vector3<f64>) -> Vector2<f64> {
    let q = k * p_cam;
    Vector2::new(q.x / q.z, q.y / q.z)
}

pub fn inside(p: &Vector2<f64>) -> bool {
    p.x >= 0.0 && p.x < WIDTH && p.y >= 0.0 && p.y < HEIGHT
}

/// A scene of `n` correspondences, `outlier_ratio` of them replaced by a
/// random pixel in image 2, every pixel perturbed by N(0, noise_px^2).
pub fn two_view_scene(seed: u64, n: usize, outlier_ratio: f64, noise_px: f64, structure: Structure) -> TwoViewScene {
    let mut rng = SplitMix64::new(seed);
    let k = intrinsics();
    let k_inv = k.try_inverse().expect("K is invertible");
    // ~10 degrees of rotation about a random axis, a unit sideways baseline.
    let rotation = UnitQuaternion::from_scaled_axis(random_unit(&mut rng) * 10f64.to_radians());
    let translation = match structure {
        Structure::PureRotation => Vector3::zeros(),
        _ => Vector3::new(1.0, 0.2 * gaussian(&mut rng), 0.2 * gaussian(&mut rng)),
    };
    let cam2_from_cam1 = Isometry3::from_parts(Translation3::from(translation), rotation);
    let num_outliers = (n as f64 * outlier_ratio).round() as usize;
    let mut scene =
        TwoViewScene { k, cam2_from_cam1, points: Vec::new(), px1: Vec::new(), px2: Vec::new(), is_inlier: Vec::new() };
    while scene.points.len() < n {
        let pixel = Vector2::new(rng.unit_f64() * WIDTH, rng.unit_f64() * HEIGHT);
        let ray = k_inv * Vector3::new(pixel.x, pixel.y, 1.0);
        let depth = match structure {
            Structure::Planar => {
                // Plane 0.3 x + 0.2 y - z + 6 = 0 (normal tilted from the optical axis).
                let d = 6.0 / (1.0 - 0.3 * ray.x - 0.2 * ray.y);
                if !(d > 0.0) {
                    continue;
                }
                d
            }
            _ => 4.0 + 4.0 * rng.unit_f64(),
        };
        let point = ray * depth;
        let in2 = cam2_from_cam1 * nalgebra::Point3::from(point);
        if in2.z <= 0.1 {
            continue;
        }
        let p2 = project(&k, &in2.coords);
        if !inside(&p2) {
            continue;
        }
        scene.points.push(point);
        scene.px1.push(pixel + Vector2::new(gaussian(&mut rng), gaussian(&mut rng)) * noise_px);
        scene.px2.push(p2 + Vector2::new(gaussian(&mut rng), gaussian(&mut rng)) * noise_px);
        scene.is_inlier.push(true);
    }
    // Outliers spread through the list, not bunched at the end.
    let mut placed = 0;
    while placed < num_outliers {
        let i = rng.below(n);
        if scene.is_inlier[i] {
            scene.is_inlier[i] = false;
            scene.px2[i] = Vector2::new(rng.unit_f64() * WIDTH, rng.unit_f64() * HEIGHT);
            placed += 1;
        }
    }
    scene
}

impl TwoViewScene {
    pub fn pixels(&self) -> Vec<Correspondence> {
        self.px1.iter().zip(&self.px2).map(|(a, b)| Correspondence::new(*a, *b)).collect()
    }
    pub fn normalised(&self) -> Vec<Correspondence> {
        let k_inv = self.k.try_inverse().expect("K is invertible");
        let n = |p: &Vector2<f64>| {
            let q = k_inv * Vector3::new(p.x, p.y, 1.0);
            Vector2::new(q.x / q.z, q.y / q.z)
        };
        self.px1.iter().zip(&self.px2).map(|(a, b)| Correspondence::new(n(a), n(b))).collect()
    }
    /// Fraction of true inliers the mask recovered, and of the mask's inliers that are true.
    pub fn recall_precision(&self, mask: &[bool]) -> (f64, f64) {
        let tp = mask.iter().zip(&self.is_inlier).filter(|(m, t)| **m && **t).count() as f64;
        let truth = self.is_inlier.iter().filter(|t| **t).count() as f64;
        let found = mask.iter().filter(|m| **m).count() as f64;
        (tp / truth.max(1.0), tp / found.max(1.0))
    }
}

/// Angle of the rotation `a^-1 b`, degrees.
pub fn rotation_error_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b).to_degrees()
}

/// Angle between two translation directions, degrees (sign matters).
pub fn direction_error_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let c = a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}
