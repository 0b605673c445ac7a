//! Small dense MLPs with ReLU hidden layers and a linear output, forward
//! and backward one sample at a time. Like tiny-cuda-nn's fully fused
//! networks they have no biases (the hash encoding and the density features
//! give every layer an input that can play the role of one). Weights are
//! stored layer after layer, each `[input][output]`, so both the forward
//! product and the weight gradient run along contiguous output rows, which
//! the compiler vectorises.

use crate::error::{Error, Result};
use crate::synthetic::rng::Rng;

/// Widest layer the stack scratch of [`Mlp::backward`] holds.
pub const MAX_WIDTH: usize = 128;

/// `out = W^T x` for `W` stored `[input][output]`; `out` is overwritten.
#[inline]
pub fn dense_forward(weights: &[f32], input: &[f32], out: &mut [f32]) {
    let n_out = out.len();
    out.fill(0.0);
    for (row, x) in weights.chunks_exact(n_out).zip(input) {
        if *x == 0.0 {
            continue;
        }
        for (o, w) in out.iter_mut().zip(row) {
            *o += w * x;
        }
    }
}

/// Backward of [`dense_forward`]: adds `x dy^T` to `grad_weights` and, when
/// asked, writes `d_input = W dy`.
#[inline]
pub fn dense_backward(
    weights: &[f32],
    input: &[f32],
    d_out: &[f32],
    grad_weights: &mut [f32],
    d_input: Option<&mut [f32]>,
) {
    let n_out = d_out.len();
    for (grad_row, x) in grad_weights.chunks_exact_mut(n_out).zip(input) {
        if *x == 0.0 {
            continue;
        }
        for (g, d) in grad_row.iter_mut().zip(d_out) {
            *g += x * d;
        }
    }
    if let Some(d_input) = d_input {
        for (di, row) in d_input.iter_mut().zip(weights.chunks_exact(n_out)) {
            *di = row.iter().zip(d_out).map(|(w, d)| w * d).sum();
        }
    }
}

#[inline]
pub fn relu_in_place(values: &mut [f32]) {
    for v in values {
        *v = v.max(0.0);
    }
}

/// Backward of ReLU written with its output: zero the gradient where the unit was off.
#[inline]
pub fn relu_backward_in_place(output: &[f32], d: &mut [f32]) {
    for (g, y) in d.iter_mut().zip(output) {
        if *y <= 0.0 {
            *g = 0.0;
        }
    }
}

#[derive(Debug, Clone)]
pub struct Mlp {
    /// Layer widths, input first: `[32, 64, 16]` is one hidden layer of 64.
    pub dims: Vec<usize>,
    pub weights: Vec<f32>,
    offsets: Vec<usize>,
}

impl Mlp {
    /// He-uniform initialisation (bound `sqrt(6 / fan_in)`), which keeps
    /// ReLU activations at unit scale through the layers.
    pub fn new(dims: &[usize], seed: u64) -> Result<Self> {
        if dims.len() < 2 || dims.iter().any(|d| *d == 0 || *d > MAX_WIDTH) {
            return Err(Error::InvalidInput {
                detail: format!("MLP widths {dims:?}: need an input and an output, each layer 1..={MAX_WIDTH} wide"),
            });
        }
        let mut rng = Rng::new(seed);
        let mut weights = Vec::new();
        let mut offsets = Vec::new();
        for pair in dims.windows(2) {
            offsets.push(weights.len());
            let bound = (6.0 / pair[0] as f64).sqrt();
            weights.extend((0..pair[0] * pair[1]).map(|_| rng.uniform(-bound, bound) as f32));
        }
        offsets.push(weights.len());
        Ok(Self { dims: dims.to_vec(), weights, offsets })
    }

    pub fn num_params(&self) -> usize {
        self.weights.len()
    }

    pub fn input_dim(&self) -> usize {
        self.dims[0]
    }

    pub fn output_dim(&self) -> usize {
        *self.dims.last().unwrap_or(&0)
    }

    /// Length of the buffer [`Mlp::forward`] fills: every layer's output.
    pub fn activations_len(&self) -> usize {
        self.dims[1..].iter().sum()
    }

    fn layer_weights(&self, layer: usize) -> &[f32] {
        &self.weights[self.offsets[layer]..self.offsets[layer + 1]]
    }

    /// Runs the network; `activations` receives each layer's output (after
    /// ReLU for hidden layers), the network output last.
    pub fn forward(&self, input: &[f32], activations: &mut [f32]) {
        let layers = self.dims.len() - 1;
        let mut start = 0;
        for layer in 0..layers {
            let width = self.dims[layer + 1];
            let (done, rest) = activations.split_at_mut(start);
            let x = if layer == 0 { input } else { &done[start - self.dims[layer]..] };
            let out = &mut rest[..width];
            dense_forward(self.layer_weights(layer), x, out);
            if layer + 1 < layers {
                relu_in_place(out);
            }
            start += width;
        }
    }

    /// The network output within `activations`.
    pub fn output<'a>(&self, activations: &'a [f32]) -> &'a [f32] {
        &activations[activations.len() - self.output_dim()..]
    }

    /// Adds d loss / d weights to `grad_weights` given d loss / d output,
    /// and writes d loss / d input when asked.
    pub fn backward(
        &self,
        input: &[f32],
        activations: &[f32],
        d_output: &[f32],
        grad_weights: &mut [f32],
        mut d_input: Option<&mut [f32]>,
    ) {
        let layers = self.dims.len() - 1;
        let mut d_current = [0f32; MAX_WIDTH];
        let mut d_next = [0f32; MAX_WIDTH];
        d_current[..d_output.len()].copy_from_slice(d_output);
        let mut end = activations.len();
        for layer in (0..layers).rev() {
            let width = self.dims[layer + 1];
            let in_width = self.dims[layer];
            let start = end - width;
            let x = if layer == 0 { input } else { &activations[start - in_width..start] };
            let grad = &mut grad_weights[self.offsets[layer]..self.offsets[layer + 1]];
            let wants_input = layer > 0 || d_input.is_some();
            let d_in: Option<&mut [f32]> = if layer == 0 {
                d_input.as_deref_mut()
            } else if wants_input {
                Some(&mut d_next[..in_width])
            } else {
                None
            };
            dense_backward(self.layer_weights(layer), x, &d_current[..width], grad, d_in);
            if layer > 0 {
                relu_backward_in_place(x, &mut d_next[..in_width]);
                d_current[..in_width].copy_from_slice(&d_next[..in_width]);
            }
            end = start;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central-difference step on weights and inputs of order 1.
    const FD_STEP: f64 = 1e-3;
    /// The checks below run the forward pass in f32 and difference in f64:
    /// a dense layer is linear, so the difference is exact up to f32
    /// rounding of the outputs (~1e-7 relative of |out| ~ 10 -> 1e-6 / 2e-3
    /// = 5e-4 absolute). Through ReLU the same holds unless a step crosses a
    /// kink, which the inputs here avoid. Wrong gradients are off by O(0.1).
    const FD_ABS_TOL: f64 = 3e-3;

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = Rng::new(seed);
        (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect()
    }

    fn dot(a: &[f32], b: &[f32]) -> f64 {
        a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
    }

    #[test]
    fn a_dense_layer_gradient_matches_finite_differences() {
        let (n_in, n_out) = (7, 5);
        let mut weights = random(n_in * n_out, 1);
        let mut input = random(n_in, 2);
        let upstream = random(n_out, 3);
        let loss = |w: &[f32], x: &[f32]| {
            let mut out = vec![0.0; n_out];
            dense_forward(w, x, &mut out);
            dot(&out, &upstream)
        };
        let mut grad_w = vec![0.0; weights.len()];
        let mut grad_x = vec![0.0; n_in];
        dense_backward(&weights, &input, &upstream, &mut grad_w, Some(&mut grad_x));
        for i in 0..weights.len() {
            let original = weights[i];
            weights[i] = original + FD_STEP as f32;
            let plus = loss(&weights, &input);
            weights[i] = original - FD_STEP as f32;
            let minus = loss(&weights, &input);
            weights[i] = original;
            let numeric = (plus - minus) / (2.0 * FD_STEP);
            assert!((grad_w[i] as f64 - numeric).abs() < FD_ABS_TOL, "w[{i}]: {} vs {numeric}", grad_w[i]);
        }
        for i in 0..n_in {
            let original = input[i];
            input[i] = original + FD_STEP as f32;
            let plus = loss(&weights, &input);
            input[i] = original - FD_STEP as f32;
            let minus = loss(&weights, &input);
            input[i] = original;
            let numeric = (plus - minus) / (2.0 * FD_STEP);
            assert!((grad_x[i] as f64 - numeric).abs() < FD_ABS_TOL, "x[{i}]: {} vs {numeric}", grad_x[i]);
        }
    }

    #[test]
    fn relu_backward_passes_gradient_only_where_the_unit_is_on() {
        let mut values = vec![-1.0, 0.5, 0.0, 2.0];
        relu_in_place(&mut values);
        assert_eq!(values, vec![0.0, 0.5, 0.0, 2.0]);
        let mut d = vec![1.0, 2.0, 3.0, 4.0];
        relu_backward_in_place(&values, &mut d);
        assert_eq!(d, vec![0.0, 2.0, 0.0, 4.0]);
    }

    /// Both network shapes the field uses, checked end to end: every weight
    /// of every layer and every input against central differences.
    #[test]
    fn network_gradients_match_finite_differences_for_both_field_networks() {
        for (dims, seed) in [(vec![32usize, 64, 16], 4u64), (vec![32usize, 64, 64, 3], 5)] {
            let mut mlp = Mlp::new(&dims, seed).unwrap();
            let mut input = random(dims[0], seed + 10);
            let upstream = random(mlp.output_dim(), seed + 20);
            let loss = |mlp: &Mlp, x: &[f32]| {
                let mut act = vec![0.0; mlp.activations_len()];
                mlp.forward(x, &mut act);
                dot(mlp.output(&act), &upstream)
            };
            let mut act = vec![0.0; mlp.activations_len()];
            mlp.forward(&input, &mut act);
            let mut grad_w = vec![0.0; mlp.num_params()];
            let mut grad_x = vec![0.0; dims[0]];
            mlp.backward(&input, &act, &upstream, &mut grad_w, Some(&mut grad_x));
            let mut nonzero = 0;
            // Every 3rd weight keeps the test quick while touching every layer.
            for i in (0..mlp.num_params()).step_by(3) {
                let original = mlp.weights[i];
                mlp.weights[i] = original + FD_STEP as f32;
                let plus = loss(&mlp, &input);
                mlp.weights[i] = original - FD_STEP as f32;
                let minus = loss(&mlp, &input);
                mlp.weights[i] = original;
                let numeric = (plus - minus) / (2.0 * FD_STEP);
                assert!((grad_w[i] as f64 - numeric).abs() < FD_ABS_TOL, "{dims:?} w[{i}]: {} vs {numeric}", grad_w[i]);
                nonzero += (numeric.abs() > 1e-3) as usize;
            }
            assert!(
                nonzero > mlp.num_params() / 12,
                "{dims:?}: only {nonzero} weights matter; the check would be vacuous"
            );
            for i in 0..dims[0] {
                let original = input[i];
                input[i] = original + FD_STEP as f32;
                let plus = loss(&mlp, &input);
                input[i] = original - FD_STEP as f32;
                let minus = loss(&mlp, &input);
                input[i] = original;
                let numeric = (plus - minus) / (2.0 * FD_STEP);
                assert!((grad_x[i] as f64 - numeric).abs() < FD_ABS_TOL, "{dims:?} x[{i}]: {} vs {numeric}", grad_x[i]);
            }
        }
    }
}
