// Multiresolution hash encoding, forward: one invocation per (sample,
// level) trilinearly interpolates that level's 8 vertices (F = 2 features).
// Dense levels index (N+1)^3 vertices; hashed ones use instant-ngp's
// primes 1, 2654435761, 805459861 modulo the table size (a power of two).
// CPU twin: src/nerf/hash_grid.rs `HashGrid::encode`.

struct Params {
    n_samples: u32,
    n_levels: u32,
    enc_stride: u32, // floats per row of `enc`
    _pad: u32,
    // per level: resolution, first entry, entries, dense (1) or hashed (0)
    levels: array<vec4<u32>, 32>,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> table: array<f32>; // the start of `params` (entry-major, 2 features)
@group(0) @binding(2) var<storage, read> positions: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> enc: array<f32>;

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
    if (index >= params.n_samples * params.n_levels) {
        return;
    }
    let s = index / params.n_levels;
    let l = index % params.n_levels;
    if (positions[s].w < 0.0) {
        return; // a slot the sampler left unused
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
        feature.x += weight * table[entry];
        feature.y += weight * table[entry + 1u];
    }
    enc[s * params.enc_stride + l * 2u] = feature.x;
    enc[s * params.enc_stride + l * 2u + 1u] = feature.y;
}
