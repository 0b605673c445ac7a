// Shared by nerf_mlp_forward and nerf_mlp_backward (prepended to each):
// the workgroup tile that stages a layer's weights, and the check that a
// group of 64 samples has any live sample. Needs `weights` bound by the
// kernel that includes it.

const TILE_ROWS: u32 = 32u;
var<workgroup> tile: array<f32, 2048>; // TILE_ROWS x 64 weights, 8 KiB
var<workgroup> live_flag: atomic<u32>;
var<workgroup> live_count: u32;

// Stages `count` floats of `weights` from `at` into the tile, the whole
// group sharing the loads; the first barrier waits until everyone has read
// the last tile. Called by the whole group.
fn stage_tile(at: u32, count: u32, lid: u32) {
    workgroupBarrier();
    for (var k = lid; k < count; k += 64u) {
        tile[k] = weights[at + k];
    }
    workgroupBarrier();
}

// Whether any sample of the group is live, the same answer for the whole
// group (so it may skip the network together). Called by the whole group.
fn group_has_live(live: bool, lid: u32) -> bool {
    if (live) {
        atomicStore(&live_flag, 1u);
    }
    workgroupBarrier();
    if (lid == 0u) {
        live_count = atomicLoad(&live_flag);
    }
    return workgroupUniformLoad(&live_count) != 0u;
}
