//! Hostile inputs, shared by the native suite (`tests/hostile_inputs.rs`) and
//! the browser suite (`tests/web.rs`): each is a file a stranger could send,
//! made from a real file the project writes and then damaged the way issue 20
//! found, with the refusal it must get. The fuzz seed corpus is made from the
//! same valid files (see `write_fuzz_seeds` in `tests/hostile_inputs.rs`).
#![allow(dead_code)]

use instant3d::geometry::{Camera, Image, Keypoint, Point3D, Reconstruction, Rigid3, TrackElement};
use instant3d::io::colmap::write_binary;
use instant3d::io::json::Json;
use instant3d::io::zip::write_zip;
use instant3d::nerf::field::{Field, FieldOptions};
use instant3d::nerf::hash_grid::HashGridOptions;
use instant3d::nerf::occupancy::{OccupancyGrid, OccupancyOptions};
use instant3d::nerf::render::MarchOptions;
use instant3d::nerf::scene::SceneBox;
use instant3d::session::Session;
use nalgebra::{Vector2, Vector3};

/// What a case must get: an error of this kind whose message holds `words`.
pub struct Case {
    pub name: &'static str,
    pub kind: &'static str,
    pub words: &'static str,
    pub run: fn() -> instant3d::Result<()>,
}

/// A small model: two cameras, three images, points seen by all of them.
pub fn small_model() -> Reconstruction {
    let mut recon = Reconstruction::new();
    recon.cameras.insert(1, Camera::pinhole(50.0, 50.0, 32.0, 24.0, 64, 48));
    recon.cameras.insert(2, Camera::pinhole(60.0, 61.0, 32.0, 24.0, 64, 48));
    for id in 1..=3u32 {
        let keypoints = (0..4)
            .map(|k| Keypoint { xy: Vector2::new(10.0 + k as f64, 20.0), point3d_id: Some(k as u64 + 1) })
            .collect();
        let pose = Rigid3::from_wxyz([1.0, 0.0, 0.0, 0.0], Vector3::new(id as f64 * 0.3, 0.0, 4.0));
        recon.images.insert(
            id,
            Image { name: format!("photo_{id}.jpg"), camera_id: 1 + id % 2, cam_from_world: pose, keypoints },
        );
    }
    for k in 0..4u64 {
        let track = (1..=3).map(|id| TrackElement { image_id: id, point2d_idx: k as u32 }).collect();
        recon.points3d.insert(
            k + 1,
            Point3D { xyz: Vector3::new(k as f64 * 0.1, 0.2, 0.3), rgb: [200, 100, 50], error: 0.5, track },
        );
    }
    recon.check().expect("the small model is whole");
    recon
}

/// A tiny field's weight file (about 35 KB): 2 levels, 2^8 entries, 8^3 occupancy.
pub fn tiny_weights() -> Vec<u8> {
    tiny_weights_marching(&MarchOptions { step: 0.05, ..Default::default() })
}

/// [`tiny_weights`] with a near distance and scene contraction (version 3).
pub fn tiny_weights_near() -> Vec<u8> {
    tiny_weights_marching(&MarchOptions {
        step: 0.05,
        near: 0.04,
        contraction: Some(instant3d::nerf::render::Contraction { inner_half: 0.125 }),
        ..Default::default()
    })
}

fn tiny_weights_marching(march: &MarchOptions) -> Vec<u8> {
    let field_options = FieldOptions {
        grid: HashGridOptions { levels: 2, log2_table_size: 8, base_resolution: 2, finest_resolution: 4 },
        seed: 7,
    };
    let field = Field::new(&field_options).unwrap();
    let occupancy = OccupancyGrid::new(&OccupancyOptions { resolution: 8, ..Default::default() }).unwrap();
    let scene = SceneBox::new(Vector3::zeros(), 4.0).unwrap();
    instant3d::nerf::weights::encode(&field, &field_options, &occupancy, march, &scene, 3)
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// A weight file with u32 header words replaced (byte offset, value), its checksum made good again.
pub fn patched_weights(patches: &[(usize, u32)]) -> Vec<u8> {
    let mut bytes = tiny_weights();
    for (at, value) in patches {
        bytes[*at..*at + 4].copy_from_slice(&value.to_le_bytes());
    }
    let body = bytes.len() - 8;
    let sum = fnv1a(&bytes[..body]);
    bytes[body..].copy_from_slice(&sum.to_le_bytes());
    bytes
}

/// Byte offsets of the weight file's header words (see `nerf::weights`).
pub mod at {
    pub const LEVELS: usize = 12;
    pub const LOG2_TABLE: usize = 16;
    pub const BASE_RES: usize = 20;
    pub const FINEST_RES: usize = 24;
    pub const OCC_RES: usize = 36;
    pub const CASCADES: usize = 40;
    pub const STEP: usize = 52;
    pub const MAX_SAMPLES: usize = 56;
}

/// A share file as `Session::export_share` writes it, from these parts.
pub fn share_file(cameras: Vec<u8>, images: Vec<u8>, points: Vec<u8>, weights: Option<Vec<u8>>) -> Vec<u8> {
    let manifest = Json::object([
        ("format", Json::String("instant3d-share".into())),
        ("version", Json::Number(1.0)),
        ("radiance", Json::Bool(weights.is_some())),
        ("radiance_settings", Json::String("cpu".into())),
        ("unregistered", Json::Array(vec![])),
    ]);
    let mut files = vec![
        ("instant3d-share.json".to_string(), manifest.to_pretty_string().into_bytes()),
        ("sparse/0/cameras.bin".to_string(), cameras),
        ("sparse/0/images.bin".to_string(), images),
        ("sparse/0/points3D.bin".to_string(), points),
    ];
    if let Some(w) = weights {
        files.push(("radiance.i3dnerf".to_string(), w));
    }
    write_zip(&files).unwrap()
}

pub fn good_share_file() -> Vec<u8> {
    let m = write_binary(&small_model()).unwrap();
    share_file(m.cameras, m.images, m.points3d, Some(tiny_weights()))
}

fn open_share(bytes: &[u8]) -> instant3d::Result<()> {
    Session::new().open_share("stranger.instant3d", bytes).map(|_| ())
}

fn render_weights(bytes: &[u8]) -> instant3d::Result<()> {
    let model = instant3d::nerf::weights::decode(bytes)?;
    let camera = Camera::pinhole(8.0, 8.0, 4.0, 4.0, 8, 8);
    model
        .render(&camera, &Rigid3::from_wxyz([1.0, 0.0, 0.0, 0.0], Vector3::new(0.0, 0.0, 4.0)), 8, 8, [0.0; 3], 1)
        .map(|_| ())
}

/// images.bin with one image's record bytes changed by `edit` (the record
/// starts at byte 8: id u32, qw qx qy qz tx ty tz f64, camera id u32, name).
fn images_bin_with(edit: impl Fn(&mut Vec<u8>)) -> Vec<u8> {
    let mut m = write_binary(&small_model()).unwrap();
    edit(&mut m.images);
    m.images
}

fn colmap_binary_with_images(images: Vec<u8>) -> instant3d::Result<()> {
    let m = write_binary(&small_model()).unwrap();
    instant3d::io::colmap::read_binary(&m.cameras, &images, &m.points3d).map(|_| ())
}

/// A real PNG of the project's (an 8x8 grey square) with its IHDR size changed.
pub fn png_claiming(width: u32, height: u32) -> Vec<u8> {
    let mut bytes = Vec::new();
    image::DynamicImage::new_luma8(8, 8)
        .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .unwrap();
    // signature 8 | length 4 | "IHDR" 4 | width 4 | height 4 ... | crc over "IHDR" + 13 bytes
    bytes[16..20].copy_from_slice(&width.to_be_bytes());
    bytes[20..24].copy_from_slice(&height.to_be_bytes());
    let crc = instant3d::io::zip::crc32(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    bytes
}

/// A real JPEG (16x16) whose frame header says `width` x `height`.
pub fn jpeg_claiming(width: u16, height: u16) -> Vec<u8> {
    let mut bytes = Vec::new();
    image::DynamicImage::new_rgb8(16, 16)
        .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Jpeg)
        .unwrap();
    let sof = bytes.windows(2).position(|w| w == [0xFF, 0xC0]).expect("a baseline frame header");
    // FF C0 | length 2 | precision 1 | height 2 | width 2
    bytes[sof + 5..sof + 7].copy_from_slice(&height.to_be_bytes());
    bytes[sof + 7..sof + 9].copy_from_slice(&width.to_be_bytes());
    bytes
}

pub fn transforms_json(cx: &str) -> String {
    format!(
        r#"{{"fl_x": 50, "fl_y": 50, "cx": {cx}, "cy": 24, "w": 64, "h": 48, "frames": [{{"file_path": "a.png", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}]}}"#
    )
}

pub const CASES: &[Case] = &[
    Case {
        name: "weights: 32 levels of 2^24 entries in 37 KB",
        kind: "limit-exceeded",
        words: "table parameters",
        run: || {
            render_weights(&patched_weights(&[
                (at::LEVELS, 32),
                (at::LOG2_TABLE, 24),
                (at::BASE_RES, 256),
                (at::FINEST_RES, 4096),
            ]))
        },
    },
    Case {
        name: "weights: 8 levels of 2^24 entries (within the limit) in 37 KB",
        kind: "corrupt-file",
        words: "only",
        run: || {
            render_weights(&patched_weights(&[
                (at::LEVELS, 8),
                (at::LOG2_TABLE, 24),
                (at::BASE_RES, 256),
                (at::FINEST_RES, 4096),
            ]))
        },
    },
    Case {
        name: "weights: finest resolution 2047 (wraps (N+1)^3 on 32 bits)",
        kind: "corrupt-file",
        words: "only",
        run: || {
            render_weights(&patched_weights(&[
                (at::LEVELS, 2),
                (at::LOG2_TABLE, 24),
                (at::BASE_RES, 2047),
                (at::FINEST_RES, 2047),
            ]))
        },
    },
    Case {
        name: "weights: occupancy 512^3 x 8 cascades",
        kind: "limit-exceeded",
        words: "occupancy cells",
        run: || render_weights(&patched_weights(&[(at::OCC_RES, 512), (at::CASCADES, 8)])),
    },
    Case {
        name: "weights: march step 1e-30",
        kind: "corrupt-file",
        words: "smallest march step",
        run: || render_weights(&patched_weights(&[(at::STEP, 1e-30f32.to_bits())])),
    },
    Case {
        name: "weights: march step 1e-6",
        kind: "corrupt-file",
        words: "smallest march step",
        run: || render_weights(&patched_weights(&[(at::STEP, 1e-6f32.to_bits())])),
    },
    Case {
        name: "weights: u32::MAX samples per ray",
        kind: "limit-exceeded",
        words: "samples per ray",
        run: || render_weights(&patched_weights(&[(at::MAX_SAMPLES, u32::MAX)])),
    },
    Case {
        name: "weights: a NaN in the hash table",
        kind: "corrupt-file",
        words: "not a finite number",
        run: || {
            let mut w = tiny_weights();
            let table_at = 112 + 8; // header, then the table's u64 count
            w[table_at..table_at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
            let body = w.len() - 8;
            let sum = fnv1a(&w[..body]);
            w[body..].copy_from_slice(&sum.to_le_bytes());
            render_weights(&w)
        },
    },
    Case {
        name: "share: weights with a 2^24 table inside",
        kind: "limit-exceeded",
        words: "table parameters",
        run: || {
            let m = write_binary(&small_model()).unwrap();
            open_share(&share_file(
                m.cameras,
                m.images,
                m.points3d,
                Some(patched_weights(&[
                    (at::LEVELS, 32),
                    (at::LOG2_TABLE, 24),
                    (at::BASE_RES, 256),
                    (at::FINEST_RES, 4096),
                ])),
            ))
        },
    },
    Case {
        name: "share: 500k images of one letter each",
        kind: "limit-exceeded",
        words: "images",
        run: || {
            let m = write_binary(&small_model()).unwrap();
            // count, then records of id, quaternion, translation, camera 1, "a\0", no keypoints.
            let n = 500_000u64;
            let mut images = n.to_le_bytes().to_vec();
            for id in 0..n as u32 {
                images.extend_from_slice(&id.to_le_bytes());
                for v in [1.0f64, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] {
                    images.extend_from_slice(&v.to_le_bytes());
                }
                images.extend_from_slice(&1u32.to_le_bytes());
                images.extend_from_slice(b"a\0");
                images.extend_from_slice(&0u64.to_le_bytes());
            }
            open_share(&share_file(m.cameras, images, m.points3d, None))
        },
    },
    Case {
        name: "share: a damaged file says nothing about cameras",
        kind: "corrupt-file",
        words: "fresh copy",
        run: || {
            let mut bytes = good_share_file();
            let n = bytes.len();
            bytes[n / 2] ^= 0x55;
            open_share(&bytes)
        },
    },
    Case {
        name: "share: a zero quaternion inside",
        kind: "corrupt-file",
        words: "quaternion",
        run: || {
            let m = write_binary(&small_model()).unwrap();
            let mut images = m.images.clone();
            images[12..20].copy_from_slice(&0f64.to_le_bytes());
            open_share(&share_file(m.cameras, images, m.points3d, None))
        },
    },
    Case {
        name: "colmap binary: zero quaternion",
        kind: "corrupt-file",
        words: "quaternion",
        run: || colmap_binary_with_images(images_bin_with(|b| b[12..20].copy_from_slice(&0f64.to_le_bytes()))),
    },
    Case {
        name: "colmap binary: NaN translation",
        kind: "corrupt-file",
        words: "finite",
        run: || colmap_binary_with_images(images_bin_with(|b| b[44..52].copy_from_slice(&f64::NAN.to_le_bytes()))),
    },
    Case {
        name: "colmap binary: image of a missing camera",
        kind: "corrupt-file",
        words: "does not exist",
        run: || colmap_binary_with_images(images_bin_with(|b| b[68..72].copy_from_slice(&99u32.to_le_bytes()))),
    },
    Case {
        name: "colmap binary: NaN point",
        kind: "corrupt-file",
        words: "finite",
        run: || {
            let mut m = write_binary(&small_model()).unwrap();
            m.points3d[16..24].copy_from_slice(&f64::NAN.to_le_bytes());
            instant3d::io::colmap::read_binary(&m.cameras, &m.images, &m.points3d).map(|_| ())
        },
    },
    Case {
        name: "colmap binary: 200k images declared in 14 MB",
        kind: "limit-exceeded",
        words: "images",
        run: || {
            let mut images = 200_000u64.to_le_bytes().to_vec();
            images.resize(8 + 200_000 * 69, 0);
            colmap_binary_with_images(images)
        },
    },
    Case {
        name: "colmap text: the word nan",
        kind: "corrupt-file",
        words: "not a finite number",
        run: || {
            let t = instant3d::io::colmap::write_text(&small_model()).unwrap();
            instant3d::io::colmap::read_text(&t.cameras, &t.images, &t.points3d.replacen(" 0.2 ", " nan ", 1))
                .map(|_| ())
        },
    },
    Case {
        name: "colmap text: the word inf",
        kind: "corrupt-file",
        words: "not a finite number",
        run: || {
            let t = instant3d::io::colmap::write_text(&small_model()).unwrap();
            instant3d::io::colmap::read_text(&t.cameras.replacen(" 50 ", " inf ", 1), &t.images, &t.points3d)
                .map(|_| ())
        },
    },
    Case {
        name: "colmap text: dangling track",
        kind: "corrupt-file",
        words: "does not link back",
        run: || {
            let t = instant3d::io::colmap::write_text(&small_model()).unwrap();
            instant3d::io::colmap::read_text(&t.cameras, &t.images, &format!("{}77 0 0 0 1 2 3 0.5 3 9\n", t.points3d))
                .map(|_| ())
        },
    },
    Case {
        name: "transforms.json: cx = 1e999",
        kind: "corrupt-file",
        words: "finite",
        run: || {
            instant3d::io::transforms_json::read_transforms_json("transforms.json", &transforms_json("1e999"), None)
                .map(|_| ())
        },
    },
    Case {
        name: "glb: a JSON chunk length that wraps 32 bits",
        kind: "corrupt-file",
        words: "JSON chunk",
        run: || {
            let mut glb = b"glTF".to_vec();
            glb.extend_from_slice(&2u32.to_le_bytes());
            glb.extend_from_slice(&28u32.to_le_bytes());
            glb.extend_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
            glb.extend_from_slice(b"JSON");
            glb.extend_from_slice(b"{}      ");
            instant3d::io::gltf::read_glb("model.glb", &glb).map(|_| ())
        },
    },
    Case {
        name: "ply: 2^40 vertices declared",
        kind: "limit-exceeded",
        words: "PLY vertices",
        run: || {
            instant3d::io::ply::read_ply("cloud.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 1099511627776\nproperty float x\nproperty float y\nproperty float z\nend_header\n").map(|_| ())
        },
    },
    Case {
        name: "ply: a NaN position",
        kind: "corrupt-file",
        words: "finite",
        run: || {
            instant3d::io::ply::read_ply("cloud.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\nnan 0 0\n").map(|_| ())
        },
    },
    Case {
        name: "photo: a PNG saying 30000 x 30000",
        kind: "limit-exceeded",
        words: "photo pixels",
        run: || instant3d::io::image::decode("big.png", &png_claiming(30_000, 30_000)).map(|_| ()),
    },
    Case {
        name: "photo: a JPEG saying 65535 x 65535",
        kind: "limit-exceeded",
        words: "photo pixels",
        run: || instant3d::io::image::decode("big.jpg", &jpeg_claiming(65_535, 65_535)).map(|_| ()),
    },
    Case {
        name: "photo: RGBA from the browser claiming 70000 x 70000",
        kind: "limit-exceeded",
        words: "pixels on a side",
        run: || {
            let decoded = instant3d::io::image::DecodedImage { width: 70_000, height: 70_000, rgba: vec![0; 16] };
            instant3d::io::image::intake_rgba("big.heic", decoded, &Default::default()).map(|_| ())
        },
    },
    Case {
        name: "photo: RGBA from the browser with its HEIC bytes, claiming 70000 x 70000",
        kind: "limit-exceeded",
        words: "pixels on a side",
        run: || {
            let decoded = instant3d::io::image::DecodedImage { width: 70_000, height: 70_000, rgba: vec![0; 16] };
            let original = b"\0\0\0\x18ftypheic\0\0\0\0mif1heic";
            instant3d::io::image::intake_browser_decoded("big.heic", decoded, original, &Default::default()).map(|_| ())
        },
    },
];
