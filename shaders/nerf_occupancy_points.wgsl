// Occupancy-grid update, the cells and points to evaluate, drawn on the GPU
// so an update needs no round trip (nerf_counter_rng.wgsl,
// nerf_occupancy_cells.wgsl and nerf_workgroup_scan.wgsl are prepended).
// `mode` 0 (prefix, one workgroup): counts the occupied cells word by word
// into `prefix` (exclusive, the total after the last word). `mode` 1
// (full): invocation c takes cell c. `mode` 2 (partial): invocations below
// `n` take a uniformly drawn cell, the next `n` the k-th occupied cell for
// a uniform k (a binary search of `prefix`). Each point is uniform in its
// cell of its cascade; cells an inner cascade covers, and draws among no
// occupied cells, are marked (w all ones) for nerf_density_max to skip.
// CPU twin: src/nerf/gpu/draws.rs `occupancy_points`.

struct Params {
    mode: u32,
    cells: u32,       // over every cascade
    resolution: u32,  // cells a side of each cascade
    cascades: u32,
    n: u32,           // partial updates: uniform draws, and as many among the occupied
    update: u32,      // the generator's counter
    seed_lo: u32,
    seed_hi: u32,
}

const SKIP: u32 = 0xFFFFFFFFu;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> bits: array<u32>;
@group(0) @binding(2) var<storage, read_write> prefix: array<u32>;
// xyz (f32 bits), cell index in w
@group(0) @binding(3) var<storage, read_write> points: array<vec4<u32>>;

fn point_in_cell(cell: u32, u: vec3<f32>) -> vec4<u32> {
    let r = params.resolution;
    let per = r * r * r;
    let k = cell / per;
    let local = cell % per;
    let side = 1.0 / f32(1u << (params.cascades - 1u - k));
    let low = 0.5 - side / 2.0;
    let c = vec3<f32>(f32(local % r), f32(local / r % r), f32(local / (r * r)));
    let p = low + (c + u) / f32(r) * side;
    return vec4<u32>(bitcast<vec3<u32>>(p), cell);
}

// The `k`-th (0-based) set bit over all words, given the words' prefix.
fn kth_occupied(k: u32, words: u32) -> u32 {
    var lo = 0u;
    var hi = words - 1u;
    // the last word whose prefix is <= k
    while (lo < hi) {
        let mid = (lo + hi + 1u) / 2u;
        if (prefix[mid] <= k) { lo = mid; } else { hi = mid - 1u; }
    }
    var left = k - prefix[lo];
    let word = bits[lo];
    for (var b = 0u; b < 32u; b++) {
        if (((word >> b) & 1u) == 1u) {
            if (left == 0u) {
                return lo * 32u + b;
            }
            left -= 1u;
        }
    }
    return SKIP;
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(local_invocation_index) lane: u32, @builtin(num_workgroups) groups: vec3<u32>) {
    let words = (params.cells + 31u) / 32u;
    if (params.mode == 0u) {
        let per = (words + 255u) / 256u;
        let first = min(lane * per, words);
        let last = min(first + per, words);
        var own = 0u;
        for (var w = first; w < last; w++) {
            own += countOneBits(bits[w]);
        }
        let scan = workgroup_exclusive_scan(own, lane);
        var offset = scan.x;
        for (var w = first; w < last; w++) {
            prefix[w] = offset;
            offset += countOneBits(bits[w]);
        }
        if (lane == 255u) {
            prefix[words] = scan.y;
        }
        return;
    }
    let i = id.x + id.y * groups.x * 256u;
    let seed = vec2<u32>(params.seed_lo, params.seed_hi);
    var cell = SKIP;
    var draw = vec4<u32>(0u);
    if (params.mode == 1u) {
        if (i >= params.cells) {
            return;
        }
        cell = i;
        draw = counter_draw(seed, 3u, i, params.update);
    } else {
        if (i >= 2u * params.n) {
            return;
        }
        if (i < params.n) {
            draw = counter_draw(seed, 3u, i, params.update);
            cell = draw.x % params.cells;
        } else {
            draw = counter_draw(seed, 4u, i - params.n, params.update);
            let total = prefix[words];
            if (total > 0u) {
                cell = kth_occupied(draw.x % total, words);
            }
        }
    }
    if (cell == SKIP || shadowed_cell(cell, params.resolution)) {
        points[i] = vec4<u32>(0u, 0u, 0u, SKIP);
        return;
    }
    points[i] = point_in_cell(cell, vec3<f32>(unit_f32(draw.y), unit_f32(draw.z), unit_f32(draw.w)));
}
