#![no_main]
//! cameras.bin, images.bin, points3D.bin as one input (u32 lengths first).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let [cameras, images, points] = instant3d_fuzz::split_by_lengths::<3>(data);
    if let Ok(recon) = instant3d::io::colmap::read_binary(cameras, images, points) {
        let _ = instant3d::view::model::model_cloud(&recon, None);
        let _ = instant3d::io::colmap::write_binary(&recon);
    }
});
