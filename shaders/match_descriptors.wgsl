// Nearest and second-nearest neighbour of each descriptor of A among B, by
// exact squared distance of the byte descriptors (128 bytes = 32 u32 each).
// One invocation per descriptor of A; tiles of 64 B descriptors are staged
// in workgroup memory. Ties keep the lower index, as the CPU twin does.
// CPU twin: src/features/matching.rs `nearest_neighbours`.

struct Params {
    count_a: u32,
    count_b: u32,
    _pad0: u32,
    _pad1: u32,
}

const WORDS: u32 = 32u;
const TILE: u32 = 64u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> descriptors_a: array<u32>;
@group(0) @binding(2) var<storage, read> descriptors_b: array<u32>;
// Per A descriptor: (index of nearest B, its squared distance, second-nearest squared distance, 0).
@group(0) @binding(3) var<storage, read_write> nearest: array<vec4<u32>>;

var<workgroup> tile: array<u32, 2048>; // TILE * WORDS
var<workgroup> tile_norm: array<u32, 64>;

fn bytes_of(word: u32) -> vec4<u32> {
    return vec4<u32>(word & 0xffu, (word >> 8u) & 0xffu, (word >> 16u) & 0xffu, word >> 24u);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = gid.x;
    let in_range = i < params.count_a;
    var mine: array<u32, 32>;
    var norm_a = 0u;
    if (in_range) {
        for (var w = 0u; w < WORDS; w = w + 1u) {
            let word = descriptors_a[i * WORDS + w];
            mine[w] = word;
            let b = bytes_of(word);
            norm_a = norm_a + dot(b, b);
        }
    }
    var best = 0xffffffffu;
    var best_d2 = 0xffffffffu;
    var second_d2 = 0xffffffffu;
    for (var base = 0u; base < params.count_b; base = base + TILE) {
        let j = base + lid;
        var norm_b = 0u;
        if (j < params.count_b) {
            for (var w = 0u; w < WORDS; w = w + 1u) {
                let word = descriptors_b[j * WORDS + w];
                tile[lid * WORDS + w] = word;
                let b = bytes_of(word);
                norm_b = norm_b + dot(b, b);
            }
        }
        tile_norm[lid] = norm_b;
        workgroupBarrier();
        let in_tile = min(TILE, params.count_b - base);
        if (in_range) {
            for (var t = 0u; t < in_tile; t = t + 1u) {
                var product = 0u;
                for (var w = 0u; w < WORDS; w = w + 1u) {
                    product = product + dot(bytes_of(mine[w]), bytes_of(tile[t * WORDS + w]));
                }
                let d2 = norm_a + tile_norm[t] - 2u * product;
                if (d2 < best_d2) {
                    second_d2 = best_d2;
                    best_d2 = d2;
                    best = base + t;
                } else if (d2 < second_d2) {
                    second_d2 = d2;
                }
            }
        }
        workgroupBarrier();
    }
    if (in_range) {
        nearest[i] = vec4<u32>(best, best_d2, second_d2, 0u);
    }
}
