#![no_main]
//! Photo intake: JPEG, PNG, PNM bytes to the working copy (a small one, so
//! that the fuzzer spends its time in the decoders).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let options = instant3d::io::image::IntakeOptions { max_side_px: 64 };
    let _ = instant3d::io::image::intake("fuzz.jpg", data, &options);
});
