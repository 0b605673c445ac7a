//! Files from strangers (issue 20): every case in `common/hostile.rs` gets
//! its refusal, naming the limit or the damage, within bounded time and
//! memory; the CLI reports a run where nothing registers and photos whose
//! names a model cannot hold; the viewer draws a huge model in bounded dots.
//! The same cases run in the browser suite (`tests/web.rs`).

#[path = "common/hostile.rs"]
mod hostile;

use std::time::{Duration, Instant};

use hostile::CASES;

/// The process's peak resident memory so far (Linux), in bytes.
fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    Some(line.split_whitespace().nth(1)?.parse::<u64>().ok()? * 1024)
}

/// Far below what any case asked for before the limits (4 GiB to 16.8 GB),
/// and above what the largest honest case here holds (the 37 MB share file
/// and its zip, a few copies).
const PEAK_RSS_LIMIT: u64 = 1 << 30;

#[test]
fn every_hostile_input_is_refused_by_name_in_bounded_time_and_memory() {
    let mut failures = Vec::new();
    for case in CASES {
        let started = Instant::now();
        let result = (case.run)();
        let took = started.elapsed();
        match result {
            Err(err) if err.kind() == case.kind && err.to_string().contains(case.words) => {
                let text = err.to_string();
                if case.kind != "limit-exceeded" && !case.name.starts_with("photo") && text.contains("from the camera")
                {
                    failures.push(format!(
                        "{}: a file that is not a photo is told to copy it from the camera: {text}",
                        case.name
                    ));
                }
            }
            Err(err) => failures.push(format!(
                "{}: wanted {} with {:?}, got {}: {err}",
                case.name,
                case.kind,
                case.words,
                err.kind()
            )),
            Ok(()) => failures.push(format!("{}: accepted", case.name)),
        }
        if took > Duration::from_secs(10) {
            failures.push(format!("{}: took {took:?}", case.name));
        }
    }
    if let Some(peak) = peak_rss_bytes() {
        assert!(peak < PEAK_RSS_LIMIT, "peak RSS {peak} bytes");
    }
    assert!(failures.is_empty(), "{} of {} cases failed:\n{}", failures.len(), CASES.len(), failures.join("\n"));
}

#[test]
fn the_valid_files_the_cases_start_from_are_read() {
    let mut session = instant3d::session::Session::new();
    let opened = session.open_share("friend.instant3d", &hostile::good_share_file()).unwrap();
    assert_eq!(session.model().unwrap().recon, hostile::small_model());
    assert!(opened.radiance.is_some());
    instant3d::nerf::weights::decode(&hostile::tiny_weights()).unwrap();
    assert!(instant3d::nerf::weights::decode(&hostile::tiny_weights_near()).unwrap().march.near > 0.0);
    assert!(instant3d::io::image::decode("small.png", &hostile::png_claiming(8, 8)).is_ok());
    assert!(instant3d::io::transforms_json::read_transforms_json(
        "transforms.json",
        &hostile::transforms_json("32"),
        None
    )
    .is_ok());
    // A photo at the limit's edge is not refused for its size.
    assert!(instant3d::io::image::check_photo_size("wide.jpg", 20_000, 5_000).is_ok());
    assert_eq!(instant3d::io::image::check_photo_size("wide.jpg", 20_000, 5_001).unwrap_err().kind(), "limit-exceeded");
}

#[test]
fn table_sizes_are_worked_out_the_same_on_32_and_64_bits() {
    use instant3d::nerf::hash_grid::HashGridOptions;
    // N = 2047: (N + 1)^3 = 2^33 vertices, which wrapped to 0 in a 32-bit usize
    // and made a "dense" level of no entries; it is a hashed level of 2^24.
    let options = HashGridOptions { levels: 2, log2_table_size: 24, base_resolution: 2047, finest_resolution: 2047 };
    assert_eq!(options.table_params(), 2 * 2 * (1 << 24));
    let default = HashGridOptions::default();
    assert_eq!(
        default.table_params() as usize,
        instant3d::nerf::hash_grid::HashGrid::new(&default, 1).unwrap().table.len()
    );
}

#[test]
fn a_huge_model_is_drawn_with_one_dot_a_camera() {
    let mut recon = hostile::small_model();
    let template = recon.images[&1].clone();
    for id in 10..5_010u32 {
        recon.images.insert(id, instant3d::geometry::Image { keypoints: vec![], ..template.clone() });
    }
    let (cloud, _) = instant3d::view::model_cloud(&recon, Some(10));
    let few = instant3d::view::model_cloud(&hostile::small_model(), None).0.len();
    assert!(few > 3 * 100, "three frusta of dotted lines: {few}");
    assert!(cloud.len() < 5_003 + 1_000, "{} dots for 5003 cameras", cloud.len());
}

fn scratch_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("instant3d-hostile-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn reconstruct_with_nothing_registered_still_writes_every_photos_reason() {
    use std::os::unix::ffi::OsStrExt;
    let photos = scratch_dir("photos");
    let out = scratch_dir("out");
    let grey = |path: std::path::PathBuf| image::DynamicImage::new_luma8(96, 64).save(path).unwrap();
    grey(photos.join("flat_1.png"));
    grey(photos.join("flat_2.png"));
    grey(photos.join("with space.png"));
    grey(photos.join(std::ffi::OsStr::from_bytes(b"bad\xffname.png")));
    std::fs::write(photos.join("notes.png"), b"not a photo").unwrap();
    let args = ["instant3d", "reconstruct", photos.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "1"];
    let err = instant3d::cli::run_from(args).unwrap_err();
    assert_eq!(instant3d::cli::exit_code(&err), 2, "{err}");
    assert!(err.to_string().contains("no photo could be placed") && err.to_string().contains("report.json"), "{err}");
    let report = instant3d::io::json::Json::parse(
        &std::fs::read_to_string(out.join("report.json")).expect("report.json is written"),
    )
    .unwrap();
    let reasons: Vec<(String, String)> = ["unregistered", "skipped"]
        .iter()
        .flat_map(|key| report.get(key).and_then(|v| v.as_array()).unwrap_or_default().to_vec())
        .map(|item| {
            (
                item.get("image").unwrap().as_str().unwrap().to_string(),
                item.get("reason").unwrap().as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert_eq!(reasons.len(), 5, "{reasons:?}");
    let reason_of =
        |start: &str| reasons.iter().find(|(n, _)| n.starts_with(start)).map(|(_, r)| r.clone()).unwrap_or_default();
    assert!(reason_of("with space").contains("space"), "{reasons:?}");
    assert!(reason_of("bad").contains("UTF-8"), "{reasons:?}");
    assert!(!reason_of("flat_1").is_empty() && !reason_of("notes").is_empty(), "{reasons:?}");
    std::fs::remove_dir_all(&photos).ok();
    std::fs::remove_dir_all(&out).ok();
}

/// Writes the fuzz seed corpus (fuzz/corpus/<target>/) from files the
/// project makes. Run by hand when a format changes:
/// `cargo test --test hostile_inputs -- --ignored write_fuzz_seeds`.
#[test]
#[ignore]
fn write_fuzz_seeds() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    let put = |target: &str, name: &str, bytes: &[u8]| {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), bytes).unwrap();
    };
    let recon = hostile::small_model();
    let binary = instant3d::io::colmap::write_binary(&recon).unwrap();
    let text = instant3d::io::colmap::write_text(&recon).unwrap();
    put("share", "small.instant3d", &hostile::good_share_file());
    put(
        "share",
        "no-field.instant3d",
        &hostile::share_file(binary.cameras.clone(), binary.images.clone(), binary.points3d.clone(), None),
    );
    put("weights", "tiny.i3dnerf", &hostile::tiny_weights());
    put("weights", "tiny-near.i3dnerf", &hostile::tiny_weights_near());
    let mut joined = Vec::new();
    for part in [&binary.cameras, &binary.images, &binary.points3d] {
        joined.extend_from_slice(&(part.len() as u32).to_le_bytes()[..]);
    }
    joined.truncate(8);
    joined.extend_from_slice(&binary.cameras);
    joined.extend_from_slice(&binary.images);
    joined.extend_from_slice(&binary.points3d);
    put("colmap_binary", "small.bin3", &joined);
    put("colmap_text", "small.txt3", format!("{}\0{}\0{}", text.cameras, text.images, text.points3d).as_bytes());
    let points = instant3d::io::ply::points_of(&recon);
    put("ply", "points.ply", &instant3d::io::ply::write_ply(&points));
    put("ply", "ascii.ply", b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n0 0 0 255 0 0\n1 2 3 0 255 0\n");
    let transforms = instant3d::io::transforms_json::write_transforms_json(&recon, "images/").unwrap();
    put("transforms", "transforms.json", transforms.as_bytes());
    put("transforms", "synthetic.json", hostile::transforms_json("32").as_bytes());
    put("json", "transforms.json", transforms.as_bytes());
    put("json", "manifest.json", br#"{"format": "instant3d-share", "version": 1, "unregistered": [{"image": "a.jpg", "reason": "too few matches"}], "x": [1e-5, -2.5E3, null, true, "\u00e9\n"]}"#);
    let glb_points: Vec<instant3d::io::ply::OrientedPoint> = points
        .iter()
        .map(|p| instant3d::io::ply::OrientedPoint { xyz: p.xyz, normal: [0.0, 0.0, 1.0], rgb: p.rgb })
        .collect();
    put("glb", "points.glb", &instant3d::io::gltf::write_glb_points(&glb_points, &[]).unwrap());
    let mut png = Vec::new();
    image::DynamicImage::new_rgb8(24, 16)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    put("image", "small.png", &png);
    let mut jpeg = Vec::new();
    let gradient = image::RgbImage::from_fn(24, 16, |x, y| image::Rgb([(x * 10) as u8, (y * 15) as u8, 128]));
    image::DynamicImage::ImageRgb8(gradient)
        .write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg)
        .unwrap();
    put("image", "small.jpg", &jpeg);
    put("image", "small.pgm", b"P5\n4 2\n255\n\x00\x40\x80\xff\x10\x20\x30\x40");
    // EXIF: the TIFF block a JPEG's APP1 carries, as the intake tests make it.
    put("exif", "orientation.tiff", &exif_block());

    // The page test's share files (tests/e2e/hostile.test.mjs): one good, the rest hostile.
    let e2e = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/e2e/hostile");
    std::fs::create_dir_all(&e2e).unwrap();
    let with_weights = |weights: Vec<u8>| {
        hostile::share_file(binary.cameras.clone(), binary.images.clone(), binary.points3d.clone(), Some(weights))
    };
    use hostile::at;
    let mut zero_q = binary.images.clone();
    zero_q[12..20].copy_from_slice(&0f64.to_le_bytes());
    let mut damaged = hostile::good_share_file();
    let middle = damaged.len() / 2;
    damaged[middle] ^= 0x55;
    for (name, bytes) in [
        ("good.instant3d", hostile::good_share_file()),
        (
            "table-2-24.instant3d",
            with_weights(hostile::patched_weights(&[
                (at::LEVELS, 32),
                (at::LOG2_TABLE, 24),
                (at::BASE_RES, 256),
                (at::FINEST_RES, 4096),
            ])),
        ),
        ("march-step-1e-30.instant3d", with_weights(hostile::patched_weights(&[(at::STEP, 1e-30f32.to_bits())]))),
        ("samples-u32-max.instant3d", with_weights(hostile::patched_weights(&[(at::MAX_SAMPLES, u32::MAX)]))),
        (
            "zero-quaternion.instant3d",
            hostile::share_file(binary.cameras.clone(), zero_q, binary.points3d.clone(), None),
        ),
        ("damaged.instant3d", damaged),
    ] {
        std::fs::write(e2e.join(name), bytes).unwrap();
    }
}

/// A little-endian TIFF block with Orientation = 6, Make, Model and a focal length.
fn exif_block() -> Vec<u8> {
    let mut out = b"II*\0".to_vec();
    out.extend_from_slice(&8u32.to_le_bytes());
    let entries: [(u16, u16, u32, u32); 3] = [
        (0x0112, 3, 1, 6),
        (0x010F, 2, 4, u32::from_le_bytes(*b"Cam\0")),
        (0x0110, 2, 4, u32::from_le_bytes(*b"X10\0")),
    ];
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for (tag, kind, count, value) in entries {
        out.extend_from_slice(&tag.to_le_bytes());
        out.extend_from_slice(&kind.to_le_bytes());
        out.extend_from_slice(&count.to_le_bytes());
        out.extend_from_slice(&value.to_le_bytes());
    }
    out.extend_from_slice(&0u32.to_le_bytes());
    out
}
