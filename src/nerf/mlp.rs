//! Small dense MLPs with ReLU hidden layers and a linear output, forward
//! and backward one sample at a time or a tile of up to [`TILE`] samples at
//! once. Like tiny-cuda-nn's fully fused networks they have no biases (the
//! hash encoding and the density features give every layer an input that
//! can play the role of one). Weights are stored layer after layer, each
//! `[input][output]`, so both the forward product and the weight gradient
//! run along contiguous output rows, which the compiler vectorises.
//!
//! The tile kernels keep a block of outputs of several samples in registers
//! while they pass once over the weights (and the weight gradient), where
//! one sample at a time reads and writes every row for every sample. They
//! multiply and add separately (no fused multiply-add) in the one-sample
//! order, so a tile gives the same bits as its samples one by one, natively
//! (SSE2, or AVX2 where the CPU has it) and in the page (simd128).

use crate::error::{Error, Result};
use crate::synthetic::rng::Rng;

/// Widest layer the stack scratch of [`Mlp::backward`] holds.
pub const MAX_WIDTH: usize = 128;

/// Samples a tile of [`Mlp::forward_tile`] and [`Mlp::backward_tile`] holds;
/// the marcher evaluates a ray's samples this many at a time.
pub const TILE: usize = 8;
/// Outputs of one register block of the tile kernels.
const BLOCK: usize = 16;
/// Samples of one register block of the forward kernel.
const GROUP: usize = 4;

/// Whether this CPU runs the 256-bit build of the tile kernels.
#[cfg(target_arch = "x86_64")]
#[inline]
fn has_avx2() -> bool {
    std::is_x86_feature_detected!("avx2")
}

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

/// `out[s] = W^T x[s]` for the `n` samples of a tile: `x` holds rows of
/// `n_in`, `out` rows of `n_out`. Each output is summed over the inputs in
/// order from zero, as [`dense_forward`] sums it.
#[inline(always)]
fn dense_forward_tile(weights: &[f32], n_in: usize, n_out: usize, x: &[f32], out: &mut [f32], n: usize) {
    let mut s0 = 0;
    while s0 + GROUP <= n {
        forward_rows::<GROUP>(weights, n_in, n_out, &x[s0 * n_in..], &mut out[s0 * n_out..]);
        s0 += GROUP;
    }
    while s0 < n {
        forward_rows::<1>(weights, n_in, n_out, &x[s0 * n_in..], &mut out[s0 * n_out..]);
        s0 += 1;
    }
}

/// [`dense_forward_tile`] for `S` samples: blocks of [`BLOCK`] outputs,
/// then the outputs left over one at a time.
#[inline(always)]
fn forward_rows<const S: usize>(weights: &[f32], n_in: usize, n_out: usize, x: &[f32], out: &mut [f32]) {
    let rows: [&[f32]; S] = std::array::from_fn(|s| &x[s * n_in..(s + 1) * n_in]);
    let mut o0 = 0;
    while o0 + BLOCK <= n_out {
        let mut acc = [[0f32; BLOCK]; S];
        for i in 0..n_in {
            let w: &[f32; BLOCK] = weights[i * n_out + o0..i * n_out + o0 + BLOCK].try_into().unwrap();
            for s in 0..S {
                let xs = rows[s][i];
                for k in 0..BLOCK {
                    acc[s][k] += w[k] * xs;
                }
            }
        }
        for s in 0..S {
            out[s * n_out + o0..s * n_out + o0 + BLOCK].copy_from_slice(&acc[s]);
        }
        o0 += BLOCK;
    }
    for o in o0..n_out {
        let mut acc = [0f32; S];
        for i in 0..n_in {
            let w = weights[i * n_out + o];
            for s in 0..S {
                acc[s] += w * rows[s][i];
            }
        }
        for s in 0..S {
            out[s * n_out + o] = acc[s];
        }
    }
}

/// Backward of [`dense_forward_tile`]: adds `sum_s x[s] dy[s]^T` to
/// `grad_weights` (sample after sample, as [`dense_backward`] adds them)
/// and, when asked, writes `d_input[s] = W dy[s]`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn dense_backward_tile(
    weights: &[f32],
    n_in: usize,
    n_out: usize,
    x: &[f32],
    d_out: &[f32],
    grad_weights: &mut [f32],
    d_input: Option<&mut [f32]>,
    n: usize,
) {
    let mut o0 = 0;
    while o0 + BLOCK <= n_out {
        let mut i0 = 0;
        while i0 + GROUP <= n_in {
            grad_rows::<GROUP>(n_in, n_out, i0, o0, x, d_out, grad_weights, n);
            i0 += GROUP;
        }
        while i0 < n_in {
            grad_rows::<1>(n_in, n_out, i0, o0, x, d_out, grad_weights, n);
            i0 += 1;
        }
        o0 += BLOCK;
    }
    if o0 < n_out {
        for i in 0..n_in {
            for s in 0..n {
                let xs = x[s * n_in + i];
                for o in o0..n_out {
                    grad_weights[i * n_out + o] += xs * d_out[s * n_out + o];
                }
            }
        }
    }
    let Some(d_input) = d_input else { return };
    // Lanes are samples: the tile's gradients transposed, `[output][sample]`.
    let mut d_t = [[0f32; TILE]; MAX_WIDTH];
    for s in 0..n {
        for o in 0..n_out {
            d_t[o][s] = d_out[s * n_out + o];
        }
    }
    let mut i0 = 0;
    while i0 + ROWS <= n_in {
        d_input_rows::<ROWS>(weights, n_in, n_out, i0, &d_t[..n_out], d_input, n);
        i0 += ROWS;
    }
    while i0 < n_in {
        d_input_rows::<1>(weights, n_in, n_out, i0, &d_t[..n_out], d_input, n);
        i0 += 1;
    }
}

/// Rows of the input gradient computed at once by [`dense_backward_tile`]:
/// enough independent sums to keep the adder busy.
const ROWS: usize = 8;

/// `d_input[s][i0 + r] = sum_o W[i0 + r][o] dy[s][o]` for `r < R`, the
/// tile's samples in lanes (`d_t` is `[output][sample]`), each sum from
/// -0.0 and along the outputs in order, as `Iterator::sum` adds.
#[inline(always)]
fn d_input_rows<const R: usize>(
    weights: &[f32],
    n_in: usize,
    n_out: usize,
    i0: usize,
    d_t: &[[f32; TILE]],
    d_input: &mut [f32],
    n: usize,
) {
    let rows: [&[f32]; R] = std::array::from_fn(|r| &weights[(i0 + r) * n_out..(i0 + r + 1) * n_out]);
    let mut acc = [[-0.0f32; TILE]; R];
    for (o, d) in d_t.iter().enumerate() {
        for r in 0..R {
            let w = rows[r][o];
            for s in 0..TILE {
                acc[r][s] += w * d[s];
            }
        }
    }
    for s in 0..n {
        for r in 0..R {
            d_input[s * n_in + i0 + r] = acc[r][s];
        }
    }
}

/// The weight gradient's rows `i0..i0 + R`, outputs `o0..o0 + BLOCK`: each
/// row's block stays in registers while the tile's samples are added in
/// order, `R` rows at once so that the additions do not wait on each other.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn grad_rows<const R: usize>(
    n_in: usize,
    n_out: usize,
    i0: usize,
    o0: usize,
    x: &[f32],
    d_out: &[f32],
    grad_weights: &mut [f32],
    n: usize,
) {
    let mut acc = [[0f32; BLOCK]; R];
    for r in 0..R {
        let at = (i0 + r) * n_out + o0;
        acc[r].copy_from_slice(&grad_weights[at..at + BLOCK]);
    }
    for s in 0..n {
        let d: &[f32; BLOCK] = d_out[s * n_out + o0..s * n_out + o0 + BLOCK].try_into().unwrap();
        let xs = &x[s * n_in + i0..s * n_in + i0 + R];
        for r in 0..R {
            for k in 0..BLOCK {
                acc[r][k] += xs[r] * d[k];
            }
        }
    }
    for r in 0..R {
        let at = (i0 + r) * n_out + o0;
        grad_weights[at..at + BLOCK].copy_from_slice(&acc[r]);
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

    /// Floats the activation tile of [`Mlp::forward_tile`] takes: each
    /// layer's outputs, layer after layer, [`TILE`] rows of that layer's
    /// width each.
    pub fn tile_activations_len(&self) -> usize {
        TILE * self.activations_len()
    }

    /// [`Mlp::forward`] for `n <= TILE` samples at once, with the same bits:
    /// `inputs` holds `n` rows of `input_dim`; `activations`
    /// ([`Mlp::tile_activations_len`]) receives the first `n` rows of every
    /// layer's outputs.
    pub fn forward_tile(&self, inputs: &[f32], activations: &mut [f32], n: usize) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: the CPU has AVX2 (checked just above), the only
            // requirement of the AVX2 build; it indexes memory safely.
            return unsafe { self.forward_tile_avx2(inputs, activations, n) };
        }
        self.forward_tile_portable(inputs, activations, n)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn forward_tile_avx2(&self, inputs: &[f32], activations: &mut [f32], n: usize) {
        self.forward_tile_portable(inputs, activations, n)
    }

    #[inline(always)]
    fn forward_tile_portable(&self, inputs: &[f32], activations: &mut [f32], n: usize) {
        assert!(n <= TILE, "a tile holds at most {TILE} samples, not {n}");
        let layers = self.dims.len() - 1;
        let mut start = 0;
        for layer in 0..layers {
            let (n_in, width) = (self.dims[layer], self.dims[layer + 1]);
            let (done, rest) = activations.split_at_mut(start);
            let x = if layer == 0 { &inputs[..n * n_in] } else { &done[start - TILE * n_in..][..n * n_in] };
            let out = &mut rest[..n * width];
            dense_forward_tile(self.layer_weights(layer), n_in, width, x, out, n);
            if layer + 1 < layers {
                relu_in_place(out);
            }
            start += TILE * width;
        }
    }

    /// Where layer `layer`'s rows start in an activation tile.
    fn tile_layer_start(&self, layer: usize) -> usize {
        TILE * self.dims[1..=layer].iter().sum::<usize>()
    }

    /// The network outputs of a tile's first `n` samples, `n` rows of `output_dim`.
    pub fn tile_output<'a>(&self, activations: &'a [f32], n: usize) -> &'a [f32] {
        let start = self.tile_layer_start(self.dims.len() - 2);
        &activations[start..start + n * self.output_dim()]
    }

    /// Copies sample `s`'s activations out of a tile into the layout
    /// [`Mlp::forward`] fills (`activations_len` floats).
    pub fn tile_to_sample(&self, tile: &[f32], s: usize, sample: &mut [f32]) {
        let mut at = 0;
        for layer in 0..self.dims.len() - 1 {
            let (start, width) = (self.tile_layer_start(layer), self.dims[layer + 1]);
            sample[at..at + width].copy_from_slice(&tile[start + s * width..start + (s + 1) * width]);
            at += width;
        }
    }

    /// The inverse of [`Mlp::tile_to_sample`]: one sample's activations into row `s` of a tile.
    pub fn sample_to_tile(&self, sample: &[f32], s: usize, tile: &mut [f32]) {
        let mut at = 0;
        for layer in 0..self.dims.len() - 1 {
            let (start, width) = (self.tile_layer_start(layer), self.dims[layer + 1]);
            tile[start + s * width..start + (s + 1) * width].copy_from_slice(&sample[at..at + width]);
            at += width;
        }
    }

    /// [`Mlp::backward`] for the `n <= TILE` samples of a tile that
    /// [`Mlp::forward_tile`] filled, with the same bits as the samples one
    /// by one in order: `d_output` holds `n` rows of `output_dim`, and
    /// `d_input`, when asked, receives `n` rows of `input_dim`.
    pub fn backward_tile(
        &self,
        inputs: &[f32],
        activations: &[f32],
        d_output: &[f32],
        grad_weights: &mut [f32],
        d_input: Option<&mut [f32]>,
        n: usize,
    ) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: as in `forward_tile`.
            return unsafe { self.backward_tile_avx2(inputs, activations, d_output, grad_weights, d_input, n) };
        }
        self.backward_tile_portable(inputs, activations, d_output, grad_weights, d_input, n)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn backward_tile_avx2(
        &self,
        inputs: &[f32],
        activations: &[f32],
        d_output: &[f32],
        grad_weights: &mut [f32],
        d_input: Option<&mut [f32]>,
        n: usize,
    ) {
        self.backward_tile_portable(inputs, activations, d_output, grad_weights, d_input, n)
    }

    #[inline(always)]
    fn backward_tile_portable(
        &self,
        inputs: &[f32],
        activations: &[f32],
        d_output: &[f32],
        grad_weights: &mut [f32],
        mut d_input: Option<&mut [f32]>,
        n: usize,
    ) {
        assert!(n <= TILE, "a tile holds at most {TILE} samples, not {n}");
        let layers = self.dims.len() - 1;
        let mut d_current = [0f32; TILE * MAX_WIDTH];
        let mut d_next = [0f32; TILE * MAX_WIDTH];
        d_current[..n * self.output_dim()].copy_from_slice(&d_output[..n * self.output_dim()]);
        for layer in (0..layers).rev() {
            let (in_width, width) = (self.dims[layer], self.dims[layer + 1]);
            let x = if layer == 0 {
                &inputs[..n * in_width]
            } else {
                &activations[self.tile_layer_start(layer - 1)..][..n * in_width]
            };
            let grad = &mut grad_weights[self.offsets[layer]..self.offsets[layer + 1]];
            let d_in: Option<&mut [f32]> =
                if layer == 0 { d_input.as_deref_mut() } else { Some(&mut d_next[..n * in_width]) };
            dense_backward_tile(self.layer_weights(layer), in_width, width, x, &d_current[..n * width], grad, d_in, n);
            if layer > 0 {
                relu_backward_in_place(x, &mut d_next[..n * in_width]);
                d_current[..n * in_width].copy_from_slice(&d_next[..n * in_width]);
            }
        }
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

    /// A tile must give exactly the bits of its samples run one by one
    /// (the marcher and the trainer rely on it: a ray's colour and the
    /// step's gradient do not depend on how its samples were grouped), for
    /// every tile size, the field's shapes, and widths off the kernels'
    /// blocks. Hidden units that ReLU switches off are part of the check.
    #[test]
    fn a_tile_gives_the_bits_of_its_samples_one_by_one() {
        let shapes =
            [vec![32usize, 64, 16], vec![32usize, 64, 64, 3], vec![7usize, 21, 5], vec![3usize, 40, 17, 2], vec![5, 1]];
        for (case, dims) in shapes.iter().enumerate() {
            let mlp = Mlp::new(dims, 30 + case as u64).unwrap();
            let (n_in, n_out) = (mlp.input_dim(), mlp.output_dim());
            for n in 1..=TILE {
                let inputs = random(n * n_in, 40 + n as u64);
                let d_output = random(n * n_out, 50 + n as u64);
                let mut tile = vec![f32::NAN; mlp.tile_activations_len()];
                mlp.forward_tile(&inputs, &mut tile, n);
                let mut tile_grads = random(mlp.num_params(), 7);
                let mut tile_d_input = vec![f32::NAN; n * n_in];
                mlp.backward_tile(&inputs, &tile, &d_output, &mut tile_grads, Some(&mut tile_d_input), n);
                let mut grads = random(mlp.num_params(), 7);
                let mut off = 0;
                for s in 0..n {
                    let x = &inputs[s * n_in..(s + 1) * n_in];
                    let mut act = vec![0.0; mlp.activations_len()];
                    mlp.forward(x, &mut act);
                    off += act.iter().filter(|a| **a == 0.0).count();
                    let mut from_tile = vec![f32::NAN; mlp.activations_len()];
                    mlp.tile_to_sample(&tile, s, &mut from_tile);
                    assert_eq!(bits(&from_tile), bits(&act), "{dims:?} n {n} sample {s}: activations");
                    assert_eq!(bits(&mlp.tile_output(&tile, n)[s * n_out..(s + 1) * n_out]), bits(mlp.output(&act)));
                    let mut round_trip = vec![f32::NAN; mlp.tile_activations_len()];
                    mlp.sample_to_tile(&act, s, &mut round_trip);
                    let mut back = vec![0.0; mlp.activations_len()];
                    mlp.tile_to_sample(&round_trip, s, &mut back);
                    assert_eq!(bits(&back), bits(&act));
                    let mut d_input = vec![0.0; n_in];
                    mlp.backward(x, &act, &d_output[s * n_out..(s + 1) * n_out], &mut grads, Some(&mut d_input));
                    assert_eq!(
                        bits(&tile_d_input[s * n_in..(s + 1) * n_in]),
                        bits(&d_input),
                        "{dims:?} n {n} sample {s}: d input"
                    );
                }
                assert_eq!(bits(&tile_grads), bits(&grads), "{dims:?} n {n}: weight gradients");
                if dims.len() > 2 && n == TILE {
                    assert!(off > 0, "{dims:?}: no unit was off, so ReLU's backward went unchecked");
                }
            }
        }
    }

    fn bits(values: &[f32]) -> Vec<u32> {
        values.iter().map(|v| v.to_bits()).collect()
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
