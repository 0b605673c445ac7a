// The field's two MLPs, backward, one invocation per sample: from d loss /
// d sigma and d loss / d rgb (and the forward's record) to each layer's
// output delta (what the weight gradients need) and d loss / d encoding
// (what the hash backward needs), in one delta row per sample.
// CPU twin: src/nerf/field.rs `Field::backward` (and mlp.rs).

struct Params {
    n_samples: u32,
    enc_dim: u32,
    density_offset: u32,
    colour_offset: u32,
}

const HIDDEN: u32 = 64u;
const FEATURES: u32 = 16u;
const REC_DH: u32 = 4u;
const REC_DOUT: u32 = 68u;
const REC_CH1: u32 = 100u;
const REC_CH2: u32 = 164u;
const RECORD_LEN: u32 = 228u;
// delta layout: d encoding, density hidden, density out, colour hidden 1, 2, colour out
const DEL_D0: u32 = 64u;
const DEL_D1: u32 = 128u;
const DEL_C0: u32 = 144u;
const DEL_C1: u32 = 208u;
const DEL_C2: u32 = 272u;
const DELTA_LEN: u32 = 276u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(2) var<storage, read> record: array<f32>;
@group(0) @binding(3) var<storage, read> d_out: array<vec4<f32>>; // d sigma, d rgb
@group(0) @binding(4) var<storage, read_write> deltas: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let s = id.x + id.y * groups.x * 64u;
    if (s >= params.n_samples) {
        return;
    }
    let rec = s * RECORD_LEN;
    let del = s * DELTA_LEN;
    let g = d_out[s];
    if (all(g == vec4<f32>(0.0))) {
        // Unused or past-termination slots: every delta is zero.
        for (var i = 0u; i < DELTA_LEN; i++) {
            deltas[del + i] = 0.0;
        }
        return;
    }
    let c0 = params.colour_offset;
    let c1 = c0 + 32u * HIDDEN;
    let c2 = c1 + HIDDEN * HIDDEN;
    let d0 = params.density_offset;
    let d1 = d0 + params.enc_dim * HIDDEN;
    // sigmoid
    var d_raw: vec3<f32>;
    for (var c = 0u; c < 3u; c++) {
        let y = record[rec + 1u + c];
        d_raw[c] = g[1u + c] * (y * (1.0 - y));
        deltas[del + DEL_C2 + c] = d_raw[c];
    }
    // colour layer 2 -> hidden 2
    var a: array<f32, 64>;
    for (var i = 0u; i < HIDDEN; i++) {
        var acc = 0.0;
        for (var o = 0u; o < 3u; o++) {
            acc += weights[c2 + i * 3u + o] * d_raw[o];
        }
        if (record[rec + REC_CH2 + i] <= 0.0) { acc = 0.0; }
        a[i] = acc;
        deltas[del + DEL_C1 + i] = acc;
    }
    // colour layer 1 -> hidden 1
    var b: array<f32, 64>;
    for (var i = 0u; i < HIDDEN; i++) {
        var acc = 0.0;
        for (var o = 0u; o < HIDDEN; o++) {
            acc += weights[c1 + i * HIDDEN + o] * a[o];
        }
        if (record[rec + REC_CH1 + i] <= 0.0) { acc = 0.0; }
        b[i] = acc;
        deltas[del + DEL_C0 + i] = acc;
    }
    // colour layer 0 -> density features (the SH inputs have no parameters)
    var f: array<f32, 16>;
    for (var j = 0u; j < FEATURES; j++) {
        var acc = 0.0;
        for (var o = 0u; o < HIDDEN; o++) {
            acc += weights[c0 + (16u + j) * HIDDEN + o] * b[o];
        }
        f[j] = acc;
    }
    let log_density = record[rec + REC_DOUT];
    f[0] += g.x * exp(clamp(log_density, -15.0, 15.0));
    for (var j = 0u; j < FEATURES; j++) {
        deltas[del + DEL_D1 + j] = f[j];
    }
    // density layer 1 -> density hidden
    for (var i = 0u; i < HIDDEN; i++) {
        var acc = 0.0;
        for (var o = 0u; o < FEATURES; o++) {
            acc += weights[d1 + i * FEATURES + o] * f[o];
        }
        if (record[rec + REC_DH + i] <= 0.0) { acc = 0.0; }
        a[i] = acc;
        deltas[del + DEL_D0 + i] = acc;
    }
    // density layer 0 -> encoding
    for (var i = 0u; i < params.enc_dim; i++) {
        var acc = 0.0;
        for (var o = 0u; o < HIDDEN; o++) {
            acc += weights[d0 + i * HIDDEN + o] * a[o];
        }
        deltas[del + i] = acc;
    }
}
