#![no_main]
//! cameras.bin, images.bin, points3D.bin as one input (u32 lengths first).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| instant3d_fuzz::targets::colmap_binary(data));
