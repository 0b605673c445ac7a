// Occupancy-grid update, bits, in two launches: `mode` 0 (one workgroup)
// reduces the mean value into stats[0] in workgroup memory; `mode` 1 sets
// one u32 word of bits per invocation, a cell occupied when its value
// exceeds min(threshold, mean). With cascades the mean is the innermost
// cascade's and cells an inner cascade covers stay clear, as on the CPU.
// (nerf_occupancy_cells.wgsl is prepended.) CPU twin: src/nerf/occupancy.rs
// `refresh_bits`.

struct Params {
    count: u32,      // cells over every cascade
    mode: u32,
    threshold: f32,
    resolution: u32, // cells a side of each cascade
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> values: array<f32>;
@group(0) @binding(2) var<storage, read_write> stats: array<f32>;
@group(0) @binding(3) var<storage, read_write> bits: array<u32>;

var<workgroup> partial: array<f32, 64>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(local_invocation_index) lane: u32, @builtin(num_workgroups) groups: vec3<u32>) {
    let index = id.x + id.y * groups.x * 64u;
    if (params.mode == 0u) {
        var sum = 0.0;
        let inner = min(params.count, params.resolution * params.resolution * params.resolution);
        for (var c = lane; c < inner; c += 64u) {
            sum += values[c];
        }
        partial[lane] = sum;
        workgroupBarrier();
        for (var width = 32u; width > 0u; width /= 2u) {
            if (lane < width) {
                partial[lane] += partial[lane + width];
            }
            workgroupBarrier();
        }
        if (lane == 0u) {
            stats[0] = partial[0] / f32(inner);
        }
        return;
    }
    let words = (params.count + 31u) / 32u;
    if (index >= words) {
        return;
    }
    let threshold = min(params.threshold, stats[0]);
    var word = 0u;
    for (var b = 0u; b < 32u; b++) {
        let c = index * 32u + b;
        if (c < params.count && values[c] > threshold && !shadowed_cell(c, params.resolution)) {
            word |= 1u << b;
        }
    }
    bits[index] = word;
}
