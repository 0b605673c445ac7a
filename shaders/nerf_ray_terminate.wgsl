// Where each ray stops: one invocation per ray walks its samples' sigma
// (from the density-only forward) with compositing's own rule (stop before
// a sample once T <= min_transmittance) and writes the count it uses as the
// ray's new sample count, for the scan to pack again. The samples behind
// are never shaded nor back-propagated: they would get zero gradient.
// A ray the first scan dropped stays dropped.
// CPU twin: src/nerf/gpu/march.rs `samples_used` (compositing's rule in
// src/nerf/render.rs `march_ray`).

struct Params {
    n_rays: u32,
    min_transmittance: f32,
}

const RECORD_LEN: u32 = 228u;
const DROPPED: u32 = 0xFFFFFFFFu;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> spans: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> record: array<f32>;
@group(0) @binding(3) var<storage, read> positions: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let ray = id.x + id.y * groups.x * 64u;
    if (ray >= params.n_rays) {
        return;
    }
    let span = spans[ray];
    if (span.x == DROPPED) {
        return;
    }
    var transmittance = 1.0;
    var used = 0u;
    for (; used < span.y; used++) {
        if (transmittance <= params.min_transmittance) {
            break;
        }
        let slot = span.x + used;
        let alpha = 1.0 - exp(-record[slot * RECORD_LEN] * positions[slot].w);
        transmittance *= 1.0 - alpha;
    }
    spans[ray] = vec2<u32>(0u, used);
}
