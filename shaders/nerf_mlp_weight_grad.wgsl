// MLP weight gradients: one invocation per weight sums input x output
// delta over every sample of the batch (`x_s[i] * delta_s[o]`), reading the
// inputs from the forward's encoding and record and the deltas from the
// backward's rows. A plain reduction per weight: no atomics, and the same
// result on every run. CPU twin: src/nerf/mlp.rs `dense_backward`, summed
// over samples.

struct Params {
    n_samples: u32,
    enc_dim: u32,
    enc_stride: u32,
    density_offset: u32, // where the MLP weights start in `grads`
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
@group(0) @binding(4) var<storage, read_write> grads: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let w = id.x + id.y * groups.x * 64u;
    let n_d0 = params.enc_dim * HIDDEN;
    let n_d1 = HIDDEN * FEATURES;
    let n_c0 = 32u * HIDDEN;
    let n_c1 = HIDDEN * HIDDEN;
    let n_c2 = HIDDEN * 3u;
    let total = n_d0 + n_d1 + n_c0 + n_c1 + n_c2;
    if (w >= total) {
        return;
    }
    // Which layer, and its (input, output) pair.
    var local = w;
    var layer = 0u;
    var n_out = HIDDEN;
    if (local >= n_d0) { local -= n_d0; layer = 1u; n_out = FEATURES;
        if (local >= n_d1) { local -= n_d1; layer = 2u; n_out = HIDDEN;
            if (local >= n_c0) { local -= n_c0; layer = 3u; n_out = HIDDEN;
                if (local >= n_c1) { local -= n_c1; layer = 4u; n_out = 3u; }
            }
        }
    }
    let i = local / n_out;
    let o = local % n_out;
    let delta_at = array<u32, 5>(DEL_D0, DEL_D1, DEL_C0, DEL_C1, DEL_C2)[layer] + o;
    // Where this weight's input sits in a sample's record (layers 1-4);
    // the colour net's input is [SH (record 84..100), density out (68..84)].
    var x_at = array<u32, 5>(0u, REC_DH, REC_SH, REC_CH1, REC_CH2)[layer] + i;
    if (layer == 2u && i >= 16u) {
        x_at = REC_DOUT + i - 16u;
    }
    var acc = 0.0;
    if (layer == 0u) {
        for (var s = 0u; s < params.n_samples; s++) {
            let delta = deltas[s * DELTA_LEN + delta_at];
            if (delta != 0.0) {
                acc += enc[s * params.enc_stride + i] * delta;
            }
        }
    } else {
        for (var s = 0u; s < params.n_samples; s++) {
            let delta = deltas[s * DELTA_LEN + delta_at];
            if (delta != 0.0) {
                acc += record[s * RECORD_LEN + x_at] * delta;
            }
        }
    }
    grads[params.density_offset + w] = acc;
}
