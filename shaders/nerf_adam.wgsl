// Adam, one invocation per parameter: m = b1 m + (1 - b1) g, v = b2 v +
// (1 - b2) g^2, p -= lr_t m / (sqrt(v) + eps), with the bias-corrected
// step lr_t = lr sqrt(1 - b2^t) / (1 - b1^t) computed on the CPU.
// CPU twin: src/nerf/trainer.rs `Adam::step`.

struct Params {
    count: u32,
    lr_t: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> weights: array<f32>;
@group(0) @binding(2) var<storage, read_write> moments: array<vec2<f32>>; // (m, v)
@group(0) @binding(3) var<storage, read> grads: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let i = id.x + id.y * groups.x * 64u;
    if (i >= params.count) {
        return;
    }
    let g = grads[i];
    var mv = moments[i];
    mv.x = params.beta1 * mv.x + (1.0 - params.beta1) * g;
    mv.y = params.beta2 * mv.y + (1.0 - params.beta2) * g * g;
    moments[i] = mv;
    weights[i] -= params.lr_t * mv.x / (sqrt(mv.y) + params.eps);
}
