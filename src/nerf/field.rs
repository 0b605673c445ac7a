//! The radiance field: hash encoding -> density MLP (one hidden layer of 64,
//! 16 outputs: the first is log-density through truncated exp, all 16 are
//! the "density features") -> colour MLP (two hidden layers of 64) on the
//! degree-4 spherical-harmonics view encoding concatenated with the density
//! features -> sigmoid RGB. This is instant-ngp's NeRF network; forward
//! keeps per sample what the analytic backward needs.
//!
//! Memory budget (defaults; parameters + Adam's two moments, 12 bytes a
//! parameter): hash table 3,295,214 parameters (16 levels x 2 features,
//! levels 0-4 dense with 205,815 vertices, 11 hashed levels of 2^17
//! entries) + MLPs 9,408 (density 32x64 + 64x16, colour 32x64 + 64x64 +
//! 64x3, no biases) = 3,304,622 parameters = 13.2 MB, x3 = 39.7 MB; the
//! 128^3 occupancy grid adds 8.4 MB of f32 values and 0.26 MB of bits:
//! 48.3 MB in all, under the 64 MB a browser tab is given. Training adds
//! one gradient buffer (13.2 MB) per worker thread; rendering needs none.
//! The `budget_*` test checks these numbers.

use super::activations::{sigmoid, sigmoid_backward_from_output, trunc_exp, trunc_exp_backward};
use super::encoding::{sh_degree4, SH_DEGREE4_DIM};
use super::hash_grid::{HashGrid, HashGridOptions, TableGrads};
use super::mlp::{Mlp, TILE};
use crate::error::Result;

/// Width of the hidden layers of both networks.
pub const HIDDEN_WIDTH: usize = 64;
/// Outputs of the density network (log-density first), all fed to the colour network.
pub const DENSITY_FEATURES: usize = 16;
/// Widest hash encoding (32 levels of 2 features).
const MAX_ENCODING: usize = 64;
/// Activations of one sample in each network: the hidden layers and the output.
const DENSITY_ACTIVATIONS: usize = HIDDEN_WIDTH + DENSITY_FEATURES;
const COLOUR_ACTIVATIONS: usize = 2 * HIDDEN_WIDTH + 3;

#[derive(Debug, Clone, PartialEq, Default)]
pub struct FieldOptions {
    pub grid: HashGridOptions,
    pub seed: u64,
}

impl FieldOptions {
    pub fn check(&self) -> Result<()> {
        self.grid.check()
    }
}

#[derive(Debug, Clone)]
pub struct Field {
    pub grid: HashGrid,
    pub density: Mlp,
    pub colour: Mlp,
}

/// Gradients with the layout of a [`Field`]'s parameters.
#[derive(Debug, Clone)]
pub struct FieldGrads {
    pub grid: TableGrads,
    pub density: Vec<f32>,
    pub colour: Vec<f32>,
}

impl FieldGrads {
    pub fn zero(&mut self) {
        self.grid.zero();
        self.density.fill(0.0);
        self.colour.fill(0.0);
    }

    /// `self += others[0]`, then `others[1]`, and so on (the order is what
    /// makes a step's sum one set of bits).
    pub fn add_all(&mut self, others: &[&FieldGrads]) {
        let grids: Vec<&TableGrads> = others.iter().map(|o| &o.grid).collect();
        self.grid.add_all(&grids);
        for other in others {
            for (x, y) in self.density.iter_mut().zip(&other.density) {
                *x += y;
            }
            for (x, y) in self.colour.iter_mut().zip(&other.colour) {
                *x += y;
            }
        }
    }
}

/// Where one sample's intermediate values sit in its record.
#[derive(Debug, Clone, Copy)]
struct RecordLayout {
    encoding: usize,
    density_act: usize,
    colour_in: usize,
    colour_act: usize,
    len: usize,
}

impl Field {
    pub fn new(options: &FieldOptions) -> Result<Self> {
        options.check()?;
        let grid = HashGrid::new(&options.grid, options.seed)?;
        let density = Mlp::new(&[grid.output_dim(), HIDDEN_WIDTH, DENSITY_FEATURES], options.seed ^ 0x0de5)?;
        let colour =
            Mlp::new(&[SH_DEGREE4_DIM + DENSITY_FEATURES, HIDDEN_WIDTH, HIDDEN_WIDTH, 3], options.seed ^ 0xc010)?;
        Ok(Self { grid, density, colour })
    }

    pub fn num_params(&self) -> usize {
        self.grid.num_params() + self.density.num_params() + self.colour.num_params()
    }

    /// Bytes of parameters plus Adam's first and second moments.
    pub fn training_state_bytes(&self) -> usize {
        self.num_params() * 3 * std::mem::size_of::<f32>()
    }

    pub fn zero_grads(&self) -> FieldGrads {
        FieldGrads {
            grid: TableGrads::new(self.grid.num_params()),
            density: vec![0.0; self.density.num_params()],
            colour: vec![0.0; self.colour.num_params()],
        }
    }

    fn layout(&self) -> RecordLayout {
        let encoding = 0;
        let density_act = encoding + self.grid.output_dim();
        let colour_in = density_act + self.density.activations_len();
        let colour_act = colour_in + self.colour.input_dim();
        RecordLayout { encoding, density_act, colour_in, colour_act, len: colour_act + self.colour.activations_len() }
    }

    /// Floats one sample's record takes.
    pub fn record_len(&self) -> usize {
        self.layout().len
    }

    /// Density alone (for the occupancy grid).
    pub fn density_at(&self, pos: [f32; 3]) -> f32 {
        let mut encoding = [0f32; 64];
        let encoding = &mut encoding[..self.grid.output_dim()];
        self.grid.encode(pos, encoding);
        let mut act = [0f32; HIDDEN_WIDTH + DENSITY_FEATURES];
        self.density.forward(encoding, &mut act);
        trunc_exp(act[HIDDEN_WIDTH])
    }

    /// [`Field::density_at`] of each point, [`TILE`] at a time (the same bits).
    pub fn densities(&self, positions: &[[f32; 3]], out: &mut [f32]) {
        let mut records = vec![0f32; TILE * self.record_len()];
        for (points, out) in positions.chunks(TILE).zip(out.chunks_mut(TILE)) {
            self.density_tile(points, &mut records, out);
        }
    }

    /// Density and colour at `pos` seen along a direction with encoding `sh`
    /// (see [`view_encoding`]); `record` (`record_len` floats) keeps what
    /// [`Field::backward`] needs. The same bits as a tile of one
    /// ([`Field::density_tile`], then [`Field::colour_tile`]).
    pub fn forward(&self, pos: [f32; 3], sh: &[f32; SH_DEGREE4_DIM], record: &mut [f32]) -> (f32, [f32; 3]) {
        let mut sigma = [0f32];
        self.density_tile(&[pos], record, &mut sigma);
        let mut rgb = [[0f32; 3]];
        self.colour_tile(sh, record, &mut rgb);
        (sigma[0], rgb[0])
    }

    /// The density half of [`Field::forward`] for up to [`TILE`] points at
    /// once: encodes them and runs the density network, filling the
    /// encoding and density parts of their records (`records` holds one
    /// `record_len` record per point) and their densities in `sigmas`. The
    /// marcher composites these before it asks for colour, so the samples
    /// past a ray's end get none.
    pub fn density_tile(&self, positions: &[[f32; 3]], records: &mut [f32], sigmas: &mut [f32]) {
        let n = positions.len();
        let layout = self.layout();
        let encoding_dim = self.grid.output_dim();
        let mut encodings = [0f32; TILE * MAX_ENCODING];
        for (s, pos) in positions.iter().enumerate() {
            self.grid.encode(*pos, &mut encodings[s * encoding_dim..(s + 1) * encoding_dim]);
        }
        let mut tile = [0f32; TILE * DENSITY_ACTIVATIONS];
        self.density.forward_tile(&encodings[..n * encoding_dim], &mut tile, n);
        let log_densities = self.density.tile_output(&tile, n);
        for (s, record) in records.chunks_exact_mut(layout.len).take(n).enumerate() {
            record[layout.encoding..layout.density_act]
                .copy_from_slice(&encodings[s * encoding_dim..(s + 1) * encoding_dim]);
            self.density.tile_to_sample(&tile, s, &mut record[layout.density_act..layout.colour_in]);
            sigmas[s] = trunc_exp(log_densities[s * DENSITY_FEATURES]);
        }
    }

    /// The colour half of [`Field::forward`] for the first `rgbs.len()`
    /// records, which [`Field::density_tile`] filled, seen along one
    /// direction (view encoding `sh`): fills their colour parts and `rgbs`.
    pub fn colour_tile(&self, sh: &[f32; SH_DEGREE4_DIM], records: &mut [f32], rgbs: &mut [[f32; 3]]) {
        let n = rgbs.len();
        let layout = self.layout();
        let in_dim = SH_DEGREE4_DIM + DENSITY_FEATURES;
        let mut inputs = [0f32; TILE * (SH_DEGREE4_DIM + DENSITY_FEATURES)];
        for (s, record) in records.chunks_exact(layout.len).take(n).enumerate() {
            let row = &mut inputs[s * in_dim..(s + 1) * in_dim];
            row[..SH_DEGREE4_DIM].copy_from_slice(sh);
            row[SH_DEGREE4_DIM..].copy_from_slice(self.density.output(&record[layout.density_act..layout.colour_in]));
        }
        let mut tile = [0f32; TILE * COLOUR_ACTIVATIONS];
        self.colour.forward_tile(&inputs[..n * in_dim], &mut tile, n);
        let raw = self.colour.tile_output(&tile, n);
        for (s, record) in records.chunks_exact_mut(layout.len).take(n).enumerate() {
            record[layout.colour_in..layout.colour_act].copy_from_slice(&inputs[s * in_dim..(s + 1) * in_dim]);
            self.colour.tile_to_sample(&tile, s, &mut record[layout.colour_act..layout.len]);
            rgbs[s] = [0, 1, 2].map(|c| sigmoid(raw[s * 3 + c]));
        }
    }

    /// Adds d loss / d parameters for one sample given d loss / d sigma and
    /// d loss / d rgb, from the record its forward pass filled.
    pub fn backward(&self, pos: [f32; 3], record: &[f32], d_sigma: f32, d_rgb: [f32; 3], grads: &mut FieldGrads) {
        self.backward_tile(&[pos], record, &[d_sigma], &[d_rgb], grads);
    }

    /// [`Field::backward`], and the gradient with respect to the sample's
    /// inputs: its point and its view encoding (what pose refinement needs).
    pub fn backward_with_inputs(
        &self,
        pos: [f32; 3],
        record: &[f32],
        d_sigma: f32,
        d_rgb: [f32; 3],
        grads: &mut FieldGrads,
    ) -> SampleInputGrads {
        let mut inputs = [SampleInputGrads::default()];
        self.backward_tile_inner::<true>(&[pos], record, &[d_sigma], &[d_rgb], grads, &mut inputs);
        inputs[0]
    }

    /// [`Field::backward`] for up to [`TILE`] samples at once (`records`
    /// holds their records in order), with the same bits as one by one.
    pub fn backward_tile(
        &self,
        positions: &[[f32; 3]],
        records: &[f32],
        d_sigmas: &[f32],
        d_rgbs: &[[f32; 3]],
        grads: &mut FieldGrads,
    ) {
        self.backward_tile_inner::<false>(positions, records, d_sigmas, d_rgbs, grads, &mut []);
    }

    /// [`Field::backward_with_inputs`] for up to [`TILE`] samples at once;
    /// `inputs` receives each sample's input gradients.
    pub fn backward_tile_with_inputs(
        &self,
        positions: &[[f32; 3]],
        records: &[f32],
        d_sigmas: &[f32],
        d_rgbs: &[[f32; 3]],
        grads: &mut FieldGrads,
        inputs: &mut [SampleInputGrads],
    ) {
        self.backward_tile_inner::<true>(positions, records, d_sigmas, d_rgbs, grads, inputs);
    }

    fn backward_tile_inner<const INPUTS: bool>(
        &self,
        positions: &[[f32; 3]],
        records: &[f32],
        d_sigmas: &[f32],
        d_rgbs: &[[f32; 3]],
        grads: &mut FieldGrads,
        inputs: &mut [SampleInputGrads],
    ) {
        let n = positions.len();
        let layout = self.layout();
        let colour_dim = SH_DEGREE4_DIM + DENSITY_FEATURES;
        let encoding_dim = self.grid.output_dim();
        let mut colour_in = [0f32; TILE * (SH_DEGREE4_DIM + DENSITY_FEATURES)];
        let mut colour_act = [0f32; TILE * COLOUR_ACTIVATIONS];
        let mut encodings = [0f32; TILE * MAX_ENCODING];
        let mut density_act = [0f32; TILE * DENSITY_ACTIVATIONS];
        let mut d_raw_rgb = [0f32; TILE * 3];
        let mut d_density_out = [0f32; TILE * DENSITY_FEATURES];
        for (s, record) in records.chunks_exact(layout.len).take(n).enumerate() {
            colour_in[s * colour_dim..(s + 1) * colour_dim]
                .copy_from_slice(&record[layout.colour_in..layout.colour_act]);
            let sample_colour = &record[layout.colour_act..layout.len];
            self.colour.sample_to_tile(sample_colour, s, &mut colour_act);
            let raw_rgb = self.colour.output(sample_colour);
            for c in 0..3 {
                d_raw_rgb[s * 3 + c] = d_rgbs[s][c] * sigmoid_backward_from_output(sigmoid(raw_rgb[c]));
            }
            encodings[s * encoding_dim..(s + 1) * encoding_dim]
                .copy_from_slice(&record[layout.encoding..layout.density_act]);
            let sample_density = &record[layout.density_act..layout.colour_in];
            self.density.sample_to_tile(sample_density, s, &mut density_act);
            // d loss / d log-density through sigma; the colour network adds its part below.
            d_density_out[s * DENSITY_FEATURES] =
                d_sigmas[s] * trunc_exp_backward(self.density.output(sample_density)[0]);
        }
        let mut d_colour_in = [0f32; TILE * (SH_DEGREE4_DIM + DENSITY_FEATURES)];
        self.colour.backward_tile(
            &colour_in[..n * colour_dim],
            &colour_act,
            &d_raw_rgb[..n * 3],
            &mut grads.colour,
            Some(&mut d_colour_in[..n * colour_dim]),
            n,
        );
        for s in 0..n {
            let through_colour = &d_colour_in[s * colour_dim + SH_DEGREE4_DIM..(s + 1) * colour_dim];
            let through_sigma = d_density_out[s * DENSITY_FEATURES];
            let row = &mut d_density_out[s * DENSITY_FEATURES..(s + 1) * DENSITY_FEATURES];
            row.copy_from_slice(through_colour);
            row[0] += through_sigma;
        }
        let mut d_encoding = [0f32; TILE * MAX_ENCODING];
        self.density.backward_tile(
            &encodings[..n * encoding_dim],
            &density_act,
            &d_density_out[..n * DENSITY_FEATURES],
            &mut grads.density,
            Some(&mut d_encoding[..n * encoding_dim]),
            n,
        );
        for (s, pos) in positions.iter().enumerate() {
            let d_encoding = &d_encoding[s * encoding_dim..(s + 1) * encoding_dim];
            if INPUTS {
                inputs[s].point = self.grid.backward_with_point(*pos, d_encoding, &mut grads.grid);
                inputs[s].view.copy_from_slice(&d_colour_in[s * colour_dim..s * colour_dim + SH_DEGREE4_DIM]);
            } else {
                self.grid.backward(*pos, d_encoding, &mut grads.grid);
            }
        }
    }
}

/// d loss / d a sample's inputs ([`Field::backward_with_inputs`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SampleInputGrads {
    /// With respect to its point in the unit cube.
    pub point: [f32; 3],
    /// With respect to its view encoding ([`view_encoding`]).
    pub view: [f32; SH_DEGREE4_DIM],
}

/// The colour network's view input for a unit direction.
pub fn view_encoding(dir: [f32; 3]) -> [f32; SH_DEGREE4_DIM] {
    sh_degree4(dir)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::rng::Rng;

    /// What a browser tab may hold of parameters and optimiser state (issue 7).
    const BUDGET_BYTES: usize = 64_000_000;
    /// The occupancy grid at its default resolution: 128^3 f32 + 128^3 bits.
    const OCCUPANCY_BYTES: usize = 128 * 128 * 128 * 4 + 128 * 128 * 128 / 8;

    #[test]
    fn budget_defaults_fit_in_64_mb_with_the_stated_counts() {
        let field = Field::new(&FieldOptions::default()).unwrap();
        assert_eq!(field.grid.num_params(), 3_295_214);
        assert_eq!(field.density.num_params() + field.colour.num_params(), 9_408);
        assert_eq!(field.training_state_bytes(), 3_304_622 * 12);
        assert!(
            field.training_state_bytes() + OCCUPANCY_BYTES <= BUDGET_BYTES,
            "{} bytes",
            field.training_state_bytes() + OCCUPANCY_BYTES
        );
    }

    /// The occupancy update's batched densities are the one-point ones, bit for bit.
    #[test]
    fn densities_of_many_points_are_those_of_each() {
        let field = Field::new(&FieldOptions::default()).unwrap();
        let mut rng = Rng::new(5);
        let points: Vec<[f32; 3]> = (0..29).map(|_| [0; 3].map(|_| rng.uniform(-0.1, 1.1) as f32)).collect();
        let mut batched = vec![f32::NAN; points.len()];
        field.densities(&points, &mut batched);
        for (p, d) in points.iter().zip(&batched) {
            assert_eq!(d.to_bits(), field.density_at(*p).to_bits(), "{p:?}");
        }
    }

    /// Steps on table entries, weights of order 0.1-1; the loss below is a
    /// smooth function of them in f32 (sigmoid, exp) away from ReLU kinks.
    const FD_STEP: f64 = 2e-4;
    /// Relative tolerance on parameters whose gradient matters (|g| > 1e-2):
    /// f32 forward noise ~1e-6 / (2 FD_STEP) ~ 3e-4 absolute plus O(h^2)
    /// curvature; a missing chain-rule factor (sigmoid', exp) is off by >25%.
    const FD_REL_TOL: f64 = 0.003;
    const FD_ABS_FLOOR: f64 = 2e-3;

    fn param_mut(field: &mut Field, part: usize, i: usize) -> &mut f32 {
        match part {
            0 => &mut field.grid.table[i],
            1 => &mut field.density.weights[i],
            _ => &mut field.colour.weights[i],
        }
    }

    #[test]
    fn sample_gradient_matches_finite_differences_through_every_part() {
        let options = FieldOptions {
            grid: HashGridOptions { levels: 4, log2_table_size: 8, base_resolution: 2, finest_resolution: 16 },
            seed: 3,
        };
        let mut field = Field::new(&options).unwrap();
        let mut rng = Rng::new(8);
        for v in &mut field.grid.table {
            *v = rng.uniform(-1.0, 1.0) as f32;
        }
        let pos = [0.31, 0.62, 0.47];
        let sh = view_encoding([0.6, 0.0, 0.8]);
        let (w_sigma, w_rgb) = (0.3f64, [0.7f64, -0.4, 0.9]);
        let loss = |field: &Field| {
            let mut record = vec![0.0; field.record_len()];
            let (sigma, rgb) = field.forward(pos, &sh, &mut record);
            // log keeps the exp-scaled density on the same footing as colour.
            w_sigma * ((sigma as f64).ln() + sigma as f64) + (0..3).map(|c| w_rgb[c] * rgb[c] as f64).sum::<f64>()
        };
        let mut record = vec![0.0; field.record_len()];
        let (sigma, _) = field.forward(pos, &sh, &mut record);
        let d_sigma = (w_sigma * (1.0 / sigma as f64 + 1.0)) as f32;
        let mut grads = field.zero_grads();
        field.backward(pos, &record, d_sigma, [0.7, -0.4, 0.9], &mut grads);
        let mut checked = [0usize; 3];
        for part in 0..3 {
            let n = [field.grid.num_params(), field.density.num_params(), field.colour.num_params()][part];
            for i in 0..n {
                let analytic = [grads.grid.values(), &grads.density, &grads.colour][part][i] as f64;
                if analytic.abs() < 1e-3 || (part > 1 && i % 5 != 0) {
                    continue;
                }
                let original = *param_mut(&mut field, part, i);
                *param_mut(&mut field, part, i) = original + FD_STEP as f32;
                let plus = loss(&field);
                *param_mut(&mut field, part, i) = original - FD_STEP as f32;
                let minus = loss(&field);
                *param_mut(&mut field, part, i) = original;
                let numeric = (plus - minus) / (2.0 * FD_STEP);
                assert!(
                    (analytic - numeric).abs() <= FD_REL_TOL * numeric.abs() + FD_ABS_FLOOR,
                    "part {part} param {i}: analytic {analytic} vs finite difference {numeric}"
                );
                checked[part] += 1;
            }
        }
        assert!(checked.iter().all(|c| *c >= 5), "too few parameters with a gradient to check: {checked:?}");
    }
}
