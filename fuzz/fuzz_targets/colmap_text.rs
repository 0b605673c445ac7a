#![no_main]
//! cameras.txt, images.txt, points3D.txt as one input (split at NUL bytes).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| instant3d_fuzz::targets::colmap_text(data));
