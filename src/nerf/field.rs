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
use super::hash_grid::{HashGrid, HashGridOptions};
use super::mlp::Mlp;
use crate::error::Result;

/// Width of the hidden layers of both networks.
pub const HIDDEN_WIDTH: usize = 64;
/// Outputs of the density network (log-density first), all fed to the colour network.
pub const DENSITY_FEATURES: usize = 16;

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
    pub grid: Vec<f32>,
    pub density: Vec<f32>,
    pub colour: Vec<f32>,
}

impl FieldGrads {
    pub fn zero(&mut self) {
        self.grid.fill(0.0);
        self.density.fill(0.0);
        self.colour.fill(0.0);
    }

    /// `self += other`.
    pub fn add(&mut self, other: &FieldGrads) {
        for (a, b) in
            [(&mut self.grid, &other.grid), (&mut self.density, &other.density), (&mut self.colour, &other.colour)]
        {
            for (x, y) in a.iter_mut().zip(b.iter()) {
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
            grid: vec![0.0; self.grid.num_params()],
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

    /// Density and colour at `pos` seen along a direction with encoding `sh`
    /// (see [`view_encoding`]); `record` (`record_len` floats) keeps what
    /// [`Field::backward`] needs.
    pub fn forward(&self, pos: [f32; 3], sh: &[f32; SH_DEGREE4_DIM], record: &mut [f32]) -> (f32, [f32; 3]) {
        let layout = self.layout();
        let (encoding, rest) = record[layout.encoding..layout.len].split_at_mut(layout.density_act);
        self.grid.encode(pos, encoding);
        let (density_act, rest) = rest.split_at_mut(layout.colour_in - layout.density_act);
        self.density.forward(encoding, density_act);
        let density_out = self.density.output(density_act);
        let sigma = trunc_exp(density_out[0]);
        let (colour_in, colour_act) = rest.split_at_mut(layout.colour_act - layout.colour_in);
        colour_in[..SH_DEGREE4_DIM].copy_from_slice(sh);
        colour_in[SH_DEGREE4_DIM..].copy_from_slice(density_out);
        self.colour.forward(colour_in, colour_act);
        let raw = self.colour.output(colour_act);
        (sigma, [sigmoid(raw[0]), sigmoid(raw[1]), sigmoid(raw[2])])
    }

    /// Adds d loss / d parameters for one sample given d loss / d sigma and
    /// d loss / d rgb, from the record its forward pass filled.
    pub fn backward(&self, pos: [f32; 3], record: &[f32], d_sigma: f32, d_rgb: [f32; 3], grads: &mut FieldGrads) {
        self.backward_inner::<false>(pos, record, d_sigma, d_rgb, grads);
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
        self.backward_inner::<true>(pos, record, d_sigma, d_rgb, grads)
    }

    fn backward_inner<const INPUTS: bool>(
        &self,
        pos: [f32; 3],
        record: &[f32],
        d_sigma: f32,
        d_rgb: [f32; 3],
        grads: &mut FieldGrads,
    ) -> SampleInputGrads {
        let layout = self.layout();
        let encoding = &record[layout.encoding..layout.density_act];
        let density_act = &record[layout.density_act..layout.colour_in];
        let colour_in = &record[layout.colour_in..layout.colour_act];
        let colour_act = &record[layout.colour_act..layout.len];
        let raw_rgb = self.colour.output(colour_act);
        let mut d_raw_rgb = [0f32; 3];
        for c in 0..3 {
            d_raw_rgb[c] = d_rgb[c] * sigmoid_backward_from_output(sigmoid(raw_rgb[c]));
        }
        let mut d_colour_in = [0f32; SH_DEGREE4_DIM + DENSITY_FEATURES];
        self.colour.backward(colour_in, colour_act, &d_raw_rgb, &mut grads.colour, Some(&mut d_colour_in));
        let mut d_density_out = [0f32; DENSITY_FEATURES];
        d_density_out.copy_from_slice(&d_colour_in[SH_DEGREE4_DIM..]);
        let log_density = self.density.output(density_act)[0];
        d_density_out[0] += d_sigma * trunc_exp_backward(log_density);
        let mut d_encoding = [0f32; 64];
        let d_encoding = &mut d_encoding[..self.grid.output_dim()];
        self.density.backward(encoding, density_act, &d_density_out, &mut grads.density, Some(d_encoding));
        let mut inputs = SampleInputGrads::default();
        if INPUTS {
            inputs.point = self.grid.backward_with_point(pos, d_encoding, &mut grads.grid);
            inputs.view.copy_from_slice(&d_colour_in[..SH_DEGREE4_DIM]);
        } else {
            self.grid.backward(pos, d_encoding, &mut grads.grid);
        }
        inputs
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
                let analytic = [&grads.grid, &grads.density, &grads.colour][part][i] as f64;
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
