// Training rays drawn on the GPU: one invocation per ray draws its photo,
// pixel, sub-pixel offset, background and start jitter from the counter
// generator (nerf_counter_rng.wgsl, prepended with nerf_pinhole.wgsl) keyed by (ray, step), fetches
// its target from the photos resident in `pixels`, and writes the unit-cube
// ray as nerf_ray_gen does. Nothing is drawn or uploaded by the CPU.
// CPU twin: src/nerf/gpu/draws.rs `draw_ray` (and `SceneBox::ray_through_pixel`).

struct Params {
    n_rays: u32,
    n_views: u32,
    seed_lo: u32,
    seed_hi: u32,
    step: u32,           // the training step: the generator's counter
    fixed_background: u32, // 1: `background` for every ray, 0: a random one each
    _pad0: u32,
    _pad1: u32,
    background: vec4<f32>,
}

@group(0) @binding(0) var<uniform> params: Params;
// per view, 6 rows: (fx, fy, cx, cy), (origin in the unit cube, 0),
// world_from_cam rows 0..2, (width, height, first pixel, 0) as u32 bits
@group(0) @binding(1) var<storage, read> views: array<vec4<f32>>;
// every photo's RGBA8 pixels, row-major, one u32 each (R in the low byte)
@group(0) @binding(2) var<storage, read> pixels: array<u32>;
// per ray, 4 rows: (origin, jitter), (unit direction, 0), (background, 0), (target, 0)
@group(0) @binding(3) var<storage, read_write> rays: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let r = id.x + id.y * groups.x * 64u;
    if (r >= params.n_rays) {
        return;
    }
    let seed = vec2<u32>(params.seed_lo, params.seed_hi);
    let a = counter_draw(seed, 0u, r, params.step);
    let b = counter_draw(seed, 1u, r, params.step);
    let c = counter_draw(seed, 2u, r, params.step);
    let v = (a.x % params.n_views) * 6u;
    let size = bitcast<vec4<u32>>(views[v + 5u]);
    let x = a.y % size.x;
    let y = a.z % size.y;
    let pixel = vec2<f32>(f32(x) + unit_f32(a.w), f32(y) + unit_f32(b.x));
    var background = vec3<f32>(unit_f32(b.y), unit_f32(b.z), unit_f32(b.w));
    if (params.fixed_background == 1u) {
        background = params.background.xyz;
    }
    let texel = pixels[size.z + y * size.x + x];
    let rgba = vec4<f32>(f32(texel & 255u), f32((texel >> 8u) & 255u), f32((texel >> 16u) & 255u), f32(texel >> 24u)) / 255.0;
    let target_rgb = rgba.xyz * rgba.w + background * (1.0 - rgba.w);
    let k = views[v];
    let dir = pinhole_dir(k, views[v + 2u].xyz, views[v + 3u].xyz, views[v + 4u].xyz, pixel);
    rays[r * 4u] = vec4<f32>(views[v + 1u].xyz, unit_f32(c.x));
    rays[r * 4u + 1u] = vec4<f32>(dir, 0.0);
    rays[r * 4u + 2u] = vec4<f32>(background, 0.0);
    rays[r * 4u + 3u] = vec4<f32>(target_rgb, 0.0);
}
