// The field's two MLPs, forward, one invocation per sample: hash encoding
// -> density MLP (E x 64 ReLU, 64 x 16; output 0 is log-density through
// truncated exp) -> colour MLP on [SH degree 4 of the view direction, the
// 16 density features] (32 x 64 ReLU, 64 x 64 ReLU, 64 x 3, sigmoid). No
// biases; weights `[input][output]`. The record keeps what backward needs.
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

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let s = id.x + id.y * groups.x * 64u;
    if (s >= params.n_samples) {
        return;
    }
    let dir_row = dirs[(s / params.dir_divisor) * params.dir_stride + params.dir_row];
    if (params.dir_divisor > 1u && f32(s % params.dir_divisor) >= dir_row.w) {
        return; // past the ray's sample count (the sampler wrote it into w)
    }
    let base = s * RECORD_LEN;
    var x: array<f32, 64>;
    for (var i = 0u; i < params.enc_dim; i++) {
        x[i] = enc[s * params.enc_stride + i];
    }
    // density hidden
    var h: array<f32, 64>;
    let d0 = params.density_offset;
    for (var o = 0u; o < HIDDEN; o++) {
        var acc = 0.0;
        for (var i = 0u; i < params.enc_dim; i++) {
            acc += weights[d0 + i * HIDDEN + o] * x[i];
        }
        h[o] = max(acc, 0.0);
        record[base + REC_DH + o] = h[o];
    }
    // density out (16 features)
    let d1 = d0 + params.enc_dim * HIDDEN;
    var cin: array<f32, 32>;
    for (var o = 0u; o < FEATURES; o++) {
        var acc = 0.0;
        for (var i = 0u; i < HIDDEN; i++) {
            acc += weights[d1 + i * FEATURES + o] * h[i];
        }
        cin[16u + o] = acc;
        record[base + REC_DOUT + o] = acc;
    }
    let sigma = exp(clamp(cin[16], -15.0, 15.0));
    let dir = dir_row.xyz;
    let sh = sh4(dir);
    for (var i = 0u; i < 16u; i++) {
        cin[i] = sh[i];
        record[base + REC_SH + i] = sh[i];
    }
    // colour hidden 1
    let c0 = params.colour_offset;
    for (var o = 0u; o < HIDDEN; o++) {
        var acc = 0.0;
        for (var i = 0u; i < 32u; i++) {
            acc += weights[c0 + i * HIDDEN + o] * cin[i];
        }
        h[o] = max(acc, 0.0);
        record[base + REC_CH1 + o] = h[o];
    }
    // colour hidden 2 (x reused as scratch)
    let c1 = c0 + 32u * HIDDEN;
    for (var o = 0u; o < HIDDEN; o++) {
        var acc = 0.0;
        for (var i = 0u; i < HIDDEN; i++) {
            acc += weights[c1 + i * HIDDEN + o] * h[i];
        }
        x[o] = max(acc, 0.0);
        record[base + REC_CH2 + o] = x[o];
    }
    let c2 = c1 + HIDDEN * HIDDEN;
    var rgb: vec3<f32>;
    for (var o = 0u; o < 3u; o++) {
        var acc = 0.0;
        for (var i = 0u; i < HIDDEN; i++) {
            acc += weights[c2 + i * 3u + o] * x[i];
        }
        rgb[o] = 1.0 / (1.0 + exp(-acc));
    }
    record[base] = sigma;
    record[base + 1u] = rgb.x;
    record[base + 2u] = rgb.y;
    record[base + 3u] = rgb.z;
}
