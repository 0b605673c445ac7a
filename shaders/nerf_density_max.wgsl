// Occupancy-grid update, evaluation: one invocation per (cell, point)
// evaluates the field's density there (hash encoding, density MLP,
// truncated exp), times the march step, and raises the cell's value to it
// with atomicMax on the float's bits (values are >= 0, whose bit patterns
// order as u32). CPU twin: src/nerf/field.rs `Field::density_at` and the
// max in src/nerf/occupancy.rs `maybe_update`.

struct Params {
    n_points: u32,
    n_levels: u32,
    density_offset: u32,
    step: f32,
    levels: array<vec4<u32>, 32>,
}

const HIDDEN: u32 = 64u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> weights: array<f32>;
@group(0) @binding(2) var<storage, read> points: array<vec4<u32>>; // xyz (f32 bits), cell index in w
@group(0) @binding(3) var<storage, read_write> values: array<atomic<u32>>;

fn vertex_index(level: vec4<u32>, v: vec3<u32>) -> u32 {
    let side = level.x + 1u;
    if (level.w == 1u) {
        return level.y + v.x + side * (v.y + side * v.z);
    }
    let h = (v.x * 1u) ^ (v.y * 2654435761u) ^ (v.z * 805459861u);
    return level.y + (h & (level.z - 1u));
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let index = id.x + id.y * groups.x * 64u;
    if (index >= params.n_points) {
        return;
    }
    let raw = points[index];
    if (raw.w == 0xFFFFFFFFu) {
        return; // a draw that found no cell (nerf_occupancy_points)
    }
    let point = bitcast<vec3<f32>>(raw.xyz);
    var x: array<f32, 64>;
    for (var l = 0u; l < params.n_levels; l++) {
        let level = params.levels[l];
        let res = f32(level.x);
        var cell: vec3<u32>;
        var frac: vec3<f32>;
        for (var axis = 0u; axis < 3u; axis++) {
            let p = clamp(point[axis], 0.0, 1.0) * res;
            let c = min(u32(floor(p)), level.x - 1u);
            cell[axis] = c;
            frac[axis] = p - f32(c);
        }
        var feature = vec2<f32>(0.0, 0.0);
        for (var corner = 0u; corner < 8u; corner++) {
            var weight = 1.0;
            var v: vec3<u32>;
            for (var axis = 0u; axis < 3u; axis++) {
                let up = (corner >> axis) & 1u;
                v[axis] = cell[axis] + up;
                if (up == 1u) { weight *= frac[axis]; } else { weight *= 1.0 - frac[axis]; }
            }
            let entry = vertex_index(level, v) * 2u;
            feature.x += weight * weights[entry];
            feature.y += weight * weights[entry + 1u];
        }
        x[l * 2u] = feature.x;
        x[l * 2u + 1u] = feature.y;
    }
    let enc_dim = params.n_levels * 2u;
    let d0 = params.density_offset;
    let d1 = d0 + enc_dim * HIDDEN;
    var log_density = 0.0;
    for (var o = 0u; o < HIDDEN; o++) {
        var acc = 0.0;
        for (var i = 0u; i < enc_dim; i++) {
            acc += weights[d0 + i * HIDDEN + o] * x[i];
        }
        // Only output 0 of the second layer is needed: fold it in here.
        log_density += weights[d1 + o * 16u] * max(acc, 0.0);
    }
    let value = exp(clamp(log_density, -15.0, 15.0)) * params.step;
    atomicMax(&values[raw.w], bitcast<u32>(value));
}
