// SIFT detection on one DoG layer: each invocation tests one pixel against
// its 26 neighbours in the layers below, here and above, refines an
// extremum to sub-pixel (Brown & Lowe's quadratic fit, VLFeat's stepping
// rules), applies the contrast and edge tests and appends the survivor to
// `found` through an atomic counter (the host sorts by `pixel` afterwards,
// so the order is the CPU's). CPU twin: src/features/sift.rs `find_extrema`,
// `refine` and `solve3`, which do the same arithmetic in the same order.

struct Params {
    width: u32,
    height: u32,
    row_stride: u32,   // invocations per row of the dispatch grid
    capacity: u32,     // entries `found` can hold
    scales: u32,       // scales per octave (s)
    layer: u32,        // this DoG layer, 1..=s
    prefilter: f32,    // |D| must exceed this before the neighbour test
    contrast_threshold: f32,
    edge_threshold: f32,
    sigma: f32,        // base blur of the octave
    _pad0: u32,
    _pad1: u32,
}

struct Found {
    x: f32,
    y: f32,
    sigma: f32,
    response: f32,
    pixel: u32, // row * width + column where the extremum was found
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> below: array<f32>;
@group(0) @binding(2) var<storage, read> here: array<f32>;
@group(0) @binding(3) var<storage, read> above: array<f32>;
@group(0) @binding(4) var<storage, read_write> found: array<Found>;
@group(0) @binding(5) var<storage, read_write> counter: atomic<u32>;

const BORDER: u32 = 1u;
const MAX_REFINE_STEPS: u32 = 5u;
const REFINE_STEP_OFFSET: f32 = 0.6;
const REFINE_MAX_OFFSET: f32 = 1.5;

fn p(x: u32, y: u32) -> f32 { return below[y * params.width + x]; }
fn c(x: u32, y: u32) -> f32 { return here[y * params.width + x]; }
fn n(x: u32, y: u32) -> f32 { return above[y * params.width + x]; }

fn step_to(value: u32, delta: f32, size: u32) -> u32 {
    if (delta > REFINE_STEP_OFFSET && value + 2u < size) {
        return value + 1u;
    } else if (delta < -REFINE_STEP_OFFSET && value > 1u) {
        return value - 1u;
    }
    return value;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let index = id.x + id.y * params.row_stride;
    let w = params.width;
    let h = params.height;
    if (index >= w * h) {
        return;
    }
    let row = index / w;
    let col = index % w;
    if (row < BORDER || col < BORDER || row >= h - BORDER || col >= w - BORDER) {
        return;
    }
    let v = c(col, row);
    if (abs(v) <= params.prefilter) {
        return;
    }
    let is_max = v > 0.0;
    for (var dy = 0u; dy < 3u; dy = dy + 1u) {
        for (var dx = 0u; dx < 3u; dx = dx + 1u) {
            let x = col + dx - 1u;
            let y = row + dy - 1u;
            let a = p(x, y);
            let b = n(x, y);
            if ((is_max && (a >= v || b >= v)) || (!is_max && (a <= v || b <= v))) {
                return;
            }
            if (dx != 1u || dy != 1u) {
                let m = c(x, y);
                if ((is_max && m >= v) || (!is_max && m <= v)) {
                    return;
                }
            }
        }
    }

    // Refinement.
    var x = col;
    var y = row;
    var offset = vec3<f32>(0.0);
    var gradient = vec3<f32>(0.0);
    var dxx = 0.0;
    var dyy = 0.0;
    var dxy = 0.0;
    for (var i = 0u; i < MAX_REFINE_STEPS; i = i + 1u) {
        let cv = c(x, y);
        gradient = vec3<f32>(
            (c(x + 1u, y) - c(x - 1u, y)) * 0.5,
            (c(x, y + 1u) - c(x, y - 1u)) * 0.5,
            (n(x, y) - p(x, y)) * 0.5,
        );
        dxx = c(x + 1u, y) + c(x - 1u, y) - 2.0 * cv;
        dyy = c(x, y + 1u) + c(x, y - 1u) - 2.0 * cv;
        let dss = n(x, y) + p(x, y) - 2.0 * cv;
        dxy = (c(x + 1u, y + 1u) - c(x - 1u, y + 1u) - c(x + 1u, y - 1u) + c(x - 1u, y - 1u)) * 0.25;
        let dxs = (n(x + 1u, y) - n(x - 1u, y) - p(x + 1u, y) + p(x - 1u, y)) * 0.25;
        let dys = (n(x, y + 1u) - n(x, y - 1u) - p(x, y + 1u) + p(x, y - 1u)) * 0.25;

        // solve3: Gaussian elimination with partial pivoting.
        var a = array<array<f32, 3>, 3>(
            array<f32, 3>(dxx, dxy, dxs),
            array<f32, 3>(dxy, dyy, dys),
            array<f32, 3>(dxs, dys, dss),
        );
        var b = array<f32, 3>(gradient.x, gradient.y, gradient.z);
        for (var k = 0u; k < 3u; k = k + 1u) {
            var pivot = k;
            for (var r = k + 1u; r < 3u; r = r + 1u) {
                if (abs(a[r][k]) > abs(a[pivot][k])) {
                    pivot = r;
                }
            }
            if (a[pivot][k] == 0.0) {
                return;
            }
            let row_k = a[k];
            a[k] = a[pivot];
            a[pivot] = row_k;
            let b_k = b[k];
            b[k] = b[pivot];
            b[pivot] = b_k;
            for (var r = k + 1u; r < 3u; r = r + 1u) {
                let f = a[r][k] / a[k][k];
                for (var j = k; j < 3u; j = j + 1u) {
                    a[r][j] = a[r][j] - f * a[k][j];
                }
                b[r] = b[r] - f * b[k];
            }
        }
        var solved = array<f32, 3>(0.0, 0.0, 0.0);
        for (var kk = 0; kk < 3; kk = kk + 1) {
            let k = u32(2 - kk);
            var sum = b[k];
            for (var j = k + 1u; j < 3u; j = j + 1u) {
                sum = sum - a[k][j] * solved[j];
            }
            solved[k] = sum / a[k][k];
        }
        offset = vec3<f32>(-solved[0], -solved[1], -solved[2]);
        // Not finite (NaN fails every comparison; infinities exceed any bound).
        if (!(abs(offset.x) <= 3.0e38 && abs(offset.y) <= 3.0e38 && abs(offset.z) <= 3.0e38)) {
            return;
        }
        let new_x = step_to(x, offset.x, w);
        let new_y = step_to(y, offset.y, h);
        if (new_x == x && new_y == y) {
            break;
        }
        x = new_x;
        y = new_y;
    }
    if (abs(offset.x) >= REFINE_MAX_OFFSET || abs(offset.y) >= REFINE_MAX_OFFSET || abs(offset.z) >= REFINE_MAX_OFFSET) {
        return;
    }
    let contrast = c(x, y) + 0.5 * (gradient.x * offset.x + gradient.y * offset.y + gradient.z * offset.z);
    if (abs(contrast) * f32(params.scales) < params.contrast_threshold) {
        return;
    }
    let trace = dxx + dyy;
    let det = dxx * dyy - dxy * dxy;
    let r = params.edge_threshold;
    if (det <= 0.0 || trace * trace * r >= (r + 1.0) * (r + 1.0) * det) {
        return;
    }
    let x_octave = f32(x) + offset.x;
    let y_octave = f32(y) + offset.y;
    let layer_refined = f32(params.layer) + offset.z;
    if (x_octave < 0.0 || y_octave < 0.0 || x_octave > f32(w - 1u) || y_octave > f32(h - 1u) || layer_refined < 0.0 || layer_refined > f32(params.scales + 1u)) {
        return;
    }
    let slot = atomicAdd(&counter, 1u);
    if (slot < params.capacity) {
        found[slot] = Found(x_octave, y_octave, params.sigma * exp2(layer_refined / f32(params.scales)), abs(contrast), index);
    }
}
