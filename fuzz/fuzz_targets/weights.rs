#![no_main]
//! A weight file alone: decode it and render a tiny view (march settings must end).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| instant3d_fuzz::targets::weights(data));
