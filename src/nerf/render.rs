//! Volume rendering: march a ray through the unit cube at a fixed step (or,
//! with a cone angle, one growing with distance), skipping cells the occupancy grid marks empty, evaluate the field at each
//! sample, and composite front to back (`alpha_i = 1 - exp(-sigma_i dt_i)`,
//! `w_i = T_i alpha_i`, `C = sum w_i c_i + T_end * background`), stopping
//! once the transmittance falls below `min_transmittance`. The backward
//! pass is analytic: with `S_i = C - sum_{k<=i} w_k c_k` (what lies behind
//! sample i, background included), `dC/dc_i = w_i` and
//! `dC/dsigma_i = dt_i (T_{i+1} c_i - S_i)`, so one reverse sweep suffices.

use super::field::{view_encoding, Field, FieldGrads};
use super::occupancy::OccupancyGrid;
use crate::error::{Error, Result};

/// A ray in unit-cube coordinates; `dir` has unit length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: [f32; 3],
    pub dir: [f32; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct MarchOptions {
    /// Distance between samples in unit-cube units. instant-ngp uses
    /// sqrt(3) / 1024; the CPU default takes a quarter of those samples.
    pub step: f32,
    /// Samples at most per ray (a ray crosses the cube in sqrt(3) / step steps).
    pub max_samples: usize,
    /// A ray stops when this little light is left (instant-ngp: 1e-4).
    pub min_transmittance: f32,
    /// 0: every step is `step`. Above 0 (scenes with background; instant-ngp
    /// uses 1/256 for aabb_scale > 1) a sample at distance `t` from the ray's
    /// origin steps `clamp(t * cone_angle, step, max_step)`, so far background
    /// costs few samples.
    pub cone_angle: f32,
    /// The longest step with a cone angle (unit-cube units). With a cone
    /// angle and occupancy cascades, a sample in cascade `k` (0 innermost)
    /// steps at least `step * 2^k`, at most `max(max_step, step * 2^k)`:
    /// each cascade's cells, `2^k` times the innermost's, get as many
    /// samples, and background far from the object costs few.
    pub max_step: f32,
}

impl Default for MarchOptions {
    fn default() -> Self {
        Self {
            step: 3f32.sqrt() / 256.0,
            max_samples: 1024,
            min_transmittance: 1e-4,
            cone_angle: 0.0,
            max_step: 3f32.sqrt() / 256.0,
        }
    }
}

impl MarchOptions {
    pub fn check(&self) -> Result<()> {
        let cone_ok = self.cone_angle >= 0.0
            && self.cone_angle.is_finite()
            && (self.cone_angle == 0.0 || (self.max_step >= self.step && self.max_step.is_finite()));
        if self.step > 0.0
            && self.step.is_finite()
            && self.max_samples >= 1
            && (0.0..1.0).contains(&self.min_transmittance)
            && cone_ok
        {
            use crate::limits::{at_most, MAX_SAMPLES_PER_RAY, MIN_MARCH_STEP};
            at_most("march settings", "samples per ray", self.max_samples as u64, MAX_SAMPLES_PER_RAY)?;
            if (self.step as f64) < MIN_MARCH_STEP {
                return Err(Error::InvalidInput {
                    detail: format!("march step {:e} is below the smallest march step {MIN_MARCH_STEP:e} (unit-cube units): a ray would never end", self.step),
                });
            }
            Ok(())
        } else {
            Err(Error::InvalidInput {
                detail: format!("march options {self:?}: need a positive step, at least one sample, transmittance limit in [0, 1), a cone angle >= 0 and with one a max step >= step"),
            })
        }
    }
}

impl MarchOptions {
    /// The step a sample at distance `t` along the ray takes (in the innermost cascade).
    #[inline]
    pub fn step_at(&self, t: f32) -> f32 {
        self.step_in_cascade(t, 0)
    }

    /// The step a sample at distance `t` along the ray takes in occupancy
    /// cascade `cascade` (0 innermost; only with a cone angle does it matter).
    #[inline]
    pub fn step_in_cascade(&self, t: f32, cascade: usize) -> f32 {
        if self.cone_angle > 0.0 {
            let least = self.step * (1u32 << cascade.min(31)) as f32;
            (t * self.cone_angle).clamp(least, self.max_step.max(least))
        } else {
            self.step
        }
    }
}

/// Where a ray is inside the unit cube: `(t_enter, t_exit)`, `t_enter >= 0`.
pub fn ray_unit_cube(ray: &Ray) -> Option<(f32, f32)> {
    let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
    for axis in 0..3 {
        let (o, d) = (ray.origin[axis], ray.dir[axis]);
        if d.abs() < 1e-12 {
            if !(0.0..=1.0).contains(&o) {
                return None;
            }
            continue;
        }
        let (a, b) = ((0.0 - o) / d, (1.0 - o) / d);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0 < t1).then_some((t0, t1))
}

/// Composited colour and what remains of the light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Composite {
    pub rgb: [f32; 3],
    pub transmittance: f32,
}

/// Front-to-back compositing of given samples.
pub fn composite(sigmas: &[f32], rgbs: &[[f32; 3]], dts: &[f32], background: [f32; 3]) -> Composite {
    let mut transmittance = 1.0f32;
    let mut rgb = [0f32; 3];
    for ((sigma, c), dt) in sigmas.iter().zip(rgbs).zip(dts) {
        let alpha = 1.0 - (-sigma * dt).exp();
        let w = transmittance * alpha;
        for k in 0..3 {
            rgb[k] += w * c[k];
        }
        transmittance *= 1.0 - alpha;
    }
    for k in 0..3 {
        rgb[k] += transmittance * background[k];
    }
    Composite { rgb, transmittance }
}

/// Backward of [`composite`]: given d loss / d rgb of the result `out`,
/// writes d loss / d sigma_i and d loss / d c_i.
pub fn composite_backward(
    sigmas: &[f32],
    rgbs: &[[f32; 3]],
    dts: &[f32],
    out: &Composite,
    d_rgb: [f32; 3],
    d_sigmas: &mut [f32],
    d_rgbs: &mut [[f32; 3]],
) {
    let mut transmittance = 1.0f32;
    let mut prefix = [0f32; 3];
    for i in 0..sigmas.len() {
        let alpha = 1.0 - (-sigmas[i] * dts[i]).exp();
        let w = transmittance * alpha;
        let next_t = transmittance * (1.0 - alpha);
        let mut d_sigma = 0.0;
        for k in 0..3 {
            prefix[k] += w * rgbs[i][k];
            let behind = out.rgb[k] - prefix[k];
            d_sigma += d_rgb[k] * (next_t * rgbs[i][k] - behind);
            d_rgbs[i][k] = w * d_rgb[k];
        }
        d_sigmas[i] = dts[i] * d_sigma;
        transmittance = next_t;
    }
}

/// Per-thread scratch for one ray: samples and their field records.
#[derive(Debug, Clone, Default)]
pub struct RayScratch {
    pub positions: Vec<[f32; 3]>,
    pub sigmas: Vec<f32>,
    pub rgbs: Vec<[f32; 3]>,
    pub dts: Vec<f32>,
    records: Vec<f32>,
    d_sigmas: Vec<f32>,
    d_rgbs: Vec<[f32; 3]>,
}

impl RayScratch {
    pub fn num_samples(&self) -> usize {
        self.sigmas.len()
    }
}

/// Marches `ray` and composites it over `background`. `jitter` in [0, 1)
/// offsets the first sample (training draws it at random, rendering uses
/// 0.5). Records for [`backward_ray`] stay in `scratch`.
pub fn march_ray(
    field: &Field,
    occupancy: &OccupancyGrid,
    ray: &Ray,
    options: &MarchOptions,
    jitter: f32,
    background: [f32; 3],
    scratch: &mut RayScratch,
) -> Composite {
    scratch.positions.clear();
    scratch.sigmas.clear();
    scratch.rgbs.clear();
    scratch.dts.clear();
    let record_len = field.record_len();
    let Some((t_enter, t_exit)) = ray_unit_cube(ray) else {
        return Composite { rgb: background, transmittance: 1.0 };
    };
    let sh = view_encoding(ray.dir);
    let inv_dir = ray.dir.map(|d| if d.abs() < 1e-12 { f32::INFINITY } else { 1.0 / d });
    let coarse_outside = options.cone_angle > 0.0 && occupancy.cascades() > 1;
    let mut t = t_enter + jitter * options.step_at(t_enter);
    let mut transmittance = 1.0f32;
    let mut rgb = [0f32; 3];
    // Every iteration counts, skips included, so a ray ends whatever the settings.
    let mut iterations = 0u64;
    while t < t_exit
        && scratch.sigmas.len() < options.max_samples
        && transmittance > options.min_transmittance
        && iterations < crate::limits::MAX_MARCH_ITERATIONS
    {
        iterations += 1;
        let pos = [0, 1, 2].map(|k| ray.origin[k] + t * ray.dir[k]);
        let step = if coarse_outside {
            options.step_in_cascade(t, occupancy.cascade_of(pos).unwrap_or(0))
        } else {
            options.step_at(t)
        };
        if !occupancy.is_occupied(pos) {
            // Jump to the cell's exit, staying on the ray's lattice of steps.
            let skip = occupancy.distance_to_cell_exit(pos, inv_dir);
            t += step * (skip / step).ceil().max(1.0);
            continue;
        }
        let n = scratch.sigmas.len();
        if scratch.records.len() < (n + 1) * record_len {
            scratch.records.resize((n + 1) * record_len, 0.0);
        }
        let (sigma, c) = field.forward(pos, &sh, &mut scratch.records[n * record_len..(n + 1) * record_len]);
        let alpha = 1.0 - (-sigma * step).exp();
        let w = transmittance * alpha;
        for k in 0..3 {
            rgb[k] += w * c[k];
        }
        transmittance *= 1.0 - alpha;
        scratch.positions.push(pos);
        scratch.sigmas.push(sigma);
        scratch.rgbs.push(c);
        scratch.dts.push(step);
        t += step;
    }
    for k in 0..3 {
        rgb[k] += transmittance * background[k];
    }
    Composite { rgb, transmittance }
}

/// Backward of [`march_ray`] for d loss / d colour `d_rgb`: adds the
/// parameter gradients of every sample to `grads`.
pub fn backward_ray(field: &Field, out: &Composite, d_rgb: [f32; 3], scratch: &mut RayScratch, grads: &mut FieldGrads) {
    let n = scratch.num_samples();
    scratch.d_sigmas.resize(n, 0.0);
    scratch.d_rgbs.resize(n, [0.0; 3]);
    composite_backward(
        &scratch.sigmas,
        &scratch.rgbs,
        &scratch.dts,
        out,
        d_rgb,
        &mut scratch.d_sigmas,
        &mut scratch.d_rgbs,
    );
    let record_len = field.record_len();
    for i in 0..n {
        field.backward(
            scratch.positions[i],
            &scratch.records[i * record_len..(i + 1) * record_len],
            scratch.d_sigmas[i],
            scratch.d_rgbs[i],
            grads,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::field::FieldOptions;
    use crate::nerf::hash_grid::HashGridOptions;
    use crate::nerf::occupancy::OccupancyOptions;
    use crate::synthetic::rng::Rng;

    /// Compositing is smooth in sigma and c; central differences with this
    /// step on sigma ~ 1-20, dt ~ 0.05 have truncation error ~1e-5.
    const FD_STEP: f64 = 1e-3;
    /// f32 forward noise ~1e-7 / 2e-3 = 5e-5 plus truncation; a dropped term
    /// of the sigma gradient (the background's, or the samples behind) is
    /// off by more than 0.01 for the values below.
    const FD_ABS_TOL: f64 = 1e-3;

    #[test]
    fn compositing_gradient_matches_finite_differences() {
        let mut rng = Rng::new(4);
        let n = 12;
        let mut sigmas: Vec<f32> = (0..n).map(|_| rng.uniform(0.0, 20.0) as f32).collect();
        let mut rgbs: Vec<[f32; 3]> = (0..n).map(|_| [0; 3].map(|_| rng.uniform(0.0, 1.0) as f32)).collect();
        let dts = vec![0.05f32; n];
        let background = [0.2, 0.9, 0.4];
        let upstream = [0.7f32, -1.1, 0.5];
        let loss = |s: &[f32], c: &[[f32; 3]]| {
            let out = composite(s, c, &dts, background);
            (0..3).map(|k| upstream[k] as f64 * out.rgb[k] as f64).sum::<f64>()
        };
        let out = composite(&sigmas, &rgbs, &dts, background);
        let mut d_sigmas = vec![0.0; n];
        let mut d_rgbs = vec![[0.0; 3]; n];
        composite_backward(&sigmas, &rgbs, &dts, &out, upstream, &mut d_sigmas, &mut d_rgbs);
        for i in 0..n {
            let original = sigmas[i];
            sigmas[i] = original + FD_STEP as f32;
            let plus = loss(&sigmas, &rgbs);
            sigmas[i] = original - FD_STEP as f32;
            let minus = loss(&sigmas, &rgbs);
            sigmas[i] = original;
            let numeric = (plus - minus) / (2.0 * FD_STEP);
            assert!((d_sigmas[i] as f64 - numeric).abs() < FD_ABS_TOL, "d sigma[{i}]: {} vs {numeric}", d_sigmas[i]);
            for k in 0..3 {
                let original = rgbs[i][k];
                rgbs[i][k] = original + FD_STEP as f32;
                let plus = loss(&sigmas, &rgbs);
                rgbs[i][k] = original - FD_STEP as f32;
                let minus = loss(&sigmas, &rgbs);
                rgbs[i][k] = original;
                let numeric = (plus - minus) / (2.0 * FD_STEP);
                assert!(
                    (d_rgbs[i][k] as f64 - numeric).abs() < FD_ABS_TOL,
                    "d c[{i}][{k}]: {} vs {numeric}",
                    d_rgbs[i][k]
                );
            }
        }
        // The early samples hide the later ones: the check saw real occlusion.
        assert!(out.transmittance < 0.5);
    }

    #[test]
    fn empty_space_shows_the_background_and_a_wall_hides_it() {
        assert_eq!(composite(&[], &[], &[], [0.1, 0.2, 0.3]).rgb, [0.1, 0.2, 0.3]);
        let out = composite(&[1e4], &[[1.0, 0.0, 0.5]], &[0.1], [0.1, 0.2, 0.3]);
        assert!((out.rgb[0] - 1.0).abs() < 1e-6 && out.rgb[1].abs() < 1e-6 && out.transmittance < 1e-6);
    }

    #[test]
    fn rays_meet_the_cube_where_they_should() {
        let ray = Ray { origin: [-1.0, 0.5, 0.5], dir: [1.0, 0.0, 0.0] };
        assert_eq!(ray_unit_cube(&ray), Some((1.0, 2.0)));
        assert_eq!(ray_unit_cube(&Ray { origin: [-1.0, 2.0, 0.5], dir: [1.0, 0.0, 0.0] }), None);
        // From inside, the ray starts at 0.
        assert_eq!(ray_unit_cube(&Ray { origin: [0.5, 0.5, 0.5], dir: [0.0, 0.0, -1.0] }), Some((0.0, 0.5)));
    }

    /// The marcher's full backward (compositing -> field) against finite
    /// differences of the marched colour, on a few density-MLP weights.
    #[test]
    fn marched_ray_gradient_matches_finite_differences() {
        let options = FieldOptions {
            grid: HashGridOptions { levels: 4, log2_table_size: 10, base_resolution: 4, finest_resolution: 32 },
            seed: 2,
        };
        let mut field = Field::new(&options).unwrap();
        // Table entries of order 1 (the init's 1e-4 would leave the density
        // weights with gradients too small to check).
        let mut rng = Rng::new(6);
        for v in &mut field.grid.table {
            *v = rng.uniform(-1.0, 1.0) as f32;
        }
        let occupancy = OccupancyGrid::new(&OccupancyOptions { resolution: 8, ..Default::default() }).unwrap();
        let march = MarchOptions { step: 0.05, ..Default::default() };
        let ray = Ray { origin: [0.5, -0.5, 0.4], dir: [0.0, 1.0, 0.0] };
        let background = [1.0, 1.0, 1.0];
        let upstream = [0.3f32, 0.5, -0.8];
        let mut scratch = RayScratch::default();
        let loss = |field: &Field, scratch: &mut RayScratch| {
            let out = march_ray(field, &occupancy, &ray, &march, 0.5, background, scratch);
            (0..3).map(|k| upstream[k] as f64 * out.rgb[k] as f64).sum::<f64>()
        };
        let out = march_ray(&field, &occupancy, &ray, &march, 0.5, background, &mut scratch);
        assert_eq!(scratch.num_samples(), 20);
        let mut grads = field.zero_grads();
        backward_ray(&field, &out, upstream, &mut scratch, &mut grads);
        let (mut checked, mut close) = (0, 0);
        for i in (0..field.density.num_params()).step_by(11) {
            let analytic = grads.density[i] as f64;
            let original = field.density.weights[i];
            field.density.weights[i] = original + 3e-3;
            let plus = loss(&field, &mut scratch);
            field.density.weights[i] = original - 3e-3;
            let minus = loss(&field, &mut scratch);
            field.density.weights[i] = original;
            let numeric = (plus - minus) / 6e-3;
            // The marched colour sums 20 samples of exp and sigmoid in f32:
            // its noise is ~1e-6, i.e. ~2e-4 on the difference quotient, so
            // only gradients well above that are compared. With 20 samples x
            // 192 ReLUs some weight's step straddles a kink (seen: one unit
            // 1e-4 from zero, 4% off), so most must agree within 5% and all
            // within 30%: a wrong record, sample or chain factor fails both.
            if numeric.abs() < 2e-3 {
                continue;
            }
            let relative = (analytic - numeric).abs() / numeric.abs();
            assert!(relative <= 0.3, "density w[{i}]: {analytic} vs {numeric}");
            checked += 1;
            close += (relative <= 0.05) as usize;
        }
        assert!(close * 10 >= checked * 9, "only {close} of {checked} weights agree within 5%");
        // The wiring, exactly: backward_ray is the sum over samples of the
        // field's backward at the compositing gradients.
        let out = march_ray(&field, &occupancy, &ray, &march, 0.5, background, &mut scratch);
        let n = scratch.num_samples();
        let (mut d_sigmas, mut d_rgbs) = (vec![0.0; n], vec![[0.0; 3]; n]);
        composite_backward(&scratch.sigmas, &scratch.rgbs, &scratch.dts, &out, upstream, &mut d_sigmas, &mut d_rgbs);
        let mut by_hand = field.zero_grads();
        let sh = view_encoding(ray.dir);
        let mut record = vec![0.0; field.record_len()];
        for i in 0..n {
            field.forward(scratch.positions[i], &sh, &mut record);
            field.backward(scratch.positions[i], &record, d_sigmas[i], d_rgbs[i], &mut by_hand);
        }
        assert_eq!(by_hand.density, grads.density);
        assert_eq!(by_hand.colour, grads.colour);
        assert!(checked >= 5, "only {checked} weights had a visible gradient");
    }
}
