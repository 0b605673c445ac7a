//! Volume rendering: march a ray through the unit cube at a fixed step (or,
//! with a cone angle, one growing with distance), skipping cells the occupancy grid marks empty, evaluate the field at each
//! sample, and composite front to back (`alpha_i = 1 - exp(-sigma_i dt_i)`,
//! `w_i = T_i alpha_i`, `C = sum w_i c_i + T_end * background`), stopping
//! once the transmittance falls below `min_transmittance`. The backward
//! pass is analytic: with `S_i = C - sum_{k<=i} w_k c_k` (what lies behind
//! sample i, background included), `dC/dc_i = w_i` and
//! `dC/dsigma_i = dt_i (T_{i+1} c_i - S_i)`, so one reverse sweep suffices.
//! For the per-photo corrections training may learn, a ray's samples can be
//! recoloured by a photo's appearance code ([`recolour`]), and the backward
//! pass can carry the gradient on to the ray's origin and direction
//! ([`backward_ray_corrected`]): each sample sits at `o + t d`.
//!
//! With a [`Contraction`] (mip-NeRF 360's, in the max norm as nerfacto uses
//! it for hash grids) the ray is not clipped to the cube: the box around
//! the object is kept as it is and all space beyond it is squeezed into the
//! rest of the cube, so the field and the occupancy grid see contracted
//! points, and steps grow with the square of the distance out there.

use super::encoding::{sh_degree4_backward, SH_DEGREE4_DIM};
use super::field::{view_encoding, Field, FieldGrads, SampleInputGrads};
use super::mlp::TILE;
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
    /// With one, unbounded space is contracted into the cube (`step` is then
    /// in contracted units, and `cone_angle` and `max_step` are not used).
    pub contraction: Option<Contraction>,
    /// Samples start at least this far from the ray's origin (unit-cube
    /// units; instant-ngp's `near_distance`). A camera standing inside the
    /// cube could otherwise explain its own pixels with a haze just in front
    /// of it that no other photo sees, which a held-out photo from nearby
    /// then looks through. 0: from the origin (or the cube's face).
    pub near: f32,
}

/// Where contraction starts: the cube centred in the unit cube with half
/// side `inner_half` is kept as it is (and shrunk into the cube's middle
/// half); a point `r` times as far out (in the max norm) lands at
/// `2 - 1 / r` of that half side, so infinity reaches the cube's faces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contraction {
    pub inner_half: f32,
}

/// Contracted rays stop this many inner half sides out (at 99.95 % of the way to the faces).
const CONTRACTION_FAR: f32 = 2000.0;

impl Contraction {
    /// A point of the scene's unit cube (any point of space) as the field sees it, and how far out it is in inner half sides (max norm).
    #[inline]
    pub fn contract(&self, pos: [f32; 3]) -> ([f32; 3], f32) {
        let x = pos.map(|p| (p - 0.5) / self.inner_half);
        let r = x.iter().fold(0f32, |m, v| m.max(v.abs()));
        let y = if r <= 1.0 { x } else { x.map(|v| (2.0 - 1.0 / r) * v / r) };
        (y.map(|v| v * 0.25 + 0.5), r)
    }

    pub fn check(&self) -> Result<()> {
        if self.inner_half > 0.0 && self.inner_half <= 0.5 {
            Ok(())
        } else {
            Err(Error::InvalidInput {
                detail: format!("contraction's inner half side {} must lie in (0, 0.5]", self.inner_half),
            })
        }
    }
}

/// The largest near distance (unit-cube units): the cube's diagonal is sqrt(3).
pub const MAX_NEAR: f32 = 2.0;

impl Default for MarchOptions {
    fn default() -> Self {
        Self {
            step: 3f32.sqrt() / 256.0,
            max_samples: 1024,
            min_transmittance: 1e-4,
            cone_angle: 0.0,
            max_step: 3f32.sqrt() / 256.0,
            contraction: None,
            near: 0.0,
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
            && (0.0..=MAX_NEAR).contains(&self.near)
        {
            use crate::limits::{at_most, MAX_SAMPLES_PER_RAY, MIN_MARCH_STEP};
            at_most("march settings", "samples per ray", self.max_samples as u64, MAX_SAMPLES_PER_RAY)?;
            if let Some(contraction) = &self.contraction {
                contraction.check()?;
            }
            if (self.step as f64) < MIN_MARCH_STEP {
                return Err(Error::InvalidInput {
                    detail: format!("march step {:e} is below the smallest march step {MIN_MARCH_STEP:e} (unit-cube units): a ray would never end", self.step),
                });
            }
            Ok(())
        } else {
            Err(Error::InvalidInput {
                detail: format!("march options {self:?}: need a positive step, at least one sample, transmittance limit in [0, 1), a cone angle >= 0 and with one a max step >= step, a near distance in [0, {MAX_NEAR}]"),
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
    /// Each sample's distance along the ray.
    pub ts: Vec<f32>,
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

    fn clear(&mut self) {
        self.positions.clear();
        self.ts.clear();
        self.sigmas.clear();
        self.rgbs.clear();
        self.dts.clear();
    }
}

/// Samples a march has found in occupied cells and not yet evaluated: up to
/// a tile of them go to the field at once.
#[derive(Debug, Clone, Copy)]
struct Pending {
    positions: [[f32; 3]; TILE],
    ts: [f32; TILE],
    dts: [f32; TILE],
    len: usize,
}

/// What a march composites as it goes: the light left and the colour so far.
#[derive(Debug, Clone, Copy)]
struct Front {
    transmittance: f32,
    rgb: [f32; 3],
}

impl Front {
    /// The ray's colour with `background` behind what it has met.
    fn over(&self, background: [f32; 3]) -> Composite {
        let mut rgb = self.rgb;
        for k in 0..3 {
            rgb[k] += self.transmittance * background[k];
        }
        Composite { rgb, transmittance: self.transmittance }
    }
}

impl Pending {
    fn new() -> Self {
        Self { positions: [[0.0; 3]; TILE], ts: [0.0; TILE], dts: [0.0; TILE], len: 0 }
    }

    /// Queues a sample at `pos` (`t` along the ray, spanning `dt`); when the
    /// tile is full, evaluates it.
    #[allow(clippy::too_many_arguments)]
    fn push(
        &mut self,
        pos: [f32; 3],
        t: f32,
        dt: f32,
        field: &Field,
        sh: &[f32; SH_DEGREE4_DIM],
        min_transmittance: f32,
        front: &mut Front,
        scratch: &mut RayScratch,
    ) {
        self.positions[self.len] = pos;
        self.ts[self.len] = t;
        self.dts[self.len] = dt;
        self.len += 1;
        if self.len == TILE {
            self.flush(field, sh, min_transmittance, front, scratch);
        }
    }

    /// Evaluates the queued samples' densities, composites them in order
    /// while more than `min_transmittance` of the light is left (each one
    /// kept exactly when a march one sample at a time would have taken it),
    /// then their colours, and keeps them and their records in `scratch`.
    fn flush(
        &mut self,
        field: &Field,
        sh: &[f32; SH_DEGREE4_DIM],
        min_transmittance: f32,
        front: &mut Front,
        scratch: &mut RayScratch,
    ) {
        let m = std::mem::replace(&mut self.len, 0);
        if m == 0 {
            return;
        }
        let record_len = field.record_len();
        let n = scratch.sigmas.len();
        if scratch.records.len() < (n + m) * record_len {
            scratch.records.resize((n + m) * record_len, 0.0);
        }
        let records = &mut scratch.records[n * record_len..(n + m) * record_len];
        let mut sigmas = [0f32; TILE];
        field.density_tile(&self.positions[..m], records, &mut sigmas[..m]);
        let mut alphas = [0f32; TILE];
        let mut keep = 0;
        let mut transmittance = front.transmittance;
        while keep < m && (keep == 0 || transmittance > min_transmittance) {
            alphas[keep] = 1.0 - (-sigmas[keep] * self.dts[keep]).exp();
            transmittance *= 1.0 - alphas[keep];
            keep += 1;
        }
        let mut rgbs = [[0f32; 3]; TILE];
        field.colour_tile(sh, &mut records[..keep * record_len], &mut rgbs[..keep]);
        for k in 0..keep {
            let w = front.transmittance * alphas[k];
            for c in 0..3 {
                front.rgb[c] += w * rgbs[k][c];
            }
            front.transmittance *= 1.0 - alphas[k];
            scratch.positions.push(self.positions[k]);
            scratch.ts.push(self.ts[k]);
            scratch.sigmas.push(sigmas[k]);
            scratch.rgbs.push(rgbs[k]);
            scratch.dts.push(self.dts[k]);
        }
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
    scratch.clear();
    if let Some(contraction) = options.contraction {
        return march_contracted(field, occupancy, ray, options, &contraction, jitter, background, scratch);
    }
    let Some((t_enter, t_exit)) = ray_unit_cube(ray) else {
        return Composite { rgb: background, transmittance: 1.0 };
    };
    let t_enter = t_enter.max(options.near);
    if t_enter >= t_exit {
        return Composite { rgb: background, transmittance: 1.0 };
    }
    let sh = view_encoding(ray.dir);
    let inv_dir = ray.dir.map(|d| if d.abs() < 1e-12 { f32::INFINITY } else { 1.0 / d });
    let coarse_outside = options.cone_angle > 0.0 && occupancy.cascades() > 1;
    let mut t = t_enter + jitter * options.step_at(t_enter);
    let mut front = Front { transmittance: 1.0, rgb: [0.0; 3] };
    let mut pending = Pending::new();
    // Every iteration counts, skips included, so a ray ends whatever the settings.
    let mut iterations = 0u64;
    while t < t_exit
        && scratch.sigmas.len() + pending.len < options.max_samples
        && front.transmittance > options.min_transmittance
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
        pending.push(pos, t, step, field, &sh, options.min_transmittance, &mut front, scratch);
        t += step;
    }
    pending.flush(field, &sh, options.min_transmittance, &mut front, scratch);
    front.over(background)
}

/// [`march_ray`] through contracted space: from the ray's origin (the
/// camera may stand anywhere) until it is [`CONTRACTION_FAR`] inner half
/// sides out, each step `options.step` in contracted units times how much
/// the contraction squeezes there (`r^2` beyond the inner box, whose half
/// side is a quarter of the cube's). `scratch.positions` hold the
/// contracted points the field saw.
#[allow(clippy::too_many_arguments)]
fn march_contracted(
    field: &Field,
    occupancy: &OccupancyGrid,
    ray: &Ray,
    options: &MarchOptions,
    contraction: &Contraction,
    jitter: f32,
    background: [f32; 3],
    scratch: &mut RayScratch,
) -> Composite {
    let sh = view_encoding(ray.dir);
    // Unit-cube length of one contracted step inside the inner box.
    let inner_step = options.step * 4.0 * contraction.inner_half;
    let step_at = |r: f32| inner_step * r.max(1.0).powi(2);
    let start = [0, 1, 2].map(|k| ray.origin[k] + options.near * ray.dir[k]);
    let (_, r0) = contraction.contract(start);
    let mut t = options.near + jitter * step_at(r0);
    let mut front = Front { transmittance: 1.0, rgb: [0.0; 3] };
    let mut pending = Pending::new();
    let mut iterations = 0u64;
    while scratch.sigmas.len() + pending.len < options.max_samples
        && front.transmittance > options.min_transmittance
        && iterations < crate::limits::MAX_MARCH_ITERATIONS
    {
        iterations += 1;
        let pos = [0, 1, 2].map(|k| ray.origin[k] + t * ray.dir[k]);
        let (q, r) = contraction.contract(pos);
        if !(r < CONTRACTION_FAR) {
            break;
        }
        let step = step_at(r);
        if !occupancy.is_occupied(q) {
            t += step;
            continue;
        }
        // Density is per contracted unit: the sample spans options.step of them.
        pending.push(q, t, options.step, field, &sh, options.min_transmittance, &mut front, scratch);
        t += step;
    }
    pending.flush(field, &sh, options.min_transmittance, &mut front, scratch);
    front.over(background)
}

/// A photo's appearance code as the renderer applies it: every sample's
/// colour `c` becomes `gain * c + offset` (per channel) before compositing;
/// the background stays as it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColourCode {
    pub gain: [f32; 3],
    pub offset: [f32; 3],
}

impl ColourCode {
    pub const IDENTITY: ColourCode = ColourCode { gain: [1.0; 3], offset: [0.0; 3] };
}

/// Recolours the samples [`march_ray`] left in `scratch` by `code` and
/// returns what they composite to over `background` (`out` is what they
/// composited to before): `gain * (C - T bg) + offset * (1 - T) + T bg`.
pub fn recolour(scratch: &mut RayScratch, out: &Composite, background: [f32; 3], code: &ColourCode) -> Composite {
    for c in &mut scratch.rgbs {
        for k in 0..3 {
            c[k] = code.gain[k] * c[k] + code.offset[k];
        }
    }
    let t = out.transmittance;
    let rgb = [0, 1, 2]
        .map(|k| code.gain[k] * (out.rgb[k] - t * background[k]) + code.offset[k] * (1.0 - t) + t * background[k]);
    Composite { rgb, transmittance: t }
}

/// d loss / d a code's gain and offset, given d loss / d the recoloured
/// composite `d_rgb`, from what the samples composited to before (`out`).
pub fn colour_code_backward(out: &Composite, background: [f32; 3], d_rgb: [f32; 3]) -> ColourCode {
    let t = out.transmittance;
    ColourCode {
        gain: [0, 1, 2].map(|k| d_rgb[k] * (out.rgb[k] - t * background[k])),
        offset: [0, 1, 2].map(|k| d_rgb[k] * (1.0 - t)),
    }
}

/// Backward of [`march_ray`] for d loss / d colour `d_rgb`: adds the
/// parameter gradients of every sample to `grads`.
pub fn backward_ray(field: &Field, out: &Composite, d_rgb: [f32; 3], scratch: &mut RayScratch, grads: &mut FieldGrads) {
    backward_ray_corrected(field, None, out, d_rgb, [1.0; 3], scratch, grads);
}

/// d loss / d a ray's origin and direction (unit-cube units).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RayGrads {
    pub origin: [f32; 3],
    pub dir: [f32; 3],
}

/// [`backward_ray`] for a ray whose samples [`recolour`] recoloured with a
/// code of gain `colour_gain` (1 for none); with `ray` (the one marched),
/// also the gradient with respect to the ray itself: through every sample's
/// point `o + t d` (the samples' distances held fixed) and through the view
/// encoding of `d`. Without, that gradient is zero and not computed.
pub fn backward_ray_corrected(
    field: &Field,
    ray: Option<&Ray>,
    out: &Composite,
    d_rgb: [f32; 3],
    colour_gain: [f32; 3],
    scratch: &mut RayScratch,
    grads: &mut FieldGrads,
) -> RayGrads {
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
    let mut ray_grads = RayGrads::default();
    let mut d_view = [0f32; SH_DEGREE4_DIM];
    for start in (0..n).step_by(TILE) {
        let end = (start + TILE).min(n);
        // The field made c; the compositing saw gain * c + offset.
        let mut d_c = [[0f32; 3]; TILE];
        for (d, from) in d_c.iter_mut().zip(&scratch.d_rgbs[start..end]) {
            *d = [0, 1, 2].map(|k| from[k] * colour_gain[k]);
        }
        let (positions, d_c) = (&scratch.positions[start..end], &d_c[..end - start]);
        let records = &scratch.records[start * record_len..end * record_len];
        let d_sigmas = &scratch.d_sigmas[start..end];
        if ray.is_some() {
            let mut inputs = [SampleInputGrads::default(); TILE];
            field.backward_tile_with_inputs(positions, records, d_sigmas, d_c, grads, &mut inputs[..end - start]);
            for (inputs, t) in inputs.iter().zip(&scratch.ts[start..end]) {
                for k in 0..3 {
                    ray_grads.origin[k] += inputs.point[k];
                    ray_grads.dir[k] += t * inputs.point[k];
                }
                for (into, from) in d_view.iter_mut().zip(&inputs.view) {
                    *into += from;
                }
            }
        } else {
            field.backward_tile(positions, records, d_sigmas, d_c, grads);
        }
    }
    if let Some(ray) = ray {
        let through_view = sh_degree4_backward(ray.dir, &d_view);
        for k in 0..3 {
            ray_grads.dir[k] += through_view[k];
        }
    }
    ray_grads
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::field::FieldOptions;
    use crate::nerf::hash_grid::HashGridOptions;
    use crate::nerf::mlp::TILE;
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

    /// A field (seed 2) whose table entries are of order 1 (the init's 1e-4
    /// would leave gradients too small to check), and an all-occupied 8^3 grid.
    fn rough_field(grid: HashGridOptions, seed: u64) -> (Field, OccupancyGrid) {
        let mut field = Field::new(&FieldOptions { grid, seed: 2 }).unwrap();
        let mut rng = Rng::new(seed);
        for v in &mut field.grid.table {
            *v = rng.uniform(-1.0, 1.0) as f32;
        }
        (field, OccupancyGrid::new(&OccupancyOptions { resolution: 8, ..Default::default() }).unwrap())
    }

    /// The marcher evaluates its samples a tile at a time, asks for colour
    /// only of those it keeps, and back-propagates a tile at a time. It must
    /// give exactly what one sample at a time gives: the same samples (a ray
    /// that ends inside a tile keeps the same ones), colour, transmittance and
    /// gradient bits. Rays through the rough field end at every place in a
    /// tile, and the sample cap cuts some of them.
    #[test]
    fn a_marched_ray_has_the_bits_of_one_sample_at_a_time() {
        let grid = HashGridOptions { levels: 4, log2_table_size: 10, base_resolution: 4, finest_resolution: 32 };
        let (mut field, occupancy) = rough_field(grid, 9);
        // Densities of tens over steps of 0.01: rays end after 1-80 samples.
        for w in &mut field.density.weights {
            *w *= 2.0;
        }
        let mut rng = Rng::new(12);
        let (mut ends_in_tile, mut capped) = ([false; TILE], 0);
        for case in 0..60 {
            let max_samples = if case % 5 == 4 { 11 } else { 1000 };
            let march = MarchOptions { step: 0.01, max_samples, ..Default::default() };
            let dir = {
                let d = [0; 3].map(|_| rng.uniform(-1.0, 1.0) as f32);
                let n = d.iter().map(|x| x * x).sum::<f32>().sqrt();
                d.map(|x| x / n)
            };
            let ray = Ray { origin: [0, 1, 2].map(|k| 0.5 - 1.5 * dir[k]), dir };
            let background = [0.2, 0.5, 0.9];
            let jitter = rng.uniform(0.0, 1.0) as f32;
            let mut scratch = RayScratch::default();
            let out = march_ray(&field, &occupancy, &ray, &march, jitter, background, &mut scratch);
            // One sample at a time, as the marcher did before tiles.
            let (t_enter, t_exit) = ray_unit_cube(&ray).unwrap();
            let sh = view_encoding(dir);
            let mut record = vec![0f32; field.record_len()];
            let (mut t, mut transmittance, mut rgb) = (t_enter + jitter * march.step, 1.0f32, [0f32; 3]);
            let mut records = Vec::new();
            let (mut sigmas, mut rgbs) = (Vec::new(), Vec::new());
            while t < t_exit && sigmas.len() < max_samples && transmittance > march.min_transmittance {
                let pos = [0, 1, 2].map(|k| ray.origin[k] + t * ray.dir[k]);
                let (sigma, c) = field.forward(pos, &sh, &mut record);
                let alpha = 1.0 - (-sigma * march.step).exp();
                for k in 0..3 {
                    rgb[k] += transmittance * alpha * c[k];
                }
                transmittance *= 1.0 - alpha;
                sigmas.push(sigma);
                rgbs.push(c);
                records.push((pos, record.clone()));
                t += march.step;
            }
            for k in 0..3 {
                rgb[k] += transmittance * background[k];
            }
            assert_eq!(scratch.sigmas, sigmas, "case {case}");
            assert_eq!(scratch.rgbs, rgbs, "case {case}");
            assert_eq!(out.rgb.map(f32::to_bits), rgb.map(f32::to_bits), "case {case}");
            assert_eq!(out.transmittance.to_bits(), transmittance.to_bits(), "case {case}");
            if sigmas.len() == max_samples {
                capped += 1;
            } else if transmittance <= march.min_transmittance {
                ends_in_tile[sigmas.len() % TILE] = true;
            }
            let upstream = [0.3f32, -0.5, 0.8];
            let mut grads = field.zero_grads();
            backward_ray(&field, &out, upstream, &mut scratch, &mut grads);
            let mut by_hand = field.zero_grads();
            let (mut d_sigmas, mut d_rgbs) = (vec![0.0; sigmas.len()], vec![[0.0; 3]; sigmas.len()]);
            let dts = vec![march.step; sigmas.len()];
            composite_backward(&sigmas, &rgbs, &dts, &out, upstream, &mut d_sigmas, &mut d_rgbs);
            for (i, (pos, record)) in records.iter().enumerate() {
                field.backward(*pos, record, d_sigmas[i], d_rgbs[i], &mut by_hand);
            }
            for (a, b) in [
                (grads.grid.values(), by_hand.grid.values()),
                (&grads.density, &by_hand.density),
                (&grads.colour, &by_hand.colour),
            ] {
                assert!(a.iter().zip(b.iter()).all(|(x, y)| x.to_bits() == y.to_bits()), "case {case}: gradients");
            }
        }
        assert!(capped >= 6, "only {capped} rays met the sample cap");
        assert!(
            ends_in_tile.iter().filter(|e| **e).count() >= 6,
            "rays ended at too few places in a tile: {ends_in_tile:?}"
        );
    }

    /// The marcher's full backward (compositing -> field) against finite
    /// differences of the marched colour, on a few density-MLP weights.
    #[test]
    fn marched_ray_gradient_matches_finite_differences() {
        let grid = HashGridOptions { levels: 4, log2_table_size: 10, base_resolution: 4, finest_resolution: 32 };
        let (mut field, occupancy) = rough_field(grid, 6);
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

    /// The ray-level backward with a colour code, against central
    /// differences of the marched, recoloured colour: the ray's origin and
    /// direction (from inside the cube, so the samples' distances do not
    /// depend on them), and the code's gain and offset.
    #[test]
    fn ray_and_colour_code_gradients_match_finite_differences() {
        // Coarse levels: random entries on fine ones make the field too rough
        // (its slope turns within 1e-3) for a difference quotient to follow.
        let grid = HashGridOptions { levels: 3, log2_table_size: 10, base_resolution: 2, finest_resolution: 8 };
        let (field, occupancy) = rough_field(grid, 7);
        // No early stop: a sample dropped where the light runs out is a jump of
        // that little light, which a difference quotient of a tiny step sees.
        let march = MarchOptions { step: 0.05, min_transmittance: 0.0, ..Default::default() };
        let background = [0.2, 0.6, 0.9];
        let upstream = [0.3f32, 0.5, -0.8];
        let code = ColourCode { gain: [1.2, 0.8, 1.05], offset: [0.05, -0.1, 0.02] };
        let dir = {
            let d = [0.15f64, 0.95, 0.25];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            d.map(|v| (v / n) as f32)
        };
        let ray = Ray { origin: [0.43, 0.03, 0.36], dir };
        let mut scratch = RayScratch::default();
        let mut probe = RayScratch::default();
        let mut render = |ray: &Ray, code: &ColourCode| {
            let out = march_ray(&field, &occupancy, ray, &march, 0.5, background, &mut probe);
            let out = recolour(&mut probe, &out, background, code);
            let loss = (0..3).map(|k| upstream[k] as f64 * out.rgb[k] as f64).sum::<f64>();
            (loss, probe.num_samples())
        };
        let (_, samples) = render(&ray, &code);
        assert!(samples >= 15, "{samples} samples");
        let before = march_ray(&field, &occupancy, &ray, &march, 0.5, background, &mut scratch);
        let out = recolour(&mut scratch, &before, background, &code);
        // The recoloured composite is the samples' own: gain * c + offset, composited.
        let direct = composite(&scratch.sigmas, &scratch.rgbs, &scratch.dts, background);
        for k in 0..3 {
            assert!((direct.rgb[k] - out.rgb[k]).abs() < 1e-5);
        }
        let mut grads = field.zero_grads();
        let analytic = backward_ray_corrected(&field, Some(&ray), &out, upstream, code.gain, &mut scratch, &mut grads);
        let code_grads = colour_code_backward(&before, background, upstream);
        // The ray's steps are small: the field is piecewise trilinear behind
        // ReLUs, and a step across a face or kink blurs the slope.
        let (h, h_ray) = (1e-3f32, 1e-4f32);
        let check = |name: &str, analytic: f32, h: f32, plus: (f64, usize), minus: (f64, usize)| {
            assert_eq!((plus.1, minus.1), (samples, samples), "{name}: the step moved a sample across the exit");
            let numeric = (plus.0 - minus.0) / (2.0 * h as f64);
            // f32 marching noise ~1e-6 / 2e-3 plus curvature: 2% or 2e-3.
            assert!(
                (analytic as f64 - numeric).abs() <= 0.02 * numeric.abs() + 2e-3,
                "{name}: analytic {analytic} vs finite difference {numeric}"
            );
        };
        for k in 0..3 {
            let shifted = |delta: f32, origin: bool| {
                let mut r = ray;
                if origin {
                    r.origin[k] += delta;
                } else {
                    r.dir[k] += delta;
                }
                r
            };
            let (p, m) = (render(&shifted(h_ray, true), &code), render(&shifted(-h_ray, true), &code));
            check(&format!("origin[{k}]"), analytic.origin[k], h_ray, p, m);
            let (p, m) = (render(&shifted(h_ray, false), &code), render(&shifted(-h_ray, false), &code));
            check(&format!("dir[{k}]"), analytic.dir[k], h_ray, p, m);
            let (mut up, mut down) = (code, code);
            up.gain[k] += h;
            down.gain[k] -= h;
            let (p, m) = (render(&ray, &up), render(&ray, &down));
            check(&format!("gain[{k}]"), code_grads.gain[k], h, p, m);
            let (mut up, mut down) = (code, code);
            up.offset[k] += h;
            down.offset[k] -= h;
            let (p, m) = (render(&ray, &up), render(&ray, &down));
            check(&format!("offset[{k}]"), code_grads.offset[k], h, p, m);
        }
        // The origin and direction gradients are not trivially small.
        assert!(analytic.origin.iter().chain(&analytic.dir).filter(|g| g.abs() > 1e-2).count() >= 4, "{analytic:?}");
        // And the field's gradients equal backward_ray's without a code at gain 1.
        let before = march_ray(&field, &occupancy, &ray, &march, 0.5, background, &mut scratch);
        let mut plain = field.zero_grads();
        backward_ray(&field, &before, upstream, &mut scratch, &mut plain);
        let mut with_ray = field.zero_grads();
        backward_ray_corrected(&field, Some(&ray), &before, upstream, [1.0; 3], &mut scratch, &mut with_ray);
        assert_eq!((plain.grid, plain.density, plain.colour), (with_ray.grid, with_ray.density, with_ray.colour));
    }

    #[test]
    fn contraction_keeps_the_inner_box_and_brings_infinity_to_the_faces() {
        let c = Contraction { inner_half: 0.125 };
        // Inside the inner box: a scaled copy in the cube's middle half.
        let (q, r) = c.contract([0.6, 0.5, 0.45]);
        assert!((r - 0.8).abs() < 1e-6);
        assert!((q[0] - 0.7).abs() < 1e-6 && (q[1] - 0.5).abs() < 1e-6 && (q[2] - 0.4).abs() < 1e-6, "{q:?}");
        // Twice the inner half side out: 1.5 of it, i.e. 0.875 of the cube.
        let (q, r) = c.contract([0.75, 0.5, 0.5]);
        assert!((r - 2.0).abs() < 1e-6 && (q[0] - 0.875).abs() < 1e-6);
        // Far away: just inside the face, and outward order is kept.
        let (far, _) = c.contract([1e4, 0.5, 0.5]);
        let (farther, _) = c.contract([1e5, 0.5, 0.5]);
        assert!(far[0] < farther[0] && farther[0] < 1.0 && farther[0] > 0.999);
        assert!(Contraction { inner_half: 0.0 }.check().is_err() && c.check().is_ok());
    }

    /// A contracted ray from the middle of the box runs out towards
    /// infinity (to where an uncontracted ray has long left the cube) in a
    /// bounded number of samples.
    #[test]
    fn a_contracted_ray_runs_out_towards_infinity_in_few_samples() {
        let options = FieldOptions {
            grid: HashGridOptions { levels: 2, log2_table_size: 8, base_resolution: 4, finest_resolution: 8 },
            seed: 1,
        };
        let field = Field::new(&options).unwrap();
        let occupancy = OccupancyGrid::new(&OccupancyOptions { resolution: 8, ..Default::default() }).unwrap();
        let march = MarchOptions {
            step: 3f32.sqrt() / 128.0,
            max_samples: 1024,
            contraction: Some(Contraction { inner_half: 0.125 }),
            ..Default::default()
        };
        march.check().unwrap();
        let ray = Ray { origin: [0.5, 0.5, 0.5], dir: [1.0, 0.0, 0.0] };
        let mut scratch = RayScratch::default();
        let out = march_ray(&field, &occupancy, &ray, &march, 0.5, [0.0, 1.0, 0.0], &mut scratch);
        let n = scratch.num_samples();
        // Inner box 0.25 / step ~ 18 samples, the rest ~ 0.25 / step more.
        assert!((20..200).contains(&n), "{n} samples");
        // Its last sample hundreds of inner half sides out, a hair from the cube's face.
        let last = scratch.positions.last().unwrap()[0];
        assert!(last > 0.999 && *scratch.ts.last().unwrap() > 50.0, "the ray stopped at {last}");
        assert!(scratch.positions.iter().all(|p| p.iter().all(|v| (0.0..=1.0).contains(v))));
        // The field's samples lie ever closer to the face, never past it.
        assert!(scratch.positions.windows(2).all(|w| w[1][0] > w[0][0]));
        // A young field is nearly empty: most of the background shows.
        assert!(out.transmittance > 0.5 && out.rgb[1] > 0.5);
    }
}
