#![no_main]
//! A weight file alone: decode it and render a tiny view (march settings must end).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = instant3d::nerf::weights::decode(data) {
        let camera = instant3d::geometry::Camera::pinhole(8.0, 8.0, 4.0, 4.0, 8, 8);
        let pose = instant3d::geometry::Rigid3::from_wxyz(
            [1.0, 0.0, 0.0, 0.0],
            nalgebra::Vector3::new(0.0, 0.0, 4.0),
        );
        let _ = model.render(&camera, &pose, 8, 8, [0.0; 3], 1);
    }
});
