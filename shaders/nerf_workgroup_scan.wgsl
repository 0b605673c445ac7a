// Prepended to the one-workgroup scans (256 invocations): an exclusive
// prefix sum of one u32 a lane (Hillis-Steele in workgroup memory).

var<workgroup> scan_sums: array<u32, 256>;

// (the sum of `own` over the lanes before this one, the sum over all).
// Called by the whole group, in uniform control flow.
fn workgroup_exclusive_scan(own: u32, lane: u32) -> vec2<u32> {
    scan_sums[lane] = own;
    workgroupBarrier();
    for (var width = 1u; width < 256u; width *= 2u) {
        var add = 0u;
        if (lane >= width) {
            add = scan_sums[lane - width];
        }
        workgroupBarrier();
        scan_sums[lane] += add;
        workgroupBarrier();
    }
    return vec2<u32>(scan_sums[lane] - own, scan_sums[255]);
}
