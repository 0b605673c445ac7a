// Multiresolution hash encoding, backward: one invocation per (sample,
// level) scatters d loss / d encoding into the level's 8 vertices with the
// forward's trilinear weights. WGSL has no float atomics, so each
// contribution is rounded to i32 fixed point (times `scale`) and added with
// atomicAdd; `nerf_fixed_to_float` divides by the scale once per step.
// CPU twin: src/nerf/hash_grid.rs `HashGrid::backward`.

struct Params {
    n_samples: u32,
    n_levels: u32,
    d_stride: u32, // floats per row of `deltas`; d encoding starts each row
    scale: f32,
    levels: array<vec4<u32>, 32>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> positions: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> deltas: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad_fixed: array<atomic<i32>>;

fn vertex_index(level: vec4<u32>, v: vec3<u32>) -> u32 {
    let side = level.x + 1u;
    if (level.w == 1u) {
        return level.y + v.x + side * (v.y + side * v.z);
    }
    let h = (v.x * 1u) ^ (v.y * 2654435761u) ^ (v.z * 805459861u);
    return level.y + (h & (level.z - 1u));
}

// Rounded and clamped so one huge gradient saturates instead of wrapping.
fn to_fixed(x: f32) -> i32 {
    return i32(clamp(round(x * params.scale), -1073741824.0, 1073741824.0));
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let index = id.x + id.y * groups.x * 64u;
    if (index >= params.n_samples * params.n_levels) {
        return;
    }
    let s = index / params.n_levels;
    let l = index % params.n_levels;
    let d = vec2<f32>(deltas[s * params.d_stride + l * 2u], deltas[s * params.d_stride + l * 2u + 1u]);
    if (d.x == 0.0 && d.y == 0.0) {
        return;
    }
    let level = params.levels[l];
    let res = f32(level.x);
    let pos = positions[s].xyz;
    var cell: vec3<u32>;
    var frac: vec3<f32>;
    for (var axis = 0u; axis < 3u; axis++) {
        let p = clamp(pos[axis], 0.0, 1.0) * res;
        let c = min(u32(floor(p)), level.x - 1u);
        cell[axis] = c;
        frac[axis] = p - f32(c);
    }
    for (var corner = 0u; corner < 8u; corner++) {
        var weight = 1.0;
        var v: vec3<u32>;
        for (var axis = 0u; axis < 3u; axis++) {
            let up = (corner >> axis) & 1u;
            v[axis] = cell[axis] + up;
            if (up == 1u) { weight *= frac[axis]; } else { weight *= 1.0 - frac[axis]; }
        }
        let entry = vertex_index(level, v) * 2u;
        atomicAdd(&grad_fixed[entry], to_fixed(weight * d.x));
        atomicAdd(&grad_fixed[entry + 1u], to_fixed(weight * d.y));
    }
}
