// Sample compaction, between the sampler's two launches: one workgroup
// gives every ray its first slot, the exclusive prefix sum of the rays'
// sample counts, so the batch's live samples lie one after another. A ray
// whose samples would run past the buffers' `capacity` is dropped (count
// 0, first slot DROPPED) as instant-ngp drops it; the rays before it keep
// theirs (a ray already dropped stays so: the scan runs again after the
// termination pass, nerf_ray_terminate). Then writes the batch header the per-sample launches read:
// live samples, the padded count P (live rounded up to whole chunks of the
// weight gradients, at most the capacity; nerf_batch_tail marks the padding
// dead), dropped rays, and the indirect dispatch arguments of every kernel
// that runs over samples, so none runs over empty slots.
// CPU twin: src/nerf/gpu/compact.rs `pack_spans`.

struct Params {
    n_rays: u32,
    capacity: u32,  // samples the buffers hold, a multiple of chunk_len
    n_levels: u32,  // hash levels: the encoding launches run per (sample, level)
    per_chunk: u32, // weight-gradient invocations per chunk
    chunk_len: u32, // samples per weight-gradient chunk
}

const DROPPED: u32 = 0xFFFFFFFFu;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> spans: array<vec2<u32>>;
// [0] live, [1] padded, [2] dropped rays, [4..7] hash args, [8..11] MLP
// args, [12..15] weight-gradient args, [16] weight-gradient chunks
@group(0) @binding(2) var<storage, read_write> batch: array<u32>;

var<workgroup> ends: array<u32, 256>;
var<workgroup> drops: array<u32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lane: u32) {
    let per = (params.n_rays + 255u) / 256u;
    let first = min(lane * per, params.n_rays);
    let last = min(first + per, params.n_rays);
    var own = 0u;
    // A ray dropped by an earlier scan of the step stays dropped (its count is 0).
    for (var r = first; r < last; r++) {
        own += spans[r].y;
    }
    // This lane's first slot (nerf_workgroup_scan.wgsl, prepended).
    var offset = workgroup_exclusive_scan(own, lane).x;
    var end = 0u;
    var dropped = 0u;
    for (var r = first; r < last; r++) {
        let count = spans[r].y;
        if (spans[r].x == DROPPED) {
            dropped += 1u;
        } else if (offset + count <= params.capacity) {
            spans[r] = vec2<u32>(offset, count);
            end = max(end, offset + count);
        } else {
            spans[r] = vec2<u32>(DROPPED, 0u);
            dropped += 1u;
        }
        offset += count;
    }
    ends[lane] = end;
    drops[lane] = dropped;
    workgroupBarrier();
    for (var width = 128u; width > 0u; width /= 2u) {
        if (lane < width) {
            ends[lane] = max(ends[lane], ends[lane + width]);
            drops[lane] += drops[lane + width];
        }
        workgroupBarrier();
    }
    if (lane == 0u) {
        let live = ends[0];
        let padded = min((live + params.chunk_len - 1u) / params.chunk_len * params.chunk_len, params.capacity);
        let chunks = padded / params.chunk_len;
        batch[0] = live;
        batch[1] = padded;
        batch[2] = drops[0];
        batch[3] = 0u;
        batch[4] = padded * params.n_levels / 64u;
        batch[5] = 1u;
        batch[6] = 1u;
        batch[8] = padded / 64u;
        batch[9] = 1u;
        batch[10] = 1u;
        batch[12] = (params.per_chunk * chunks + 63u) / 64u;
        batch[13] = 1u;
        batch[14] = 1u;
        batch[16] = chunks;
    }
}
