// RGBA8 pixels (one u32 each, R in the low byte) to linear-in-value grey in
// [0, 1] with the Rec. 601 luma weights that SIFT implementations use.
// CPU twin: src/gpu/grey.rs `rgba_to_grey_cpu`.

struct Params {
    count: u32,
    row_stride: u32, // invocations per row of the dispatch grid
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> rgba: array<u32>;
@group(0) @binding(2) var<storage, read_write> grey: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let index = id.x + id.y * params.row_stride;
    if (index >= params.count) {
        return;
    }
    let pixel = rgba[index];
    let r = f32(pixel & 0xffu);
    let g = f32((pixel >> 8u) & 0xffu);
    let b = f32((pixel >> 16u) & 0xffu);
    grey[index] = (0.299 * r + 0.587 * g + 0.114 * b) / 255.0;
}
