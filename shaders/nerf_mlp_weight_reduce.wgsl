// MLP weight gradients, second pass: one invocation per weight adds the
// chunks' partial sums from nerf_mlp_weight_grad in chunk order (the same
// result on every run) into the field's gradient. In a compacted batch
// the count of chunks is the batch header's (nerf_batch_scan).
// CPU twin: the sum over samples in src/nerf/mlp.rs `dense_backward`.

struct Params {
    n_weights: u32,
    n_chunks: u32,     // chunks, unless `batch` says (chunks_from_batch 1)
    grads_offset: u32, // where the MLP weights start in `grads`
    chunks_from_batch: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> partials: array<f32>;
@group(0) @binding(2) var<storage, read_write> grads: array<f32>;
// a compacted batch's header (nerf_batch_scan): [16] its chunks
@group(0) @binding(3) var<storage, read> batch: array<u32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let w = id.x + id.y * groups.x * 64u;
    if (w >= params.n_weights) {
        return;
    }
    var chunks = params.n_chunks;
    if (params.chunks_from_batch == 1u) {
        chunks = batch[16];
    }
    var acc = 0.0;
    for (var c = 0u; c < chunks; c++) {
        acc += partials[c * params.n_weights + w];
    }
    grads[params.grads_offset + w] = acc;
}
