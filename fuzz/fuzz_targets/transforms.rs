#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(dataset) = instant3d::io::transforms_json::read_transforms_json(
        "transforms.json",
        text,
        Some((64, 48)),
    ) {
        let recon = instant3d::io::transforms_json::reconstruction_from_transforms(&dataset, "");
        let _ = instant3d::view::model::model_cloud(&recon, None);
    }
});
