// The occupancy-skipping sampler: one invocation per ray clips it to the
// unit cube, starts at t_enter + jitter * step, and steps through it,
// jumping over cells whose occupancy bit is clear (to the cell's exit,
// staying on the ray's lattice of steps), writing up to `max_samples`
// positions into the ray's slots. Transmittance is unknown here, so a ray
// may get more samples than the CPU takes; compositing stops where the
// CPU stops and the extra samples get zero gradient.
// The count is also written into the ray's direction row (w), where the
// MLP forward reads it to skip unused slots.
// CPU twin: src/nerf/render.rs `march_ray` (its sampling part).

struct Params {
    n_rays: u32,
    max_samples: u32,
    resolution: u32, // occupancy cells a side
    step: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> rays: array<vec4<f32>>; // count written into dir.w
@group(0) @binding(2) var<storage, read> bits: array<u32>;
@group(0) @binding(3) var<storage, read_write> positions: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> counts: array<u32>;

fn occupied(p: vec3<f32>) -> bool {
    let r = params.resolution;
    var index = 0u;
    for (var k = 0; k < 3; k++) {
        let axis = 2 - k;
        let x = p[axis];
        if (!(x >= 0.0 && x <= 1.0)) {
            return false;
        }
        index = index * r + min(u32(x * f32(r)), r - 1u);
    }
    return ((bits[index / 32u] >> (index % 32u)) & 1u) == 1u;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let ray = id.x + id.y * groups.x * 64u;
    if (ray >= params.n_rays) {
        return;
    }
    let o = rays[ray * 4u].xyz;
    let jitter = rays[ray * 4u].w;
    let d = rays[ray * 4u + 1u].xyz;
    // Slab clipping against [0, 1]^3 from t = 0.
    var t0 = 0.0;
    var t1 = 3.0e38;
    var hit = true;
    for (var axis = 0; axis < 3; axis++) {
        if (abs(d[axis]) < 1e-12) {
            if (!(o[axis] >= 0.0 && o[axis] <= 1.0)) { hit = false; }
            continue;
        }
        let a = (0.0 - o[axis]) / d[axis];
        let b = (1.0 - o[axis]) / d[axis];
        t0 = max(t0, min(a, b));
        t1 = min(t1, max(a, b));
    }
    var n = 0u;
    if (hit && t0 < t1) {
        let step = params.step;
        let r = f32(params.resolution);
        var t = t0 + jitter * step;
        while (t < t1 && n < params.max_samples) {
            let p = o + t * d;
            if (!occupied(p)) {
                var exit = 3.0e38;
                for (var axis = 0; axis < 3; axis++) {
                    if (abs(d[axis]) < 1e-12) { continue; }
                    let cell = floor(p[axis] * r);
                    var boundary = cell / r;
                    if (d[axis] > 0.0) { boundary = (cell + 1.0) / r; }
                    exit = min(exit, max((boundary - p[axis]) * (1.0 / d[axis]), 0.0));
                }
                t += step * max(ceil(exit / step), 1.0);
                continue;
            }
            positions[ray * params.max_samples + n] = vec4<f32>(p, step);
            n += 1u;
            t += step;
        }
    }
    counts[ray] = n;
    rays[ray * 4u + 1u].w = f32(n);
    // Unused slots are marked (w = -1) so the per-sample kernels skip them.
    for (var i = n; i < params.max_samples; i++) {
        positions[ray * params.max_samples + i] = vec4<f32>(0.0, 0.0, 0.0, -1.0);
    }
}
