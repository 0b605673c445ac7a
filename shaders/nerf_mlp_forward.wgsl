// The field's two MLPs, forward, one invocation per sample and a
// workgroup of 64 samples: hash encoding -> density MLP (E x 64 ReLU,
// 64 x 16; output 0 is log-density through truncated exp) -> colour MLP on
// [SH degree 4 of the view direction, the 16 density features] (32 x 64
// ReLU, 64 x 64 ReLU, 64 x 3, sigmoid). No biases; weights
// `[input][output]`. The record keeps what backward needs.
//
// Fused in workgroup memory (the tile and the live check are in
// nerf_mlp_tiles.wgsl, prepended): each layer's weights are staged 32 input rows
// at a time (at most 32 x 64 floats, 8 KiB, under the downlevel 16352
// bytes) by the whole group, and every sample of the group reads them from
// there (the same address for all: a broadcast), while its activations stay
// in private arrays. A group with no live sample (slots past every ray's
// sample count) skips the network after one uniform check. With
// `density_only` it stops after the density net and writes sigma alone.
// CPU twin: src/nerf/field.rs `Field::forward` (and mlp.rs, encoding.rs).

struct Params {
    n_samples: u32,
    enc_dim: u32,
    enc_stride: u32,
    density_offset: u32,
    colour_offset: u32,
    dir_divisor: u32, // sample s looks along dirs[(s / dir_divisor) * dir_stride + dir_row]
    dir_stride: u32,
    dir_row: u32,
    density_only: u32, // 1: the density net only, writing sigma (what the ray termination pass needs)
}

const HIDDEN: u32 = 64u;
const FEATURES: u32 = 16u;
// record layout: sigma, rgb, density hidden, density out, SH, colour hidden 1, 2
const REC_DH: u32 = 4u;
const REC_DOUT: u32 = 68u;
const REC_SH: u32 = 84u;
const REC_CH1: u32 = 100u;
const REC_CH2: u32 = 164u;
const RECORD_LEN: u32 = 228u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(2) var<storage, read> enc: array<f32>;
@group(0) @binding(3) var<storage, read> dirs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> record: array<f32>;

fn sh4(d: vec3<f32>) -> array<f32, 16> {
    let x = d.x; let y = d.y; let z = d.z;
    let xx = x * x; let yy = y * y; let zz = z * z;
    let xy = x * y; let yz = y * z; let xz = x * z;
    return array<f32, 16>(
        0.2820948,
        -0.4886025 * y,
        0.4886025 * z,
        -0.4886025 * x,
        1.0925484 * xy,
        -1.0925484 * yz,
        0.31539157 * (3.0 * zz - 1.0),
        -1.0925484 * xz,
        0.5462742 * (xx - yy),
        -0.5900436 * y * (3.0 * xx - yy),
        2.8906114 * xy * z,
        -0.4570458 * y * (5.0 * zz - 1.0),
        0.3731763 * z * (5.0 * zz - 3.0),
        -0.4570458 * x * (5.0 * zz - 1.0),
        1.4453057 * z * (xx - yy),
        -0.5900436 * x * (xx - 3.0 * yy),
    );
}

// out[o] = sum over i < n_in of w[first + i * n_out + o] * x[i], o < n_out,
// summed in input order (as the CPU twin). Called by the whole group.
fn dense(first: u32, n_in: u32, n_out: u32, x: ptr<function, array<f32, 64>>, out: ptr<function, array<f32, 64>>, lid: u32, live: bool) {
    for (var o = 0u; o < n_out; o++) {
        (*out)[o] = 0.0;
    }
    for (var r0 = 0u; r0 < n_in; r0 += TILE_ROWS) {
        let count = min(TILE_ROWS, n_in - r0) * n_out;
        stage_tile(first + r0 * n_out, count, lid);
        if (live) {
            let rows = count / n_out;
            for (var i = 0u; i < rows; i++) {
                let xi = (*x)[r0 + i];
                if (xi != 0.0) { // ReLU zeros add nothing
                    for (var o = 0u; o < n_out; o++) {
                        (*out)[o] += tile[i * n_out + o] * xi;
                    }
                }
            }
        }
    }
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    // Whole groups past the end leave together (uniform: group id and params).
    if ((wid.x + wid.y * groups.x) * 64u >= params.n_samples) {
        return;
    }
    let s = id.x + id.y * groups.x * 64u;
    var live = s < params.n_samples;
    var dir_row = vec4<f32>(0.0);
    if (live) {
        dir_row = dirs[(s / params.dir_divisor) * params.dir_stride + params.dir_row];
        // past the ray's sample count (the sampler wrote it into w)
        live = !(params.dir_divisor > 1u && f32(s % params.dir_divisor) >= dir_row.w);
        // a padded slot of a compacted batch (nerf_batch_tail: dt -1)
        live = live && dir_row.w >= 0.0;
    }
    if (!group_has_live(live, lid)) {
        return;
    }
    let base = s * RECORD_LEN;
    var x: array<f32, 64>;
    var h: array<f32, 64>;
    if (live) {
        for (var i = 0u; i < params.enc_dim; i++) {
            x[i] = enc[s * params.enc_stride + i];
        }
    }
    // density hidden
    let d0 = params.density_offset;
    dense(d0, params.enc_dim, HIDDEN, &x, &h, lid, live);
    for (var o = 0u; o < HIDDEN; o++) {
        h[o] = max(h[o], 0.0);
    }
    // density out (16 features)
    let d1 = d0 + params.enc_dim * HIDDEN;
    var dout: array<f32, 64>;
    dense(d1, HIDDEN, FEATURES, &h, &dout, lid, live);
    if (params.density_only == 1u) {
        // The same sigma as the full pass below writes (uniform: the whole group returns).
        if (live) {
            record[base] = exp(clamp(dout[0], -15.0, 15.0));
        }
        return;
    }
    // colour input: SH of the direction, then the 16 density features
    let sh = sh4(dir_row.xyz);
    var cin: array<f32, 64>;
    for (var i = 0u; i < 16u; i++) {
        cin[i] = sh[i];
        cin[16u + i] = dout[i];
    }
    if (live) {
        for (var o = 0u; o < HIDDEN; o++) {
            record[base + REC_DH + o] = h[o];
        }
        for (var i = 0u; i < 16u; i++) {
            record[base + REC_DOUT + i] = dout[i];
            record[base + REC_SH + i] = sh[i];
        }
    }
    // colour hidden 1
    let c0 = params.colour_offset;
    dense(c0, 32u, HIDDEN, &cin, &h, lid, live);
    for (var o = 0u; o < HIDDEN; o++) {
        h[o] = max(h[o], 0.0);
    }
    // colour hidden 2 (x reused)
    let c1 = c0 + 32u * HIDDEN;
    dense(c1, HIDDEN, HIDDEN, &h, &x, lid, live);
    for (var o = 0u; o < HIDDEN; o++) {
        x[o] = max(x[o], 0.0);
    }
    // colour out (dout reused)
    let c2 = c1 + HIDDEN * HIDDEN;
    dense(c2, HIDDEN, 3u, &x, &dout, lid, live);
    if (live) {
        for (var o = 0u; o < HIDDEN; o++) {
            record[base + REC_CH1 + o] = h[o];
            record[base + REC_CH2 + o] = x[o];
        }
        record[base] = exp(clamp(cin[16], -15.0, 15.0));
        for (var o = 0u; o < 3u; o++) {
            record[base + 1u + o] = 1.0 / (1.0 + exp(-dout[o]));
        }
    }
}
