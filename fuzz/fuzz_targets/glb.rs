#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = instant3d::io::gltf::read_glb("fuzz.glb", data);
});
