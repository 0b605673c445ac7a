// The padding after a batch's live samples (nerf_batch_scan rounds them up
// to whole weight-gradient chunks): one invocation per padded slot marks it
// dead (dt -1: the encoding and the MLP skip it) and zeroes its gradient,
// so the per-sample launches over the padded count add nothing from it.
// CPU twin: none needed beyond src/nerf/gpu/compact.rs `pack_spans` (the
// slots it leaves past `live`); tests/common/nerf_parity.rs checks them.

struct Params {
    capacity: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> batch: array<u32>;
@group(0) @binding(2) var<storage, read_write> positions: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> dirs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> d_samples: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let s = batch[0] + id.x + id.y * groups.x * 64u;
    if (s >= batch[1] || s >= params.capacity) {
        return;
    }
    positions[s] = vec4<f32>(0.0, 0.0, 0.0, -1.0);
    dirs[s] = vec4<f32>(0.0, 0.0, 1.0, -1.0);
    d_samples[s] = vec4<f32>(0.0);
}
