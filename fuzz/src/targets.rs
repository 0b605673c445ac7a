//! The fuzz targets' bodies as plain functions, one per reader of outside
//! bytes. Shared by the libFuzzer binaries in `fuzz/fuzz_targets/` and by the
//! main crate's stable replay (`tests/fuzz_replay.rs`, which includes this
//! file by path), so it depends only on `instant3d` and `nalgebra`. Each
//! function must return for any input, never panic, within the memory cap.

/// Splits `data` into `N` parts at the first `N - 1` NUL bytes (the last
/// part takes the rest), so one input can be a three-file COLMAP model.
pub fn split<const N: usize>(data: &[u8]) -> [&[u8]; N] {
    let mut parts = [&data[..0]; N];
    let mut rest = data;
    for (i, part) in parts.iter_mut().enumerate() {
        if i + 1 == N {
            *part = rest;
            break;
        }
        match rest.iter().position(|b| *b == 0) {
            Some(at) => {
                *part = &rest[..at];
                rest = &rest[at + 1..];
            }
            None => {
                *part = rest;
                rest = &rest[rest.len()..];
            }
        }
    }
    parts
}

/// Splits `data` into `N` parts by little-endian u32 lengths at its start
/// (a binary model's files may hold NUL bytes anywhere).
pub fn split_by_lengths<const N: usize>(data: &[u8]) -> [&[u8]; N] {
    let mut parts = [&data[..0]; N];
    let header = 4 * (N - 1);
    if data.len() < header {
        return parts;
    }
    let mut rest = &data[header..];
    for (i, part) in parts.iter_mut().enumerate() {
        if i + 1 == N {
            *part = rest;
            break;
        }
        let len = u32::from_le_bytes([data[4 * i], data[4 * i + 1], data[4 * i + 2], data[4 * i + 3]]) as usize;
        let len = len.min(rest.len());
        *part = &rest[..len];
        rest = &rest[len..];
    }
    parts
}

/// Joins parts the way [`split_by_lengths`] reads them (for seed corpora).
pub fn join_by_lengths(parts: &[&[u8]]) -> Vec<u8> {
    let mut out = Vec::new();
    for part in &parts[..parts.len() - 1] {
        out.extend_from_slice(&(part.len() as u32).to_le_bytes());
    }
    for part in parts {
        out.extend_from_slice(part);
    }
    out
}

/// A tiny 8 x 8 view, as the page renders an opened field at once.
fn tiny_view() -> (instant3d::geometry::Camera, instant3d::geometry::Rigid3) {
    let camera = instant3d::geometry::Camera::pinhole(8.0, 8.0, 4.0, 4.0, 8, 8);
    let pose = instant3d::geometry::Rigid3::from_wxyz([1.0, 0.0, 0.0, 0.0], nalgebra::Vector3::new(0.0, 0.0, 4.0));
    (camera, pose)
}

/// A share file from a stranger: open it, and render a tiny view of its field as the page does.
pub fn share(data: &[u8]) {
    let mut session = instant3d::session::Session::new();
    if let Ok(opened) = session.open_share("fuzz.instant3d", data) {
        let _ = session.export_ply();
        if let Some(model) = opened.radiance {
            let (camera, pose) = tiny_view();
            let _ = model.render(&camera, &pose, 8, 8, [0.0; 3], 1);
        }
        if let Some(model) = session.model() {
            let _ = instant3d::view::model::model_cloud(&model.recon, None);
        }
    }
}

/// A weight file alone: decode it and render a tiny view (march settings must end).
pub fn weights(data: &[u8]) {
    if let Ok(model) = instant3d::nerf::weights::decode(data) {
        let (camera, pose) = tiny_view();
        let _ = model.render(&camera, &pose, 8, 8, [0.0; 3], 1);
    }
}

/// cameras.bin, images.bin, points3D.bin as one input (u32 lengths first).
pub fn colmap_binary(data: &[u8]) {
    let [cameras, images, points] = split_by_lengths::<3>(data);
    if let Ok(recon) = instant3d::io::colmap::read_binary(cameras, images, points) {
        let _ = instant3d::view::model::model_cloud(&recon, None);
        let _ = instant3d::io::colmap::write_binary(&recon);
    }
}

/// cameras.txt, images.txt, points3D.txt as one input (split at NUL bytes).
pub fn colmap_text(data: &[u8]) {
    let [cameras, images, points] = split::<3>(data);
    let (Ok(cameras), Ok(images), Ok(points)) =
        (std::str::from_utf8(cameras), std::str::from_utf8(images), std::str::from_utf8(points))
    else {
        return;
    };
    if let Ok(recon) = instant3d::io::colmap::read_text(cameras, images, points) {
        let _ = instant3d::view::model::model_cloud(&recon, None);
    }
}

/// A PLY point cloud, ASCII or binary.
pub fn ply(data: &[u8]) {
    let _ = instant3d::io::ply::read_ply("fuzz.ply", data);
}

/// A transforms.json (photo sizes given, as when the photos are at hand).
pub fn transforms(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(dataset) = instant3d::io::transforms_json::read_transforms_json("transforms.json", text, Some((64, 48))) {
        let recon = instant3d::io::transforms_json::reconstruction_from_transforms(&dataset, "");
        let _ = instant3d::view::model::model_cloud(&recon, None);
    }
}

/// The JSON parser; what it writes back, it must read again.
pub fn json(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(json) = instant3d::io::json::Json::parse(text) {
        let _ = instant3d::io::json::Json::parse(&json.to_pretty_string()).expect("what we write, we read");
    }
}

/// An EXIF block alone.
pub fn exif(data: &[u8]) {
    let _ = instant3d::io::exif::parse_exif(data);
}

/// A binary glTF (GLB) file.
pub fn glb(data: &[u8]) {
    let _ = instant3d::io::gltf::read_glb("fuzz.glb", data);
}

/// Photo intake: JPEG, PNG, PNM bytes to the working copy (a small one, so
/// that the fuzzer spends its time in the decoders).
pub fn image(data: &[u8]) {
    let options = instant3d::io::image::IntakeOptions { max_side_px: 64 };
    let _ = instant3d::io::image::intake("fuzz.jpg", data, &options);
}
