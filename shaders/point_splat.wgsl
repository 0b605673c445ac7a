// Point cloud as screen-aligned squares, point_px wide (rounded to whole
// pixels), depth tested.
// One instance per point, six vertices (two triangles) per instance.
// CPU twin: src/view/cpu_points.rs `render`.

struct View {
    clip_from_world: mat4x4<f32>,
    viewport_px: vec2<f32>,
    point_px: f32,
    _pad: f32,
}

@group(0) @binding(0) var<uniform> view: View;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) color: vec4<f32>,
}

@vertex
fn vs_main(
    @builtin(vertex_index) corner: u32,
    @location(0) position: vec3<f32>,
    @location(1) color: vec4<f32>,
) -> VertexOut {
    var offsets = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let centre = view.clip_from_world * vec4<f32>(position, 1.0);
    // Snap the square to whole pixels, so that every rasteriser (whatever
    // its sub-pixel precision) and the CPU twin cover the same pixels.
    let ndc = centre.xy / centre.w;
    let centre_px = vec2<f32>((ndc.x + 1.0) * 0.5, (1.0 - ndc.y) * 0.5) * view.viewport_px;
    let size = max(1.0, round(view.point_px));
    let top_left = floor(centre_px - vec2<f32>(size * 0.5) + vec2<f32>(0.5));
    let corner_px = top_left + (offsets[corner] * 0.5 + vec2<f32>(0.5)) * size;
    let corner_ndc = vec2<f32>(corner_px.x / view.viewport_px.x * 2.0 - 1.0, 1.0 - corner_px.y / view.viewport_px.y * 2.0);
    var out: VertexOut;
    out.clip = vec4<f32>(corner_ndc * centre.w, centre.z, centre.w);
    out.color = color;
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    return in.color;
}
