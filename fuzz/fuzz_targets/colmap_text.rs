#![no_main]
//! cameras.txt, images.txt, points3D.txt as one input (split at NUL bytes).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let [cameras, images, points] = instant3d_fuzz::split::<3>(data);
    let (Ok(cameras), Ok(images), Ok(points)) = (
        std::str::from_utf8(cameras),
        std::str::from_utf8(images),
        std::str::from_utf8(points),
    ) else {
        return;
    };
    if let Ok(recon) = instant3d::io::colmap::read_text(cameras, images, points) {
        let _ = instant3d::view::model::model_cloud(&recon, None);
    }
});
