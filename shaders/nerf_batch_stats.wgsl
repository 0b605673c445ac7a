// The step's tallies, kept on the GPU so the CPU reads them every few
// steps instead of every step: one workgroup sums the rays' squared errors
// (in a fixed tree order) and adds them, the live samples and the rays
// traced and dropped to running totals, read and cleared by the trainer.
// CPU twin: src/nerf/trainer.rs `Trainer::step` (its loss and sample count).

struct Params {
    n_rays: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// per ray, 2 rows: (rgb, T), (d loss / d rgb, squared error)
@group(0) @binding(1) var<storage, read> out: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> batch: array<u32>;
// [0] squared error (f32 bits), [1] samples, [2] rays traced, [3] rays dropped, [4] steps
@group(0) @binding(3) var<storage, read_write> stats: array<u32>;

var<workgroup> partial: array<f32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lane: u32) {
    var sum = 0.0;
    for (var r = lane; r < params.n_rays; r += 256u) {
        sum += out[r * 2u + 1u].w;
    }
    partial[lane] = sum;
    workgroupBarrier();
    for (var width = 128u; width > 0u; width /= 2u) {
        if (lane < width) {
            partial[lane] += partial[lane + width];
        }
        workgroupBarrier();
    }
    if (lane == 0u) {
        stats[0] = bitcast<u32>(bitcast<f32>(stats[0]) + partial[0]);
        stats[1] += batch[0];
        stats[2] += params.n_rays - batch[2];
        stats[3] += batch[2];
        stats[4] += 1u;
    }
}
