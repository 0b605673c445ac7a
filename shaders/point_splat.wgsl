// Point cloud as screen-aligned squares, point_px wide, depth tested.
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
    // Half a square in NDC is (point_px / 2) * (2 / viewport) = point_px / viewport.
    let offset_ndc = offsets[corner] * view.point_px / view.viewport_px;
    var out: VertexOut;
    out.clip = vec4<f32>(centre.xy + offset_ndc * centre.w, centre.z, centre.w);
    out.color = color;
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    return in.color;
}
