// The occupancy-skipping sampler, one invocation per ray, in two launches
// (`mode`): 0 marches the ray and writes only its sample count into its
// span; nerf_batch_scan then gives every ray its first slot (packing the
// batch's live samples one after another); 1 marches again and writes the
// samples into the ray's slots: position and step (dt) into `positions`,
// direction and dt into `dirs` (what the MLP reads). A ray the scan dropped
// (count 0) writes nothing.
//
// The march is the CPU's: clip to the unit cube, start at
// max(t_enter, near) + jitter * step, step through it, jumping over cells whose occupancy bit is
// clear (to the cell's exit, staying on the lattice of steps). With several
// occupancy cascades a point is looked up in the innermost cascade holding
// it; with a cone angle each step is clamp(t * cone, step * 2^k, max_step)
// in cascade k. Transmittance is unknown here, so a ray may get more
// samples than the CPU takes; compositing stops where the CPU stops and the
// extra samples get zero gradient.
// CPU twin: src/nerf/render.rs `march_ray` (its sampling part) and
// src/nerf/occupancy.rs `cascade_of`, `cell_of`, `distance_to_cell_exit`.

struct Params {
    n_rays: u32,
    max_samples: u32,  // per ray
    resolution: u32,   // occupancy cells a side of each cascade
    cascades: u32,
    step: f32,
    cone_angle: f32,
    max_step: f32,
    mode: u32,         // 0: count, 1: write
    near: f32,         // samples start at least this far from the origin
}

const MAX_ITERATIONS: u32 = 65536u; // crate::limits::MAX_MARCH_ITERATIONS

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> rays: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> bits: array<u32>;
// per ray: (first slot, samples)
@group(0) @binding(3) var<storage, read_write> spans: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> positions: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> dirs: array<vec4<f32>>;

fn cascade_side(k: u32) -> f32 {
    return 1.0 / f32(1u << (params.cascades - 1u - k));
}

// The innermost cascade holding p, or `cascades` outside the unit cube.
fn cascade_of(p: vec3<f32>) -> u32 {
    if (!(all(p >= vec3<f32>(0.0)) && all(p <= vec3<f32>(1.0)))) {
        return params.cascades;
    }
    let reach = max(max(abs(p.x - 0.5), abs(p.y - 0.5)), abs(p.z - 0.5)) * 2.0;
    for (var k = 0u; k < params.cascades; k++) {
        if (reach <= cascade_side(k)) {
            return k;
        }
    }
    return params.cascades;
}

fn occupied(p: vec3<f32>, k: u32) -> bool {
    if (k >= params.cascades) {
        return false;
    }
    let r = params.resolution;
    let side = cascade_side(k);
    let low = 0.5 - side / 2.0;
    var index = 0u;
    for (var i = 0; i < 3; i++) {
        let axis = 2 - i;
        index = index * r + min(u32((p[axis] - low) / side * f32(r)), r - 1u);
    }
    index += k * r * r * r;
    return ((bits[index / 32u] >> (index % 32u)) & 1u) == 1u;
}

fn step_in_cascade(t: f32, k: u32) -> f32 {
    if (params.cone_angle > 0.0) {
        let least = params.step * f32(1u << min(k, 31u));
        return clamp(t * params.cone_angle, least, max(params.max_step, least));
    }
    return params.step;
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
    let writing = params.mode == 1u;
    var span = vec2<u32>(0u, params.max_samples);
    if (writing) {
        span = spans[ray];
    }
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
    t0 = max(t0, params.near);
    var n = 0u;
    if (hit && t0 < t1) {
        let coarse_outside = params.cone_angle > 0.0 && params.cascades > 1u;
        var t = t0 + jitter * step_in_cascade(t0, 0u);
        var iterations = 0u;
        while (t < t1 && n < span.y && iterations < MAX_ITERATIONS) {
            iterations++;
            let p = o + t * d;
            let k = cascade_of(p);
            var dt = step_in_cascade(t, 0u);
            if (coarse_outside && k < params.cascades) {
                dt = step_in_cascade(t, k);
            }
            if (!occupied(p, k)) {
                // The exit of p's cell, in the cascade the CPU measures it in.
                var kc = min(k, params.cascades - 1u);
                if (params.cascades == 1u) { kc = 0u; }
                let side = cascade_side(kc);
                let low = 0.5 - side / 2.0;
                let r = f32(params.resolution) / side;
                var exit = 3.0e38;
                for (var axis = 0; axis < 3; axis++) {
                    if (abs(d[axis]) < 1e-12) { continue; }
                    let local = p[axis] - low;
                    let cell = floor(local * r);
                    var boundary = cell / r;
                    if (d[axis] > 0.0) { boundary = (cell + 1.0) / r; }
                    exit = min(exit, max((boundary - local) * (1.0 / d[axis]), 0.0));
                }
                t += dt * max(ceil(exit / dt), 1.0);
                continue;
            }
            if (writing) {
                positions[span.x + n] = vec4<f32>(p, dt);
                dirs[span.x + n] = vec4<f32>(d, dt);
            }
            n += 1u;
            t += dt;
        }
    }
    if (!writing) {
        spans[ray] = vec2<u32>(0u, n);
    }
}
