#![no_main]
//! A share file from a stranger: open it, and render a tiny view of its field as the page does.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut session = instant3d::session::Session::new();
    if let Ok(opened) = session.open_share("fuzz.instant3d", data) {
        let _ = session.export_ply();
        if let Some(model) = opened.radiance {
            let camera = instant3d::geometry::Camera::pinhole(8.0, 8.0, 4.0, 4.0, 8, 8);
            let pose = instant3d::geometry::Rigid3::from_wxyz(
                [1.0, 0.0, 0.0, 0.0],
                nalgebra::Vector3::new(0.0, 0.0, 4.0),
            );
            let _ = model.render(&camera, &pose, 8, 8, [0.0; 3], 1);
        }
        if let Some(model) = session.model() {
            let _ = instant3d::view::model::model_cloud(&model.recon, None);
        }
    }
});
