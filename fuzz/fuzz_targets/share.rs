#![no_main]
//! A share file from a stranger: open it, and render a tiny view of its field as the page does.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| instant3d_fuzz::targets::share(data));
