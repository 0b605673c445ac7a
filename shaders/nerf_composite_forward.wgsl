// Front-to-back compositing, one invocation per ray: alpha = 1 -
// exp(-sigma dt), w = T alpha, C = sum w c + T_end background, stopping
// before a sample once T <= min_transmittance (as the CPU marcher does).
// Writes (C, T_end) into the ray's first output row. A ray's samples are
// its span of slots (nerf_batch_scan), each with its own step dt.
// CPU twin: src/nerf/render.rs `march_ray` / `composite`.

struct Params {
    n_rays: u32,
    min_transmittance: f32,
}

const RECORD_LEN: u32 = 228u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> rays: array<vec4<f32>>;
// per ray: (first slot, samples)
@group(0) @binding(2) var<storage, read> spans: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read> record: array<f32>;
// per sample: (position, dt)
@group(0) @binding(4) var<storage, read> positions: array<vec4<f32>>;
// per ray, 2 rows: (rgb, T), (d loss / d rgb, squared error)
@group(0) @binding(5) var<storage, read_write> out: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let ray = id.x + id.y * groups.x * 64u;
    if (ray >= params.n_rays) {
        return;
    }
    var transmittance = 1.0;
    var rgb = vec3<f32>(0.0);
    let span = spans[ray];
    for (var i = 0u; i < span.y; i++) {
        if (transmittance <= params.min_transmittance) {
            break;
        }
        let slot = span.x + i;
        let rec = slot * RECORD_LEN;
        let alpha = 1.0 - exp(-record[rec] * positions[slot].w);
        let w = transmittance * alpha;
        rgb += w * vec3<f32>(record[rec + 1u], record[rec + 2u], record[rec + 3u]);
        transmittance *= 1.0 - alpha;
    }
    rgb += transmittance * rays[ray * 4u + 2u].xyz;
    out[ray * 2u] = vec4<f32>(rgb, transmittance);
}
