//! Every limit on what a file from outside may ask of us, stated once. Share
//! files, weight files, COLMAP models, PLY, transforms.json and photos come
//! from strangers; each reader checks the sizes a file declares against these
//! limits (and against the bytes it actually has) *before* it allocates, and
//! a refusal is an [`Error::LimitExceeded`] naming the limit and the value.
//!
//! All arithmetic on declared sizes is done in `u64` (never `usize`, which is
//! 32 bits in wasm32), so the native build and the page refuse the same files.
//! The figures are sized for the tab: a wasm32 instance addresses 4 GiB and
//! the fuzzers stand in for it with a 3.5 GiB cap.

use crate::error::{Error, Result};

/// Pixels of a photo as its header declares them (width x height), checked
/// before decoding: 100 MP is above any phone or DSLR (a 61 MP full-frame
/// sensor, a 108 MP phone bins to 12 MP by default) and decodes to 400 MB of RGBA.
pub const MAX_PHOTO_PIXELS: u64 = 100_000_000;
/// Longest side of a photo in pixels (a panorama may be long and thin).
pub const MAX_PHOTO_SIDE: u64 = 65_535;
/// Bytes the image decoder may allocate for one photo (RGBA8 of 100 MP plus
/// the decoder's own buffers); also below what a tab's worker can address.
pub const MAX_PHOTO_DECODE_BYTES: u64 = 512 << 20;

/// Parameters of a radiance field (hash table plus both MLPs), in f32s. The
/// default field has 3.3 M; 2^24 entries on 8 hashed levels is 268 M (1 GiB,
/// 3 GiB with Adam), the most a tab could train.
pub const MAX_FIELD_PARAMS: u64 = 1 << 28;
/// Cells of the occupancy grid, over all cascades (the page uses 3 x 128^3).
pub const MAX_OCCUPANCY_CELLS: u64 = 1 << 27;
/// Smallest march step, unit-cube units: 2^-12 puts 7 k steps along the
/// unit cube's diagonal, 16 times finer than instant-ngp's sqrt(3)/1024.
pub const MIN_MARCH_STEP: f64 = 1.0 / 4096.0;
/// Iterations of one ray's march, empty-space skips included, so that no
/// setting (many cascades, a step that no longer moves `t`) makes it endless.
pub const MAX_MARCH_ITERATIONS: u64 = 1 << 16;
/// Samples one ray may take (instant-ngp: 1024).
pub const MAX_SAMPLES_PER_RAY: u64 = 16_384;

/// Entries of a share file (ZIP) and bytes of its manifest.
pub const MAX_SHARE_ENTRIES: u64 = 64;
pub const MAX_MANIFEST_BYTES: u64 = 16 << 20;
/// Cameras, images and 3D points of one model (COLMAP, share file).
pub const MAX_CAMERAS: u64 = 100_000;
pub const MAX_IMAGES: u64 = 100_000;
pub const MAX_POINTS: u64 = 20_000_000;
/// Keypoints of one image (SIFT at 1600 px finds under 20 k).
pub const MAX_KEYPOINTS_PER_IMAGE: u64 = 1_000_000;
/// Observations in one point's track.
pub const MAX_TRACK_LENGTH: u64 = 100_000;
/// Frames of a transforms.json.
pub const MAX_FRAMES: u64 = 100_000;
/// Vertices of a PLY file.
pub const MAX_PLY_VERTICES: u64 = 50_000_000;
/// Camera frusta the viewer draws dotted; beyond this each camera is one dot,
/// so a model of 500 k images cannot become 130 M dots (3 GB).
pub const MAX_DRAWN_FRUSTA: u64 = 2_000;

/// `Ok` when `value <= max`, else the refusal naming `limit`.
pub fn at_most(file: &str, limit: &'static str, value: u64, max: u64) -> Result<()> {
    if value <= max {
        Ok(())
    } else {
        Err(Error::LimitExceeded { file: file.to_string(), limit, value, max })
    }
}

/// `a * b` in u64, saturating (a saturated product is refused by any limit).
pub fn product(a: u64, b: u64) -> u64 {
    a.saturating_mul(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refusal_names_the_limit_the_value_and_the_file() {
        assert!(at_most("a.png", "photo pixels", MAX_PHOTO_PIXELS, MAX_PHOTO_PIXELS).is_ok());
        let err = at_most("a.png", "photo pixels", 900_000_000, MAX_PHOTO_PIXELS).unwrap_err();
        assert_eq!(err.kind(), "limit-exceeded");
        let text = err.to_string();
        assert!(
            text.contains("a.png")
                && text.contains("photo pixels")
                && text.contains("900000000")
                && text.contains("100000000"),
            "{text}"
        );
        assert_eq!(product(u64::MAX, 2), u64::MAX);
    }
}
