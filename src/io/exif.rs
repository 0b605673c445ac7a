//! EXIF: the few tags that say how a photo was taken (make, model,
//! orientation, focal lengths, focal-plane resolution), read from the TIFF
//! block that JPEG APP1 and PNG eXIf carry, and the focal length in pixels
//! worked out from them in the order the established tools use (OpenMVG,
//! Meshroom, COLMAP): the 35 mm-equivalent focal length scaled by the image
//! diagonal over the 35 mm frame's diagonal; else FocalLength with
//! FocalPlaneXResolution and its unit; else a prior of 1.2 x the longest
//! side, marked as a guess for bundle adjustment to refine.
//!
//! Hand-written (about 200 lines) rather than a dependency: we need eight
//! tags, and every read is bounds-checked so a broken block costs only its
//! tags, never the image.

/// Diagonal of a 36 x 24 mm frame.
const FULL_FRAME_DIAGONAL_MM: f64 = 43.266_615_305_567_87;
/// Plausible 35 mm-equivalent focal lengths: 8 mm (circular fisheye) to
/// 1200 mm (super-telephoto). Some cameras write 1 or 0 when they do not know.
const MIN_FOCAL_35MM: f64 = 8.0;
const MAX_FOCAL_35MM: f64 = 1200.0;
/// Plausible focal length over the longest image side: 0.2 is wider than
/// any rectilinear lens, 30 longer than any hand-held telephoto.
const MIN_FOCAL_OVER_SIDE: f64 = 0.2;
const MAX_FOCAL_OVER_SIDE: f64 = 30.0;
/// The no-EXIF prior, as COLMAP uses: focal = 1.2 x max(width, height).
pub const PRIOR_FOCAL_OVER_SIDE: f64 = 1.2;

/// Entries read per IFD at most, so a corrupt count cannot make us loop for long.
const MAX_ENTRIES_PER_IFD: usize = 1000;

/// The tags Instant3D reads. Each is `None` when absent or unreadable.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExifData {
    pub make: Option<String>,
    pub model: Option<String>,
    /// 1-8 as in the TIFF spec; 1 is upright.
    pub orientation: Option<u16>,
    pub focal_length_mm: Option<f64>,
    pub focal_length_35mm: Option<f64>,
    /// Pixels per resolution unit on the focal plane.
    pub focal_plane_x_resolution: Option<f64>,
    /// 1 none, 2 inch (the default), 3 cm, 4 mm, 5 micrometre.
    pub focal_plane_resolution_unit: Option<u16>,
    /// The image width the focal-plane resolution refers to.
    pub pixel_x_dimension: Option<u32>,
    pub pixel_y_dimension: Option<u32>,
}

#[derive(Clone, Copy)]
struct Tiff<'a> {
    bytes: &'a [u8],
    big_endian: bool,
}

impl Tiff<'_> {
    fn u16(&self, at: usize) -> Option<u16> {
        let b: [u8; 2] = self.bytes.get(at..at.checked_add(2)?)?.try_into().ok()?;
        Some(if self.big_endian { u16::from_be_bytes(b) } else { u16::from_le_bytes(b) })
    }
    fn u32(&self, at: usize) -> Option<u32> {
        let b: [u8; 4] = self.bytes.get(at..at.checked_add(4)?)?.try_into().ok()?;
        Some(if self.big_endian { u32::from_be_bytes(b) } else { u32::from_le_bytes(b) })
    }
}

/// One IFD entry: where its value lives and how to read it.
struct Entry {
    tag: u16,
    kind: u16,
    count: u32,
    /// Offset of the value in the TIFF block (inline or pointed to).
    value_at: usize,
}

fn type_size(kind: u16) -> Option<usize> {
    Some(match kind {
        1 | 2 | 6 | 7 => 1, // BYTE, ASCII, SBYTE, UNDEFINED
        3 | 8 => 2,         // SHORT, SSHORT
        4 | 9 | 11 => 4,    // LONG, SLONG, FLOAT
        5 | 10 | 12 => 8,   // RATIONAL, SRATIONAL, DOUBLE
        _ => return None,
    })
}

fn entries(tiff: Tiff, ifd_at: usize) -> Vec<Entry> {
    let Some(count) = tiff.u16(ifd_at) else { return Vec::new() };
    (0..(count as usize).min(MAX_ENTRIES_PER_IFD))
        .filter_map(|i| {
            let at = ifd_at + 2 + 12 * i;
            let (tag, kind, count) = (tiff.u16(at)?, tiff.u16(at + 2)?, tiff.u32(at + 4)?);
            let size = type_size(kind)?.checked_mul(count as usize)?;
            let value_at = if size <= 4 { at + 8 } else { tiff.u32(at + 8)? as usize };
            tiff.bytes.get(value_at..value_at.checked_add(size)?)?;
            Some(Entry { tag, kind, count, value_at })
        })
        .collect()
}

impl Entry {
    fn uint(&self, tiff: Tiff) -> Option<u32> {
        match self.kind {
            3 => tiff.u16(self.value_at).map(u32::from),
            4 => tiff.u32(self.value_at),
            _ => None,
        }
    }
    fn rational(&self, tiff: Tiff) -> Option<f64> {
        let value = match self.kind {
            5 => tiff.u32(self.value_at)? as f64 / tiff.u32(self.value_at + 4)? as f64,
            10 => tiff.u32(self.value_at)? as i32 as f64 / tiff.u32(self.value_at + 4)? as i32 as f64,
            3 | 4 => self.uint(tiff)? as f64,
            _ => return None,
        };
        value.is_finite().then_some(value)
    }
    fn ascii(&self, tiff: Tiff) -> Option<String> {
        if self.kind != 2 {
            return None;
        }
        let raw = tiff.bytes.get(self.value_at..self.value_at + self.count as usize)?;
        let text = String::from_utf8_lossy(raw.split(|b| *b == 0).next().unwrap_or(&[])).trim().to_string();
        (!text.is_empty()).then_some(text)
    }
}

/// Parses a TIFF/EXIF block (with or without the `Exif\0\0` prefix of JPEG
/// APP1). `None` when it is not a TIFF header; missing or broken tags are `None`.
pub fn parse_exif(block: &[u8]) -> Option<ExifData> {
    let bytes = block.strip_prefix(b"Exif\0\0").unwrap_or(block);
    let big_endian = match bytes.get(0..4)? {
        b"II*\0" => false,
        b"MM\0*" => true,
        _ => return None,
    };
    let tiff = Tiff { bytes, big_endian };
    let ifd0 = tiff.u32(4)? as usize;
    let mut out = ExifData::default();
    let mut exif_ifd = None;
    for entry in entries(tiff, ifd0) {
        match entry.tag {
            0x010F => out.make = entry.ascii(tiff),
            0x0110 => out.model = entry.ascii(tiff),
            0x0112 => {
                out.orientation = entry.uint(tiff).and_then(|v| u16::try_from(v).ok()).filter(|v| (1..=8).contains(v))
            }
            0x8769 => exif_ifd = entry.uint(tiff).map(|v| v as usize),
            _ => {}
        }
    }
    if let Some(at) = exif_ifd.filter(|at| *at != ifd0) {
        for entry in entries(tiff, at) {
            match entry.tag {
                0x920A => out.focal_length_mm = entry.rational(tiff),
                0xA405 => out.focal_length_35mm = entry.uint(tiff).map(f64::from),
                0xA20E => out.focal_plane_x_resolution = entry.rational(tiff),
                0xA210 => out.focal_plane_resolution_unit = entry.uint(tiff).and_then(|v| u16::try_from(v).ok()),
                0xA002 => out.pixel_x_dimension = entry.uint(tiff),
                0xA003 => out.pixel_y_dimension = entry.uint(tiff),
                _ => {}
            }
        }
    }
    Some(out)
}

/// Where a focal length came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FocalSource {
    /// FocalLengthIn35mmFilm, scaled by the diagonals.
    Equivalent35mm,
    /// FocalLength in mm times FocalPlaneXResolution in pixels per mm.
    FocalPlaneResolution,
    /// No usable EXIF: `PRIOR_FOCAL_OVER_SIDE` x the longest side, a guess.
    Prior,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FocalEstimate {
    pub focal_px: f64,
    pub source: FocalSource,
}

impl FocalEstimate {
    /// Whether bundle adjustment should treat the focal length as unknown.
    pub fn is_guess(&self) -> bool {
        self.source == FocalSource::Prior
    }

    /// The same estimate for the image scaled by `scale`.
    pub fn scaled(self, scale: f64) -> Self {
        Self { focal_px: self.focal_px * scale, ..self }
    }
}

fn plausible(focal_px: f64, width: u32, height: u32) -> bool {
    let ratio = focal_px / width.max(height).max(1) as f64;
    focal_px.is_finite() && (MIN_FOCAL_OVER_SIDE..=MAX_FOCAL_OVER_SIDE).contains(&ratio)
}

/// Millimetres per focal-plane resolution unit.
fn unit_mm(unit: Option<u16>) -> Option<f64> {
    match unit.unwrap_or(2) {
        2 => Some(25.4),
        3 => Some(10.0),
        4 => Some(1.0),
        5 => Some(0.001),
        _ => None,
    }
}

/// Focal length in pixels of an image of `width` x `height` as stored
/// (before any orientation is applied: the focal-plane tags refer to the
/// sensor's axes; a rotation does not change a square-pixel focal length).
pub fn focal_from_exif(exif: Option<&ExifData>, width: u32, height: u32) -> FocalEstimate {
    if let Some(exif) = exif {
        if let Some(f35) = exif.focal_length_35mm.filter(|f| (MIN_FOCAL_35MM..=MAX_FOCAL_35MM).contains(f)) {
            let diagonal_px = (width as f64).hypot(height as f64);
            let focal_px = f35 * diagonal_px / FULL_FRAME_DIAGONAL_MM;
            if plausible(focal_px, width, height) {
                return FocalEstimate { focal_px, source: FocalSource::Equivalent35mm };
            }
        }
        if let (Some(focal_mm), Some(resolution), Some(mm)) =
            (exif.focal_length_mm, exif.focal_plane_x_resolution, unit_mm(exif.focal_plane_resolution_unit))
        {
            // The resolution refers to the image the camera wrote; scale it to this one.
            let resize = exif.pixel_x_dimension.filter(|w| *w > 0).map_or(1.0, |w| width as f64 / w as f64);
            let focal_px = focal_mm * resolution / mm * resize;
            if focal_mm > 0.0 && plausible(focal_px, width, height) {
                return FocalEstimate { focal_px, source: FocalSource::FocalPlaneResolution };
            }
        }
    }
    FocalEstimate { focal_px: PRIOR_FOCAL_OVER_SIDE * width.max(height) as f64, source: FocalSource::Prior }
}

/// A minimal EXIF writer for tests: real TIFF blocks and JPEGs that carry them.
#[cfg(test)]
pub(crate) mod test_support {
    /// A tag value to write.
    pub enum Value {
        Ascii(&'static str),
        Short(u16),
        Long(u32),
        Rational(u32, u32),
    }

    fn kind_and_bytes(value: &Value, big_endian: bool) -> (u16, u32, Vec<u8>) {
        let u16b = |v: u16| if big_endian { v.to_be_bytes() } else { v.to_le_bytes() };
        let u32b = |v: u32| if big_endian { v.to_be_bytes() } else { v.to_le_bytes() };
        match value {
            Value::Ascii(s) => {
                let mut b = s.as_bytes().to_vec();
                b.push(0);
                (2, b.len() as u32, b)
            }
            Value::Short(v) => (3, 1, u16b(*v).to_vec()),
            Value::Long(v) => (4, 1, u32b(*v).to_vec()),
            Value::Rational(n, d) => (5, 1, [u32b(*n), u32b(*d)].concat()),
        }
    }

    /// A TIFF block with IFD0 (`ifd0` tags plus the Exif IFD pointer) and an Exif IFD.
    pub fn tiff_block(ifd0: &[(u16, Value)], exif_ifd: &[(u16, Value)], big_endian: bool) -> Vec<u8> {
        let u16b = |v: u16| if big_endian { v.to_be_bytes() } else { v.to_le_bytes() };
        let u32b = |v: u32| if big_endian { v.to_be_bytes() } else { v.to_le_bytes() };
        let ifd_size = |n: usize| 2 + 12 * n + 4;
        let ifd0_at = 8;
        let exif_at = ifd0_at + ifd_size(ifd0.len() + 1);
        let mut data_at = exif_at + ifd_size(exif_ifd.len());
        let mut data = Vec::new();
        let mut write_ifd = |entries: Vec<(u16, u16, u32, Vec<u8>)>, out: &mut Vec<u8>| {
            out.extend_from_slice(&u16b(entries.len() as u16));
            for (tag, kind, count, bytes) in entries {
                out.extend_from_slice(&u16b(tag));
                out.extend_from_slice(&u16b(kind));
                out.extend_from_slice(&u32b(count));
                if bytes.len() <= 4 {
                    let mut inline = bytes.clone();
                    inline.resize(4, 0);
                    out.extend_from_slice(&inline);
                } else {
                    out.extend_from_slice(&u32b(data_at as u32));
                    data.extend_from_slice(&bytes);
                    if bytes.len() % 2 == 1 {
                        data.push(0);
                    }
                    data_at += bytes.len().div_ceil(2) * 2;
                }
            }
            out.extend_from_slice(&u32b(0)); // no next IFD
        };
        let mut out = if big_endian { b"MM\0*".to_vec() } else { b"II*\0".to_vec() };
        out.extend_from_slice(&u32b(ifd0_at as u32));
        let mut first: Vec<(u16, u16, u32, Vec<u8>)> = ifd0
            .iter()
            .map(|(t, v)| {
                let (k, c, b) = kind_and_bytes(v, big_endian);
                (*t, k, c, b)
            })
            .collect();
        first.push((0x8769, 4, 1, u32b(exif_at as u32).to_vec()));
        first.sort_by_key(|e| e.0);
        write_ifd(first, &mut out);
        let second = exif_ifd
            .iter()
            .map(|(t, v)| {
                let (k, c, b) = kind_and_bytes(v, big_endian);
                (*t, k, c, b)
            })
            .collect();
        write_ifd(second, &mut out);
        out.extend_from_slice(&data);
        out
    }

    /// A JPEG of a horizontal gradient, with `tiff` in an APP1 segment right after SOI.
    pub fn jpeg_with_exif(width: u32, height: u32, tiff: Option<&[u8]>) -> Vec<u8> {
        let raster = image::RgbImage::from_fn(width, height, |x, y| {
            image::Rgb([(x * 255 / width.max(1)) as u8, (y * 255 / height.max(1)) as u8, 128])
        });
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95).encode_image(&raster).unwrap();
        let Some(tiff) = tiff else { return jpeg };
        let mut app1 = vec![0xFF, 0xE1];
        app1.extend_from_slice(&((2 + 6 + tiff.len()) as u16).to_be_bytes());
        app1.extend_from_slice(b"Exif\0\0");
        app1.extend_from_slice(tiff);
        [&jpeg[..2], &app1[..], &jpeg[2..]].concat()
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::{tiff_block, Value};
    use super::*;

    /// Focal lengths from EXIF are products of a few rationals.
    const FOCAL_TOL_PX: f64 = 1e-9;

    fn phone(big_endian: bool) -> Vec<u8> {
        tiff_block(
            &[(0x010F, Value::Ascii("Apple")), (0x0110, Value::Ascii("iPhone 12")), (0x0112, Value::Short(6))],
            &[
                (0x920A, Value::Rational(42, 10)),
                (0xA405, Value::Short(26)),
                (0xA002, Value::Long(4032)),
                (0xA003, Value::Long(3024)),
            ],
            big_endian,
        )
    }

    #[test]
    fn reads_tags_in_both_byte_orders() {
        for big_endian in [false, true] {
            let exif = parse_exif(&phone(big_endian)).unwrap();
            assert_eq!(exif.make.as_deref(), Some("Apple"));
            assert_eq!(exif.model.as_deref(), Some("iPhone 12"));
            assert_eq!(exif.orientation, Some(6));
            assert_eq!(exif.focal_length_mm, Some(4.2));
            assert_eq!(exif.focal_length_35mm, Some(26.0));
            assert_eq!((exif.pixel_x_dimension, exif.pixel_y_dimension), (Some(4032), Some(3024)));
        }
        let mut prefixed = b"Exif\0\0".to_vec();
        prefixed.extend(phone(false));
        assert_eq!(parse_exif(&prefixed).unwrap().focal_length_35mm, Some(26.0));
    }

    #[test]
    fn broken_blocks_lose_tags_not_the_image() {
        assert_eq!(parse_exif(b"not tiff"), None);
        let block = phone(false);
        // Every truncation parses to something or nothing, never panics.
        for len in 0..block.len() {
            let _ = parse_exif(&block[..len]);
        }
        // The data area holds "Apple", "iPhone 12" and then the focal-length
        // rational: cutting 12 bytes loses the last two, keeps the rest.
        let cut = parse_exif(&block[..block.len() - 12]).unwrap();
        assert_eq!((cut.make.as_deref(), cut.model.as_deref(), cut.focal_length_mm), (Some("Apple"), None, None));
        assert_eq!((cut.orientation, cut.focal_length_35mm), (Some(6), Some(26.0)));
    }

    #[test]
    fn focal_35mm_branch_scales_by_the_diagonal() {
        let exif = ExifData {
            focal_length_35mm: Some(26.0),
            focal_length_mm: Some(4.2),
            focal_plane_x_resolution: Some(1000.0),
            ..Default::default()
        };
        let estimate = focal_from_exif(Some(&exif), 4032, 3024);
        assert_eq!(estimate.source, FocalSource::Equivalent35mm);
        // 26 mm * 5040 px / 43.2666 mm = 3028.6 px.
        assert!((estimate.focal_px - 26.0 * 5040.0 / FULL_FRAME_DIAGONAL_MM).abs() < FOCAL_TOL_PX);
        assert!((estimate.focal_px - 3028.6).abs() < 0.1);
    }

    #[test]
    fn focal_plane_branch_uses_the_unit_and_the_resize() {
        // A DSLR: 50 mm lens, 6000 px across a 23.5 mm sensor = 255.32 px/mm, written per cm (unit 3).
        let exif = ExifData {
            focal_length_mm: Some(50.0),
            focal_plane_x_resolution: Some(2553.2),
            focal_plane_resolution_unit: Some(3),
            pixel_x_dimension: Some(6000),
            ..Default::default()
        };
        let full = focal_from_exif(Some(&exif), 6000, 4000);
        assert_eq!(full.source, FocalSource::FocalPlaneResolution);
        assert!((full.focal_px - 50.0 * 255.32).abs() < FOCAL_TOL_PX * 1e4);
        // The same EXIF on a copy resized to 3000 px: half the focal length.
        let half = focal_from_exif(Some(&exif), 3000, 2000);
        assert!((half.focal_px - full.focal_px / 2.0).abs() < FOCAL_TOL_PX * 1e4);
        // Unit 1 (none) cannot be used.
        let unitless = ExifData { focal_plane_resolution_unit: Some(1), ..exif };
        assert_eq!(focal_from_exif(Some(&unitless), 6000, 4000).source, FocalSource::Prior);
    }

    #[test]
    fn absurd_values_fall_through_to_the_prior() {
        // A 35 mm focal of 1 (seen in the wild), then an absurd plane resolution.
        let exif = ExifData {
            focal_length_35mm: Some(1.0),
            focal_length_mm: Some(4.0),
            focal_plane_x_resolution: Some(1e6),
            focal_plane_resolution_unit: Some(4),
            ..Default::default()
        };
        let estimate = focal_from_exif(Some(&exif), 1600, 1200);
        assert_eq!(estimate.source, FocalSource::Prior);
        assert!(estimate.is_guess());
        assert!((estimate.focal_px - 1.2 * 1600.0).abs() < FOCAL_TOL_PX);
        assert_eq!(focal_from_exif(None, 300, 400).focal_px, 480.0);
    }
}
