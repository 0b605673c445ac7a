// The SIFT scale space on the GPU: separable Gaussian blur with replicated
// borders (rows, then columns), differences of Gaussians, and the 2x
// decimation that starts the next octave. One invocation per output pixel.
// CPU twins: src/features/plane.rs `blurred`, `minus`, `half`.

struct Params {
    width: u32,
    height: u32,
    radius: u32,     // blur: taps each side; halve: the source's width
    row_stride: u32, // invocations per row of the dispatch grid
    row_stride_source: u32, // halve: the source's height
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> input_image: array<f32>;
@group(0) @binding(2) var<storage, read> subtrahend: array<f32>; // subtract: the image taken away
@group(0) @binding(3) var<storage, read> weights: array<f32>; // 2 * radius + 1 taps
@group(0) @binding(4) var<storage, read_write> output_image: array<f32>;

fn pixel_index(id: vec3<u32>) -> u32 {
    return id.x + id.y * params.row_stride;
}

@compute @workgroup_size(64)
fn blur_rows(@builtin(global_invocation_id) id: vec3<u32>) {
    let index = pixel_index(id);
    if (index >= params.width * params.height) {
        return;
    }
    let y = index / params.width;
    let x = index % params.width;
    let r = i32(params.radius);
    var sum = 0.0;
    for (var i = 0; i <= 2 * r; i = i + 1) {
        let sx = u32(clamp(i32(x) + i - r, 0, i32(params.width) - 1));
        sum = sum + weights[i] * input_image[y * params.width + sx];
    }
    output_image[index] = sum;
}

@compute @workgroup_size(64)
fn blur_columns(@builtin(global_invocation_id) id: vec3<u32>) {
    let index = pixel_index(id);
    if (index >= params.width * params.height) {
        return;
    }
    let y = index / params.width;
    let x = index % params.width;
    let r = i32(params.radius);
    var sum = 0.0;
    for (var i = 0; i <= 2 * r; i = i + 1) {
        let sy = u32(clamp(i32(y) + i - r, 0, i32(params.height) - 1));
        sum = sum + weights[i] * input_image[sy * params.width + x];
    }
    output_image[index] = sum;
}

@compute @workgroup_size(64)
fn subtract(@builtin(global_invocation_id) id: vec3<u32>) {
    let index = pixel_index(id);
    if (index >= params.width * params.height) {
        return;
    }
    output_image[index] = input_image[index] - subtrahend[index];
}

// params.width/height are the *output* size; the source's width and height
// come in `radius` and `row_stride_source` for this entry point.
@compute @workgroup_size(64)
fn halve(@builtin(global_invocation_id) id: vec3<u32>) {
    let index = pixel_index(id);
    if (index >= params.width * params.height) {
        return;
    }
    let y = index / params.width;
    let x = index % params.width;
    let source_width = params.radius;
    let source_height = params.row_stride_source;
    output_image[index] = input_image[min(2u * y, source_height - 1u) * source_width + min(2u * x, source_width - 1u)];
}
