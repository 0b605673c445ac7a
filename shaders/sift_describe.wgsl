// SIFT orientation assignment and 128-D descriptors, one invocation per
// keypoint (`orientations`) and per keypoint and orientation slot
// (`descriptors`), on the Gaussian level the keypoint was found on.
// CPU twins: src/features/sift.rs `dominant_orientations`, `describe` and
// `normalise_root_sift`, which do the same arithmetic in the same order.

struct Params {
    width: u32,
    height: u32,
    count: u32,            // keypoints in `keypoints`
    max_orientations: u32, // slots per keypoint, at most MAX_SLOTS
    row_stride: u32,       // invocations per row of the dispatch grid
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> gaussian: array<f32>;
// x, y (octave pixels, pixel centres at integers), sigma (octave pixels), response
@group(0) @binding(2) var<storage, read> keypoints: array<vec4<f32>>;
// Per keypoint: the number of orientations, then MAX_SLOTS angles.
@group(0) @binding(3) var<storage, read_write> orientations: array<f32>;
// Per keypoint and slot: 128 bytes packed little-endian into 32 words.
@group(0) @binding(4) var<storage, read_write> descriptors: array<u32>;

const TAU: f32 = 6.283185307179586;
const SQRT_2: f32 = 1.4142135623730951;
const MAX_SLOTS: u32 = 8u;
const ORIENTATION_STRIDE: u32 = 9u; // 1 + MAX_SLOTS
const BINS: u32 = 36u;
const ORIENTATION_SIGMA_FACTOR: f32 = 1.5;
const ORIENTATION_PEAK_RATIO: f32 = 0.8;
const D: i32 = 4;
const N: u32 = 8u;
const CELL_FACTOR: f32 = 3.0;
const CLIP: f32 = 0.2;
const QUANT_SCALE: f32 = 512.0;

fn g(x: i32, y: i32) -> f32 { return gaussian[u32(y) * params.width + u32(x)]; }

fn round_half_up(v: f32) -> f32 { return floor(v + 0.5); }

// atan2 from the same polynomial as the CPU twin (sift.rs `fast_atan2`).
fn fast_atan2(y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    if (ax == 0.0 && ay == 0.0) {
        return 0.0;
    }
    let swap = ay > ax;
    let t = select(ay / ax, ax / ay, swap);
    let t2 = t * t;
    var a = t * (0.99997726 + t2 * (-0.33262347 + t2 * (0.19354346 + t2 * (-0.11643287 + t2 * (0.05265332 + t2 * -0.01172120)))));
    if (swap) { a = 1.5707963267948966 - a; }
    if (x < 0.0) { a = 3.141592653589793 - a; }
    if (y < 0.0) { a = -a; }
    return a;
}

fn wrap_once(v: f32, period: f32) -> f32 {
    if (v < 0.0) { return v + period; }
    if (v >= period) { return v - period; }
    return v;
}

// Window bounds of interior pixels around the keypoint's nearest pixel.
fn window(k: vec4<f32>, radius: i32) -> vec4<i32> {
    let cx = i32(round_half_up(k.x));
    let cy = i32(round_half_up(k.y));
    return vec4<i32>(max(cx - radius, 1), min(cx + radius, i32(params.width) - 2), max(cy - radius, 1), min(cy + radius, i32(params.height) - 2));
}

@compute @workgroup_size(64)
fn assign_orientations(@builtin(global_invocation_id) id: vec3<u32>) {
    let i = id.x + id.y * params.row_stride;
    if (i >= params.count) {
        return;
    }
    let k = keypoints[i];
    let sigma = ORIENTATION_SIGMA_FACTOR * k.z;
    let radius = i32(round_half_up(3.0 * sigma));
    let weight_scale = -1.0 / (2.0 * sigma * sigma);
    var hist: array<f32, 36>;
    for (var b = 0u; b < BINS; b = b + 1u) { hist[b] = 0.0; }
    let win = window(k, radius);
    for (var y = win.z; y <= win.w; y = y + 1) {
        for (var x = win.x; x <= win.y; x = x + 1) {
            let gx = g(x + 1, y) - g(x - 1, y);
            let gy = g(x, y + 1) - g(x, y - 1);
            let magnitude = sqrt(gx * gx + gy * gy);
            let angle = fast_atan2(gy, gx);
            let ox = f32(x) - k.x;
            let oy = f32(y) - k.y;
            // Column factor times row factor, as the CPU twin weights.
            let vote = magnitude * (exp(ox * ox * weight_scale) * exp(oy * oy * weight_scale));
            // Split between the two nearest bin centres (bin b at b * 2 pi / BINS).
            let position = angle / TAU * f32(BINS);
            let below_f = floor(position);
            let above_share = position - below_f;
            var below = i32(below_f) % i32(BINS);
            if (below < 0) { below = below + i32(BINS); }
            let above = (u32(below) + 1u) % BINS;
            hist[below] = hist[below] + (1.0 - above_share) * vote;
            hist[above] = hist[above] + above_share * vote;
        }
    }
    var raw = hist;
    for (var b = 0u; b < BINS; b = b + 1u) {
        hist[b] = (raw[(b + BINS - 2u) % BINS] + raw[(b + 2u) % BINS]) / 16.0
            + (raw[(b + BINS - 1u) % BINS] + raw[(b + 1u) % BINS]) * 4.0 / 16.0
            + raw[b] * 6.0 / 16.0;
    }
    var highest = 0.0;
    for (var b = 0u; b < BINS; b = b + 1u) { highest = max(highest, hist[b]); }
    let base = i * ORIENTATION_STRIDE;
    var count = 0u;
    var peaks: array<f32, 8>;
    var angles: array<f32, 8>;
    if (highest > 0.0) {
        for (var b = 0u; b < BINS; b = b + 1u) {
            let left = hist[(b + BINS - 1u) % BINS];
            let centre = hist[b];
            let right = hist[(b + 1u) % BINS];
            if (centre > left && centre > right && centre >= ORIENTATION_PEAK_RATIO * highest) {
                let shift = 0.5 * (left - right) / (left - 2.0 * centre + right);
                let at = wrap_once(f32(b) + shift, f32(BINS));
                let angle = at / f32(BINS) * TAU;
                // Insert, strongest first; an equal peak stays behind earlier ones.
                var slot = count;
                while (slot > 0u && peaks[slot - 1u] < centre) {
                    if (slot < params.max_orientations) {
                        peaks[slot] = peaks[slot - 1u];
                        angles[slot] = angles[slot - 1u];
                    }
                    slot = slot - 1u;
                }
                if (slot < params.max_orientations) {
                    peaks[slot] = centre;
                    angles[slot] = angle;
                    count = min(count + 1u, params.max_orientations);
                }
            }
        }
    }
    orientations[base] = f32(count);
    for (var s = 0u; s < MAX_SLOTS; s = s + 1u) {
        orientations[base + 1u + s] = select(0.0, angles[s], s < count);
    }
}

fn hist_index(r: i32, c: i32, o: u32) -> u32 {
    return (u32(r) * u32(D + 2) + u32(c)) * (N + 2u) + o;
}

@compute @workgroup_size(64)
fn describe(@builtin(global_invocation_id) id: vec3<u32>) {
    let job = id.x + id.y * params.row_stride;
    if (job >= params.count * params.max_orientations) {
        return;
    }
    let i = job / params.max_orientations;
    let slot = job % params.max_orientations;
    let out = job * 32u;
    let count = u32(orientations[i * ORIENTATION_STRIDE]);
    if (slot >= count) {
        for (var w = 0u; w < 32u; w = w + 1u) { descriptors[out + w] = 0u; }
        return;
    }
    let orientation = orientations[i * ORIENTATION_STRIDE + 1u + slot];
    let k = keypoints[i];
    let cell_px = CELL_FACTOR * k.z;
    let radius = min(i32(round_half_up(cell_px * SQRT_2 * (f32(D) + 1.0) * 0.5)), i32(max(params.width, params.height)));
    let cos_t = cos(orientation) / cell_px;
    let sin_t = sin(orientation) / cell_px;
    // exp(-(c_rot^2 + r_rot^2) / (D^2 / 2)) as a column and a row factor,
    // like the CPU twin (a rotation keeps lengths).
    let pixel_scale = -1.0 / (0.5 * f32(D * D)) / (cell_px * cell_px);
    var hist: array<f32, 360>;
    for (var b = 0u; b < 360u; b = b + 1u) { hist[b] = 0.0; }
    let win = window(k, radius);
    for (var y = win.z; y <= win.w; y = y + 1) {
        for (var x = win.x; x <= win.y; x = x + 1) {
            let ox = f32(x) - k.x;
            let oy = f32(y) - k.y;
            let c_rot = ox * cos_t + oy * sin_t;
            let r_rot = -ox * sin_t + oy * cos_t;
            let r_bin = r_rot + f32(D) / 2.0 - 0.5;
            let c_bin = c_rot + f32(D) / 2.0 - 0.5;
            if (!(r_bin > -1.0 && r_bin < f32(D) && c_bin > -1.0 && c_bin < f32(D))) {
                continue;
            }
            let gx = g(x + 1, y) - g(x - 1, y);
            let gy = g(x, y + 1) - g(x, y - 1);
            let magnitude = sqrt(gx * gx + gy * gy);
            let angle = fast_atan2(gy, gx);
            var delta = angle - orientation;
            if (delta < 0.0) { delta = delta + TAU; }
            if (delta < 0.0) { delta = delta + TAU; }
            if (delta >= TAU) { delta = delta - TAU; }
            let o_bin = wrap_once(delta / TAU * f32(N), f32(N));
            let weight = magnitude * (exp(ox * ox * pixel_scale) * exp(oy * oy * pixel_scale));
            let r0f = floor(r_bin);
            let c0f = floor(c_bin);
            let o0f = floor(o_bin);
            let fr = r_bin - r0f;
            let fc = c_bin - c0f;
            let fo = o_bin - o0f;
            let r0 = i32(r0f) + 1;
            let c0 = i32(c0f) + 1;
            let o0 = u32(o0f) % N;
            for (var dr = 0; dr < 2; dr = dr + 1) {
                let wr = select(1.0 - fr, fr, dr == 1);
                for (var dc = 0; dc < 2; dc = dc + 1) {
                    let wc = select(1.0 - fc, fc, dc == 1);
                    for (var dob = 0u; dob < 2u; dob = dob + 1u) {
                        let wo = select(1.0 - fo, fo, dob == 1u);
                        let at = hist_index(r0 + dr, c0 + dc, o0 + dob);
                        hist[at] = hist[at] + weight * wr * wc * wo;
                    }
                }
            }
        }
    }
    var values: array<f32, 128>;
    for (var r = 0; r < D; r = r + 1) {
        for (var c = 0; c < D; c = c + 1) {
            for (var o = 0u; o < N; o = o + 1u) {
                var v = hist[hist_index(r + 1, c + 1, o)];
                if (o == 0u) {
                    v = v + hist[hist_index(r + 1, c + 1, N)];
                }
                values[u32(r * D + c) * N + o] = v;
            }
        }
    }
    // Clip at 0.2 of the L2 norm, then RootSIFT.
    var norm2 = 0.0;
    for (var b = 0u; b < 128u; b = b + 1u) { norm2 = norm2 + values[b] * values[b]; }
    let norm = sqrt(norm2);
    if (norm > 0.0) {
        let clip = CLIP * norm;
        var l1 = 0.0;
        for (var b = 0u; b < 128u; b = b + 1u) {
            values[b] = min(values[b], clip);
            l1 = l1 + values[b];
        }
        if (l1 > 0.0) {
            for (var b = 0u; b < 128u; b = b + 1u) { values[b] = sqrt(values[b] / l1); }
        }
    }
    for (var w = 0u; w < 32u; w = w + 1u) {
        var word = 0u;
        for (var byte = 0u; byte < 4u; byte = byte + 1u) {
            let q = u32(min(round_half_up(values[w * 4u + byte] * QUANT_SCALE), 255.0));
            word = word | (q << (8u * byte));
        }
        descriptors[out + w] = word;
    }
}
