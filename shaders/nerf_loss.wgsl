// The loss, one invocation per ray: squared colour error against the
// target, and d loss / d colour = scale * (C - target), with scale = 2 /
// (3 n) for the mean over n rays and 3 channels (the CPU trainer's).
// A ray nerf_batch_scan dropped (no room for its samples) has no loss.
// CPU twin: src/nerf/trainer.rs `Trainer::step` (its loss lines).

struct Params {
    n_rays: u32,
    scale: f32,
}

const DROPPED: u32 = 0xFFFFFFFFu;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> rays: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> spans: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read_write> out: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let ray = id.x + id.y * groups.x * 64u;
    if (ray >= params.n_rays) {
        return;
    }
    if (spans[ray].x == DROPPED) {
        out[ray * 2u + 1u] = vec4<f32>(0.0);
        return;
    }
    let diff = out[ray * 2u].xyz - rays[ray * 4u + 3u].xyz;
    out[ray * 2u + 1u] = vec4<f32>(diff * params.scale, dot(diff, diff));
}
