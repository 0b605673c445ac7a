// Compositing backward, one invocation per ray: with S_i = C - sum_{k<=i}
// w_k c_k, d C / d c_i = w_i and d C / d sigma_i = dt (T_{i+1} c_i - S_i),
// dotted with the ray's d loss / d C. Writes (d sigma, d rgb) per sample
// slot of the ray's span; slots past where compositing stopped get zeros.
// CPU twin: src/nerf/render.rs `composite_backward`.

struct Params {
    n_rays: u32,
    min_transmittance: f32,
}

const RECORD_LEN: u32 = 228u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> spans: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> record: array<f32>;
@group(0) @binding(3) var<storage, read> out: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> positions: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> d_samples: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let ray = id.x + id.y * groups.x * 64u;
    if (ray >= params.n_rays) {
        return;
    }
    let colour = out[ray * 2u].xyz;
    let d_rgb = out[ray * 2u + 1u].xyz;
    let span = spans[ray];
    var transmittance = 1.0;
    var prefix = vec3<f32>(0.0);
    var i = 0u;
    for (; i < span.y; i++) {
        if (transmittance <= params.min_transmittance) {
            break;
        }
        let slot = span.x + i;
        let rec = slot * RECORD_LEN;
        let dt = positions[slot].w;
        let c = vec3<f32>(record[rec + 1u], record[rec + 2u], record[rec + 3u]);
        let alpha = 1.0 - exp(-record[rec] * dt);
        let w = transmittance * alpha;
        let next_t = transmittance * (1.0 - alpha);
        prefix += w * c;
        let behind = colour - prefix;
        let d_sigma = dot(d_rgb, next_t * c - behind);
        d_samples[slot] = vec4<f32>(dt * d_sigma, w * d_rgb);
        transmittance = next_t;
    }
    for (; i < span.y; i++) {
        d_samples[span.x + i] = vec4<f32>(0.0);
    }
}
