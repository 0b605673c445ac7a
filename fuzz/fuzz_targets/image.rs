#![no_main]
//! Photo intake: JPEG, PNG, PNM bytes to the working copy (a small one, so
//! that the fuzzer spends its time in the decoders).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| instant3d_fuzz::targets::image(data));
