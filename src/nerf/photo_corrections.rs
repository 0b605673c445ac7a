//! Per-photo corrections learnt beside the field, for real captures whose
//! photos differ in exposure and white balance and whose SfM poses are not
//! perfect (the best trainers learn both):
//! - an appearance code per photo: a gain and an offset per colour channel
//!   that its samples' colours pass through before compositing
//!   ([`ColourCode`]; the gain is learnt as its logarithm);
//! - a pose correction per photo: a small rotation of its rays about the
//!   camera centre (an angle-axis vector, composed to first order, which is
//!   what the few thousandths of a radian it reaches need) and a shift of
//!   that centre, in unit-cube units.
//!
//! Each value has Adam's moments; after every step the photos' mean
//! log-gain, offset, rotation and shift are taken out, so the field holds
//! the average photo's appearance and the photos together cannot drift from
//! the frame the cameras gave: a photo the field never trained on (a
//! held-out one) is rendered with no code and its own pose.

use super::adam::{Adam, AdamSettings};
use super::render::{ColourCode, Ray, RayGrads};

/// Values of one photo's appearance code (log-gain 3, offset 3) and of its
/// pose correction (rotation 3, shift 3). Gradients are laid out as every
/// photo's code, then every photo's pose: [`PhotoCorrections::gradient_len`].
pub const CODE_VALUES: usize = 6;
pub const POSE_VALUES: usize = 6;

/// Adam's step size for the appearance codes (per step, in log-gain and
/// colour units): a tenth of a stop of exposure in about 50 steps.
pub const APPEARANCE_LEARNING_RATE: f32 = 2e-3;
/// Adam's step size for the poses (radians and unit-cube units per step).
pub const POSE_LEARNING_RATE: f32 = 1e-4;
/// Steps before the poses move: until the field has a shape, the gradient
/// on a pose says little about where the photo was taken.
pub const POSE_WARM_UP_STEPS: usize = 200;

/// Which corrections a trainer learns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CorrectionKinds {
    pub appearance: bool,
    pub poses: bool,
}

impl CorrectionKinds {
    pub fn any(self) -> bool {
        self.appearance || self.poses
    }
}

/// The corrections of every training photo, in the trainer's view order.
#[derive(Debug, Clone)]
pub struct PhotoCorrections {
    kinds: CorrectionKinds,
    /// Per photo: log-gain, offset.
    codes: Vec<f32>,
    /// Per photo: rotation (angle-axis, radians), shift (unit-cube units).
    poses: Vec<f32>,
    codes_adam: Adam,
    poses_adam: Adam,
}

impl PhotoCorrections {
    /// Every photo at the identity.
    pub fn new(photos: usize, kinds: CorrectionKinds) -> Self {
        Self {
            kinds,
            codes: vec![0.0; photos * CODE_VALUES],
            poses: vec![0.0; photos * POSE_VALUES],
            codes_adam: Adam::new(photos * CODE_VALUES),
            poses_adam: Adam::new(photos * POSE_VALUES),
        }
    }

    pub fn kinds(&self) -> CorrectionKinds {
        self.kinds
    }

    pub fn photos(&self) -> usize {
        self.codes.len() / CODE_VALUES
    }

    /// Floats of a gradient of every photo's corrections.
    pub fn gradient_len(&self) -> usize {
        self.codes.len() + self.poses.len()
    }

    /// Photo `photo`'s appearance code.
    pub fn colour_code(&self, photo: usize) -> ColourCode {
        let v = &self.codes[photo * CODE_VALUES..(photo + 1) * CODE_VALUES];
        ColourCode { gain: [0, 1, 2].map(|k| v[k].exp()), offset: [0, 1, 2].map(|k| v[3 + k]) }
    }

    /// Photo `photo`'s rotation (angle-axis, radians) and shift (unit-cube units).
    pub fn pose(&self, photo: usize) -> ([f32; 3], [f32; 3]) {
        let v = &self.poses[photo * POSE_VALUES..(photo + 1) * POSE_VALUES];
        ([0, 1, 2].map(|k| v[k]), [0, 1, 2].map(|k| v[3 + k]))
    }

    /// A ray of photo `photo` as its corrected pose casts it.
    pub fn correct_ray(&self, photo: usize, ray: Ray) -> Ray {
        if !self.kinds.poses {
            return ray;
        }
        let (rotation, shift) = self.pose(photo);
        Ray { origin: [0, 1, 2].map(|k| ray.origin[k] + shift[k]), dir: rotate(rotation, ray.dir) }
    }

    /// Adds to `grads` ([`PhotoCorrections::gradient_len`] floats) d loss / d
    /// photo `photo`'s corrections, from d loss / d its code's gain and
    /// offset (`d_code`, for `code`) and d loss / d the corrected ray `ray`.
    pub fn accumulate(
        &self,
        photo: usize,
        ray: &Ray,
        code: &ColourCode,
        d_code: &ColourCode,
        d_ray: &RayGrads,
        grads: &mut [f32],
    ) {
        let (codes, poses) = grads.split_at_mut(self.codes.len());
        if self.kinds.appearance {
            let into = &mut codes[photo * CODE_VALUES..(photo + 1) * CODE_VALUES];
            for k in 0..3 {
                into[k] += code.gain[k] * d_code.gain[k];
                into[3 + k] += d_code.offset[k];
            }
        }
        if self.kinds.poses {
            // A further rotation delta turns d into d + delta x d, so
            // d loss / d delta = d x (d loss / d d).
            let (d, g) = (ray.dir, d_ray.dir);
            let cross = [d[1] * g[2] - d[2] * g[1], d[2] * g[0] - d[0] * g[2], d[0] * g[1] - d[1] * g[0]];
            let into = &mut poses[photo * POSE_VALUES..(photo + 1) * POSE_VALUES];
            for k in 0..3 {
                into[k] += cross[k];
                into[3 + k] += d_ray.origin[k];
            }
        }
    }

    /// One Adam step on `grads` (laid out as [`PhotoCorrections::accumulate`]
    /// fills them) at training step `step`, both rates scaled by `schedule`
    /// (the field's learning rate now over its first); then the photos'
    /// means taken out.
    pub fn step(&mut self, grads: &[f32], step: usize, schedule: f32, settings: AdamSettings) {
        if grads.len() != self.gradient_len() || self.codes.is_empty() {
            return;
        }
        let t = super::adam::count(step);
        let (code_grads, pose_grads) = grads.split_at(self.codes.len());
        if self.kinds.appearance {
            self.codes_adam.step(&mut self.codes, code_grads, APPEARANCE_LEARNING_RATE * schedule, t, settings);
            take_out_mean(&mut self.codes, CODE_VALUES);
        }
        if self.kinds.poses && step >= POSE_WARM_UP_STEPS {
            // Adam's count starts when the poses do, so its first moves are not damped away.
            let t = super::adam::count(step - POSE_WARM_UP_STEPS);
            self.poses_adam.step(&mut self.poses, pose_grads, POSE_LEARNING_RATE * schedule, t, settings);
            take_out_mean(&mut self.poses, POSE_VALUES);
        }
    }
}

impl PhotoCorrections {
    /// Moves value `index` (in the gradient's layout) by `delta`, for tests
    /// that difference the loss.
    #[cfg(test)]
    pub(crate) fn nudge(&mut self, index: usize, delta: f32) {
        let codes = self.codes.len();
        if index < codes {
            self.codes[index] += delta;
        } else {
            self.poses[index - codes] += delta;
        }
    }

    /// One line on what the corrections learnt, for a log.
    pub fn summary(&self) -> String {
        let mut parts = Vec::new();
        if self.kinds.appearance {
            let gains: Vec<f32> = (0..self.photos()).flat_map(|p| self.colour_code(p).gain).collect();
            let offsets: Vec<f32> = (0..self.photos()).flat_map(|p| self.colour_code(p).offset).collect();
            let (lo, hi) = gains.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), g| (a.min(*g), b.max(*g)));
            let most = offsets.iter().fold(0f32, |m, o| m.max(o.abs()));
            parts.push(format!("appearance codes: gains {lo:.3}-{hi:.3}, offsets within +-{most:.3}"));
        }
        if self.kinds.poses {
            let mut angles: Vec<f32> = (0..self.photos())
                .map(|p| {
                    let r = self.pose(p).0;
                    (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt().to_degrees()
                })
                .collect();
            let mut shifts: Vec<f32> = (0..self.photos())
                .map(|p| {
                    let t = self.pose(p).1;
                    (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt()
                })
                .collect();
            angles.sort_by(f32::total_cmp);
            shifts.sort_by(f32::total_cmp);
            let median = |v: &[f32]| v.get(v.len() / 2).copied().unwrap_or(0.0);
            let last = |v: &[f32]| v.last().copied().unwrap_or(0.0);
            parts.push(format!(
                "pose corrections: rotation median {:.4} deg, max {:.4} deg; shift median {:.2e}, max {:.2e} (unit-cube units)",
                median(&angles),
                last(&angles),
                median(&shifts),
                last(&shifts)
            ));
        }
        parts.join("; ")
    }
}

/// Subtracts from each of a record's `width` values its mean over the records.
fn take_out_mean(values: &mut [f32], width: usize) {
    let records = (values.len() / width).max(1) as f32;
    for i in 0..width {
        let mean = values.iter().skip(i).step_by(width).sum::<f32>() / records;
        for value in values.iter_mut().skip(i).step_by(width) {
            *value -= mean;
        }
    }
}

/// `dir` turned by the angle-axis vector `rotation` (Rodrigues' formula).
pub fn rotate(rotation: [f32; 3], dir: [f32; 3]) -> [f32; 3] {
    let angle = (rotation[0] * rotation[0] + rotation[1] * rotation[1] + rotation[2] * rotation[2]).sqrt();
    if angle < 1e-12 {
        return dir;
    }
    let k = rotation.map(|r| r / angle);
    let (s, c) = angle.sin_cos();
    let cross = [k[1] * dir[2] - k[2] * dir[1], k[2] * dir[0] - k[0] * dir[2], k[0] * dir[1] - k[1] * dir[0]];
    let dot = k[0] * dir[0] + k[1] * dir[1] + k[2] * dir[2];
    [0, 1, 2].map(|i| dir[i] * c + cross[i] * s + k[i] * dot * (1.0 - c))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn rotate_is_rodrigues_and_the_identity_leaves_rays_alone() {
        let axis = [0.3f32, -0.5, 0.8];
        let dir = [0.6f32, 0.0, 0.8];
        let turned = rotate(axis, dir);
        let q = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.5, 0.8));
        let expected = q * Vector3::new(0.6, 0.0, 0.8);
        for k in 0..3 {
            assert!((turned[k] as f64 - expected[k]).abs() < 1e-6, "{turned:?} vs {expected:?}");
        }
        let corrections = PhotoCorrections::new(3, CorrectionKinds { appearance: true, poses: true });
        let ray = Ray { origin: [0.1, 0.2, 0.3], dir };
        assert_eq!(corrections.correct_ray(1, ray), ray);
        assert_eq!(corrections.colour_code(2), ColourCode::IDENTITY);
    }

    /// The means are taken out: whatever the gradients, the photos' codes
    /// and poses sum to zero after a step, and a photo whose rays were too
    /// dark gets a larger gain than one whose rays were too bright.
    #[test]
    fn a_step_moves_each_photo_its_own_way_and_keeps_the_mean_at_zero() {
        let mut corrections = PhotoCorrections::new(3, CorrectionKinds { appearance: true, poses: true });
        let mut grads = vec![0.0; corrections.gradient_len()];
        // Photo 0 too dark (d loss / d gain < 0), photo 1 too bright.
        grads[0] = -1.0;
        grads[CODE_VALUES] = 1.0;
        grads[3 * CODE_VALUES + 4] = 0.5;
        let settings = AdamSettings { beta1: 0.9, beta2: 0.99, eps: 1e-15 };
        corrections.step(&grads, 0, 1.0, settings);
        assert!(corrections.colour_code(0).gain[0] > 1.0 && corrections.colour_code(1).gain[0] < 1.0);
        let log_gain_sum: f32 = (0..3).map(|p| corrections.colour_code(p).gain[0].ln()).sum();
        assert!(log_gain_sum.abs() < 1e-6);
        // Poses wait for the warm-up.
        assert_eq!(corrections.pose(0), ([0.0; 3], [0.0; 3]));
        corrections.step(&grads, POSE_WARM_UP_STEPS, 1.0, settings);
        let shifts: Vec<f32> = (0..3).map(|p| corrections.pose(p).1[1]).collect();
        assert!(shifts[0] < 0.0 && shifts.iter().sum::<f32>().abs() < 1e-9, "{shifts:?}");
    }
}
