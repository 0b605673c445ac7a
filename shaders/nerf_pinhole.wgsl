// Prepended to the ray kernels: the unit direction through `pixel` of a
// pinhole view with intrinsics k = (fx, fy, cx, cy) and world_from_cam
// rows r0..r2. CPU twin: src/nerf/scene.rs `SceneBox::ray_through_pixel`.

fn pinhole_dir(k: vec4<f32>, r0: vec3<f32>, r1: vec3<f32>, r2: vec3<f32>, pixel: vec2<f32>) -> vec3<f32> {
    let cam = normalize(vec3<f32>((pixel.x - k.z) / k.x, (pixel.y - k.w) / k.y, 1.0));
    return vec3<f32>(dot(r0, cam), dot(r1, cam), dot(r2, cam));
}
