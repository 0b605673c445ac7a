// Prepended to the kernels that draw random numbers: Jarzynski and Olano's
// pcg4d, a hash of four words, keyed as src/rng.rs `counter_draw` keys it.
// CPU twin: src/rng.rs `pcg4d`, `counter_draw`, `unit_f32` (bit for bit).

fn pcg4d(key: vec4<u32>) -> vec4<u32> {
    var v = key * 1664525u + 1013904223u;
    v.x += v.y * v.w;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    v.w += v.y * v.z;
    v ^= v >> vec4<u32>(16u);
    v.x += v.y * v.w;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    v.w += v.y * v.z;
    return v;
}

// seed: (low word, high word) of the trainer's 64-bit seed.
fn counter_draw(seed: vec2<u32>, stream: u32, index: u32, counter: u32) -> vec4<u32> {
    return pcg4d(vec4<u32>(index, counter, seed.x + stream * 0x9E3779B9u, seed.y));
}

fn unit_f32(x: u32) -> f32 {
    return f32(x >> 8u) * (1.0 / 16777216.0);
}
