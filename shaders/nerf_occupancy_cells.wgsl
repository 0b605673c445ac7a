// Prepended to the occupancy kernels that need it: which cells of an
// outer cascade lie where an inner cascade is looked up instead (cells run
// cascade after cascade, `resolution`^3 each; the inner cascade covers the
// middle half of the next one on every axis).
// CPU twin: src/nerf/occupancy.rs `is_shadowed_cell`.

fn shadowed_cell(cell: u32, resolution: u32) -> bool {
    let r = resolution;
    let per = r * r * r;
    if (cell < per) {
        return false;
    }
    let local = cell % per;
    let lo = r / 4u;
    let hi = r - r / 4u;
    let x = local % r;
    let y = local / r % r;
    let z = local / (r * r);
    return x >= lo && x < hi && y >= lo && y < hi && z >= lo && z < hi;
}
