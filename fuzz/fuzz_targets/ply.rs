#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = instant3d::io::ply::read_ply("fuzz.ply", data);
});
