// Training rays: one invocation per ray turns a pixel (with its sub-pixel
// offset, drawn on the CPU) of a pinhole view into a unit-cube ray,
// carrying its start jitter, background and target colour along.
// (nerf_pinhole.wgsl is prepended.)
// CPU twin: src/nerf/scene.rs `SceneBox::ray_through_pixel` (pinhole).

struct Params {
    n_rays: u32,
    n_views: u32,
    _pad0: u32,
    _pad1: u32,
}

// per view, 5 rows: (fx, fy, cx, cy), (origin in the unit cube, 0), world_from_cam rows 0..2
@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> views: array<vec4<f32>>;
// per ray, 3 rows: (pixel x, pixel y, view, jitter), (background, 0), (target, 0)
@group(0) @binding(2) var<storage, read> jobs: array<vec4<f32>>;
// per ray, 4 rows: (origin, jitter), (unit direction, 0), (background, 0), (target, 0)
@group(0) @binding(3) var<storage, read_write> rays: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let r = id.x + id.y * groups.x * 64u;
    if (r >= params.n_rays) {
        return;
    }
    let job = jobs[r * 3u];
    let v = min(u32(job.z), params.n_views - 1u) * 5u;
    let k = views[v];
    let dir = pinhole_dir(k, views[v + 2u].xyz, views[v + 3u].xyz, views[v + 4u].xyz, job.xy);
    rays[r * 4u] = vec4<f32>(views[v + 1u].xyz, job.w);
    rays[r * 4u + 1u] = vec4<f32>(dir, 0.0);
    rays[r * 4u + 2u] = jobs[r * 3u + 1u];
    rays[r * 4u + 3u] = jobs[r * 3u + 2u];
}
