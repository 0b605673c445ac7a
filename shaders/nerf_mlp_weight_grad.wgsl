// MLP weight gradients, split over chunks of samples: invocation
// (chunk, output, block of 8 inputs) of a layer sums input x output delta
// (`x_s[i] * delta_s[o]`) over the chunk's samples into its row of
// `partials`; nerf_mlp_weight_reduce then adds the chunks' rows in chunk
// order. Inputs come from the forward's encoding and record, deltas from
// the backward's rows. Chunks give a GPU thousands of invocations where one
// sum over the whole batch per weight gave it about a thousand; plain
// reductions, no atomics, and the same result on every run.
// CPU twin: src/nerf/mlp.rs `dense_backward`, summed over samples.

struct Params {
    n_samples: u32,
    enc_dim: u32,
    enc_stride: u32,
    chunk_len: u32,     // samples per chunk
    per_chunk: u32,     // invocations per chunk (every layer's outputs x input blocks)
    n_weights: u32,     // floats per row of `partials`
}

const HIDDEN: u32 = 64u;
const FEATURES: u32 = 16u;
const REC_DH: u32 = 4u;
const REC_DOUT: u32 = 68u;
const REC_SH: u32 = 84u;
const REC_CH1: u32 = 100u;
const REC_CH2: u32 = 164u;
const RECORD_LEN: u32 = 228u;
const DEL_D0: u32 = 64u;
const DEL_D1: u32 = 128u;
const DEL_C0: u32 = 144u;
const DEL_C1: u32 = 208u;
const DEL_C2: u32 = 272u;
const DELTA_LEN: u32 = 276u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> enc: array<f32>;
@group(0) @binding(2) var<storage, read> record: array<f32>;
@group(0) @binding(3) var<storage, read> deltas: array<f32>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;

const BLOCK: u32 = 8u; // inputs per invocation: one delta load serves 8 weights

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let flat = id.x + id.y * groups.x * 64u;
    let chunk = flat / params.per_chunk;
    let t = flat % params.per_chunk;
    let s0 = chunk * params.chunk_len;
    if (s0 >= params.n_samples) {
        return;
    }
    let s1 = min(s0 + params.chunk_len, params.n_samples);
    // Per layer: inputs, outputs, first weight, invocations (outputs x input blocks).
    let n_in = array<u32, 5>(params.enc_dim, HIDDEN, 32u, HIDDEN, HIDDEN);
    let n_out = array<u32, 5>(HIDDEN, FEATURES, HIDDEN, HIDDEN, 3u);
    var local = t;
    var layer = 0u;
    var first = 0u;
    for (; layer < 5u; layer++) {
        let threads = n_out[layer] * ((n_in[layer] + BLOCK - 1u) / BLOCK);
        if (local < threads) {
            break;
        }
        local -= threads;
        first += n_in[layer] * n_out[layer];
    }
    if (layer >= 5u) {
        return;
    }
    let outs = n_out[layer];
    let ins = n_in[layer];
    let o = local % outs;
    let i0 = (local / outs) * BLOCK;
    let delta_at = array<u32, 5>(DEL_D0, DEL_D1, DEL_C0, DEL_C1, DEL_C2)[layer] + o;
    // Where input i0 sits in a sample's record (layers 1-4); the colour
    // net's input is [SH (record 84..100), density out (68..84)], and a
    // block of 8 never straddles the two.
    var x_at = array<u32, 5>(0u, REC_DH, REC_SH, REC_CH1, REC_CH2)[layer] + i0;
    if (layer == 2u && i0 >= 16u) {
        x_at = REC_DOUT + i0 - 16u;
    }
    var acc = array<f32, 8>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let valid = min(BLOCK, ins - i0);
    for (var s = s0; s < s1; s++) {
        let delta = deltas[s * DELTA_LEN + delta_at];
        if (delta == 0.0) {
            continue;
        }
        var base: u32;
        if (layer == 0u) { base = s * params.enc_stride + i0; } else { base = s * RECORD_LEN + x_at; }
        for (var j = 0u; j < BLOCK; j++) {
            if (j < valid) {
                var x: f32;
                if (layer == 0u) { x = enc[base + j]; } else { x = record[base + j]; }
                acc[j] += x * delta;
            }
        }
    }
    for (var j = 0u; j < valid; j++) {
        partials[chunk * params.n_weights + first + (i0 + j) * outs + o] = acc[j];
    }
}
