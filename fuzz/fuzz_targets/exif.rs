#![no_main]
//! An EXIF block alone, and inside a JPEG's APP1 segment through photo intake.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| instant3d_fuzz::targets::exif(data));
