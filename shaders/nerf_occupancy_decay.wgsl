// Occupancy-grid update, decay: every cell's value times `decay` before
// the new evaluations are maxed in. CPU twin: src/nerf/occupancy.rs
// `maybe_update` (its decay loop).

struct Params {
    count: u32,
    decay: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> values: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = id.x + id.y * groups.x * 64u;
    if (i >= params.count) {
        return;
    }
    values[i] *= params.decay;
}
