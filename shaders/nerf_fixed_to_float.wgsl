// Hash-table gradients from i32 fixed point (see nerf_hash_backward.wgsl)
// to f32 at the start of the gradient buffer, zeroing the fixed-point
// accumulator for the next step.

struct Params {
    count: u32,
    inv_scale: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> grad_fixed: array<i32>;
@group(0) @binding(2) var<storage, read_write> grads: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let index = id.x + id.y * groups.x * 64u;
    if (index >= params.count) {
        return;
    }
    grads[index] = f32(grad_fixed[index]) * params.inv_scale;
    grad_fixed[index] = 0;
}
