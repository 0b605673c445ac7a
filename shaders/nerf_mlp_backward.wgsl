// The field's two MLPs, backward, one invocation per sample and a
// workgroup of 64 samples: from d loss / d sigma and d loss / d rgb (and
// the forward's record) to each layer's output delta (what the weight
// gradients need) and d loss / d encoding (what the hash backward needs),
// in one delta row per sample.
//
// Fused in workgroup memory (the tile and the live check are in
// nerf_mlp_tiles.wgsl, prepended) as the forward: each layer's weights are
// staged 32 input rows at a time by the whole group and read from there by
// every sample; a row's delta is the dot product of that row with the
// layer's output delta, so a tile of rows serves the transposed product
// too. A group whose samples all have zero output gradient (unused slots)
// writes its zero deltas and skips the network.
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

// into[i - row0] = sum over o < n_out of w[first + i * n_out + o] * d[o],
// for rows row0 <= i < row1, summed in output order (as the CPU twin).
// Called by the whole group.
fn dense_transposed(first: u32, row0: u32, row1: u32, n_out: u32, d: ptr<function, array<f32, 64>>, into: ptr<function, array<f32, 64>>, lid: u32, live: bool) {
    for (var r0 = row0; r0 < row1; r0 += TILE_ROWS) {
        let count = min(TILE_ROWS, row1 - r0) * n_out;
        stage_tile(first + r0 * n_out, count, lid);
        if (live) {
            let rows = count / n_out;
            for (var i = 0u; i < rows; i++) {
                var acc = 0.0;
                for (var o = 0u; o < n_out; o++) {
                    acc += tile[i * n_out + o] * (*d)[o];
                }
                (*into)[r0 - row0 + i] = acc;
            }
        }
    }
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(local_invocation_index) lid: u32, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    if ((wid.x + wid.y * groups.x) * 64u >= params.n_samples) {
        return;
    }
    let s = id.x + id.y * groups.x * 64u;
    let rec = s * RECORD_LEN;
    let del = s * DELTA_LEN;
    var g = vec4<f32>(0.0);
    if (s < params.n_samples) {
        g = d_out[s];
    }
    let live = any(g != vec4<f32>(0.0));
    if (s < params.n_samples && !live) {
        // Unused or past-termination slots: every delta is zero.
        for (var i = 0u; i < DELTA_LEN; i++) {
            deltas[del + i] = 0.0;
        }
    }
    if (!group_has_live(live, lid)) {
        return;
    }
    let c0 = params.colour_offset;
    let c1 = c0 + 32u * HIDDEN;
    let c2 = c1 + HIDDEN * HIDDEN;
    let d0 = params.density_offset;
    let d1 = d0 + params.enc_dim * HIDDEN;
    // sigmoid
    var d_raw: array<f32, 64>;
    if (live) {
        for (var c = 0u; c < 3u; c++) {
            let y = record[rec + 1u + c];
            d_raw[c] = g[1u + c] * (y * (1.0 - y));
            deltas[del + DEL_C2 + c] = d_raw[c];
        }
    }
    // colour layer 2 -> hidden 2
    var a: array<f32, 64>;
    dense_transposed(c2, 0u, HIDDEN, 3u, &d_raw, &a, lid, live);
    if (live) {
        for (var i = 0u; i < HIDDEN; i++) {
            if (record[rec + REC_CH2 + i] <= 0.0) { a[i] = 0.0; }
            deltas[del + DEL_C1 + i] = a[i];
        }
    }
    // colour layer 1 -> hidden 1
    var b: array<f32, 64>;
    dense_transposed(c1, 0u, HIDDEN, HIDDEN, &a, &b, lid, live);
    if (live) {
        for (var i = 0u; i < HIDDEN; i++) {
            if (record[rec + REC_CH1 + i] <= 0.0) { b[i] = 0.0; }
            deltas[del + DEL_C0 + i] = b[i];
        }
    }
    // colour layer 0 -> density features (rows 16..32; the SH inputs have no parameters)
    var f: array<f32, 64>;
    dense_transposed(c0, 16u, 32u, HIDDEN, &b, &f, lid, live);
    if (live) {
        let log_density = record[rec + REC_DOUT];
        f[0] += g.x * exp(clamp(log_density, -15.0, 15.0));
        for (var j = 0u; j < FEATURES; j++) {
            deltas[del + DEL_D1 + j] = f[j];
        }
    }
    // density layer 1 -> density hidden
    dense_transposed(d1, 0u, HIDDEN, FEATURES, &f, &a, lid, live);
    if (live) {
        for (var i = 0u; i < HIDDEN; i++) {
            if (record[rec + REC_DH + i] <= 0.0) { a[i] = 0.0; }
            deltas[del + DEL_D0 + i] = a[i];
        }
    }
    // density layer 0 -> encoding
    dense_transposed(d0, 0u, params.enc_dim, HIDDEN, &a, &b, lid, live);
    if (live) {
        for (var i = 0u; i < params.enc_dim; i++) {
            deltas[del + i] = b[i];
        }
    }
}
