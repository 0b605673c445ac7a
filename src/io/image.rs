//! Image intake: bytes of a photo in, an RGBA8 raster out, or an error that
//! names the file and says what to do. Formats are recognised by their bytes,
//! not by the file name, because phones and browsers get extensions wrong.
//!
//! JPEG, PNG (8/16-bit, grey, RGB, RGBA), WebP and PGM/PPM decode here,
//! natively and in wasm; EXIF orientation is applied. [`intake`] also makes
//! the working copy the pipeline runs on: downscaled (Lanczos3, which
//! low-passes before it subsamples) so the longest side is at most
//! [`IntakeOptions::max_side_px`], a float grey image for features, and the
//! focal length from EXIF. HEIC/AVIF are for the browser to decode
//! (`createImageBitmap`), whose pixels come in through
//! [`intake_browser_decoded`] with the EXIF of the original bytes
//! ([`super::containers`]), or through [`intake_rgba`] with none (video frames).

use std::io::Cursor;

use image::{DynamicImage, ImageDecoder};

use super::exif::{focal_from_exif, parse_exif, ExifData, FocalEstimate};
use crate::error::{Error, Result};

/// A decoded image in row-major RGBA8, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedImage {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

/// Sniffing lives with the containers' EXIF readers; re-exported here, where callers look for it.
pub use super::containers::{sniff_format, ContainerFormat};

/// Longest side of the working copy unless told otherwise.
pub const DEFAULT_MAX_SIDE_PX: u32 = 1600;
/// A working copy smaller than this is too small for features to be found.
const MIN_MAX_SIDE_PX: u32 = 64;

/// How photos are prepared for the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IntakeOptions {
    /// Longest side of the working copy; larger photos are downscaled, smaller ones kept.
    pub max_side_px: u32,
}

impl Default for IntakeOptions {
    fn default() -> Self {
        Self { max_side_px: DEFAULT_MAX_SIDE_PX }
    }
}

impl IntakeOptions {
    pub fn check(&self) -> Result<()> {
        if self.max_side_px < MIN_MAX_SIDE_PX {
            return Err(Error::InvalidInput {
                detail: format!("max_side_px is {}; use at least {MIN_MAX_SIDE_PX} px", self.max_side_px),
            });
        }
        Ok(())
    }
}

/// A single-channel float image in [0, 1], row-major, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct GreyImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<f32>,
}

impl GreyImage {
    pub fn get(&self, x: u32, y: u32) -> f32 {
        self.pixels[(y * self.width + x) as usize]
    }
}

/// A photo ready for the pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct IntakeImage {
    pub name: String,
    /// Size of the photo as decoded, orientation applied.
    pub original_width: u32,
    pub original_height: u32,
    /// Working size over original size (1 when not downscaled).
    pub scale: f64,
    /// The working copy.
    pub rgba: DecodedImage,
    /// The working copy in grey, for feature detection.
    pub grey: GreyImage,
    pub exif: Option<ExifData>,
    /// Focal length in working-copy pixels, and where it came from.
    pub focal: FocalEstimate,
}

fn unsupported(file_name: &str, format: &str, hint: &str) -> Error {
    Error::UnsupportedFormat { file: file_name.to_string(), format: format.into(), hint: hint.into() }
}

/// Decodes to the image crate's own type (keeping 16-bit and grey as they
/// are), with the EXIF tags if the file has any. Orientation is not yet applied.
fn decode_dynamic(file_name: &str, bytes: &[u8]) -> Result<(DynamicImage, Option<ExifData>)> {
    let format = match sniff_format(bytes) {
        ContainerFormat::Jpeg => image::ImageFormat::Jpeg,
        ContainerFormat::Png => image::ImageFormat::Png,
        ContainerFormat::Pnm => image::ImageFormat::Pnm,
        ContainerFormat::Webp => image::ImageFormat::WebP,
        ContainerFormat::Heic | ContainerFormat::Avif => {
            return Err(unsupported(
                file_name,
                "HEIC/AVIF",
                "Export the photo as JPEG (on iPhone: Settings > Camera > Formats > Most Compatible), or open the page in a browser that decodes HEIC.",
            ))
        }
        other @ (ContainerFormat::Gif | ContainerFormat::Tiff) => {
            return Err(unsupported(file_name, &format!("{other:?}").to_uppercase(), "Convert it to JPEG or PNG."))
        }
        ContainerFormat::Unknown => {
            return Err(unsupported(file_name, "this file", "It is not a photo Instant3D can read; use JPEG or PNG images."))
        }
    };
    let corrupt = |err: image::ImageError| Error::CorruptFile { file: file_name.to_string(), detail: err.to_string() };
    // The JPEG decoder is lenient and fills a cut-off image with grey; a
    // photo cut short in a copy should be reported, not reconstructed from.
    if format == image::ImageFormat::Jpeg && !jpeg_has_end_marker(bytes) {
        return Err(Error::CorruptFile {
            file: file_name.to_string(),
            detail: "the JPEG ends before its image data does (no end-of-image marker)".into(),
        });
    }
    let mut decoder = image::ImageReader::with_format(Cursor::new(bytes), format).into_decoder().map_err(corrupt)?;
    // `from_decoder` skips the reader's limits, so the header's size is
    // checked here and the decoder given its own limits before it allocates
    // (a 193 KB JPEG may say 65535 x 65535: 12.9 GB).
    let (width, height) = decoder.dimensions();
    check_photo_size(file_name, width, height)?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(crate::limits::MAX_PHOTO_SIDE as u32);
    limits.max_image_height = Some(crate::limits::MAX_PHOTO_SIDE as u32);
    limits.max_alloc = Some(crate::limits::MAX_PHOTO_DECODE_BYTES);
    decoder.set_limits(limits).map_err(|e| refused(file_name, e, width, height))?;
    // Broken metadata must not cost the picture: it only loses its tags.
    let exif = decoder.exif_metadata().ok().flatten().and_then(|block| parse_exif(&block));
    let decoded = DynamicImage::from_decoder(decoder).map_err(|e| refused(file_name, e, width, height))?;
    Ok((decoded, exif))
}

/// Refuses a photo whose declared size is over [`crate::limits`] (before
/// anything is decoded), naming the limit and the size.
pub fn check_photo_size(file_name: &str, width: u32, height: u32) -> Result<()> {
    use crate::limits::{at_most, MAX_PHOTO_PIXELS, MAX_PHOTO_SIDE};
    at_most(file_name, "pixels on a side", width.max(height) as u64, MAX_PHOTO_SIDE)?;
    at_most(file_name, "photo pixels", width as u64 * height as u64, MAX_PHOTO_PIXELS)
}

/// The image crate's limit errors as our refusal; anything else is damage.
fn refused(file_name: &str, err: image::ImageError, width: u32, height: u32) -> Error {
    match err {
        image::ImageError::Limits(_) => Error::LimitExceeded {
            file: file_name.to_string(),
            limit: "bytes of decoder memory",
            value: (width as u64 * height as u64).saturating_mul(4),
            max: crate::limits::MAX_PHOTO_DECODE_BYTES,
        },
        other => Error::CorruptFile { file: file_name.to_string(), detail: other.to_string() },
    }
}

/// Whether an end-of-image marker follows the first scan. Inside
/// entropy-coded data every 0xFF byte is followed by 0x00 or a restart
/// marker, so FF D9 there is the real end; EXIF thumbnails (which have their
/// own FF D9) come before the first scan and are skipped segment by segment.
fn jpeg_has_end_marker(bytes: &[u8]) -> bool {
    let mut at = 2;
    while at + 4 <= bytes.len() {
        if bytes[at] != 0xFF {
            return false;
        }
        let marker = bytes[at + 1];
        if marker == 0xFF {
            at += 1; // fill byte
            continue;
        }
        let length = u16::from_be_bytes([bytes[at + 2], bytes[at + 3]]) as usize;
        if marker == 0xDA {
            let scan = &bytes[(at + 2 + length).min(bytes.len())..];
            return scan.windows(2).any(|w| w == [0xFF, 0xD9]);
        }
        at += 2 + length;
    }
    false
}

fn apply_orientation(image: &mut DynamicImage, exif: Option<&ExifData>) {
    if let Some(orientation) =
        exif.and_then(|e| e.orientation).and_then(|o| image::metadata::Orientation::from_exif(o as u8))
    {
        image.apply_orientation(orientation);
    }
}

fn to_decoded(image: &DynamicImage) -> DecodedImage {
    let rgba = image.to_rgba8();
    DecodedImage { width: rgba.width(), height: rgba.height(), rgba: rgba.into_raw() }
}

/// Decodes a JPEG, PNG or PGM/PPM into RGBA8 at full size, EXIF orientation
/// applied. `file_name` only labels errors.
/// Formats we do not decode ourselves but a browser often can (Safari
/// decodes HEIC, Chromium and Firefox decode AVIF, WebP and GIF): the page
/// hands these to `createImageBitmap` before giving up on them.
pub fn browser_may_decode(format: ContainerFormat) -> bool {
    matches!(format, ContainerFormat::Heic | ContainerFormat::Avif | ContainerFormat::Gif | ContainerFormat::Tiff)
}

pub fn decode(file_name: &str, bytes: &[u8]) -> Result<DecodedImage> {
    let (mut image, exif) = decode_dynamic(file_name, bytes)?;
    apply_orientation(&mut image, exif.as_ref());
    Ok(to_decoded(&image))
}

/// Size of the working copy: the longest side at most `max_side_px`, aspect kept.
pub fn working_size(width: u32, height: u32, max_side_px: u32) -> (u32, u32) {
    let longest = width.max(height).max(1);
    if longest <= max_side_px {
        return (width, height);
    }
    let scale = max_side_px as f64 / longest as f64;
    (((width as f64 * scale).round() as u32).max(1), ((height as f64 * scale).round() as u32).max(1))
}

/// Grey values in [0, 1] with the luma weights of the GPU kernel
/// (`shaders/rgba_to_grey.wgsl`), so CPU and GPU features see the same image.
pub fn grey_from_rgba(image: &DecodedImage) -> GreyImage {
    GreyImage { width: image.width, height: image.height, pixels: rgba_to_grey(&image.rgba) }
}

/// One pixel's grey value; the exact formula of `shaders/rgba_to_grey.wgsl`.
#[inline]
pub fn luma(r: u8, g: u8, b: u8) -> f32 {
    (0.299 * r as f32 + 0.587 * g as f32 + 0.114 * b as f32) / 255.0
}

/// Grey values of RGBA8 pixels (alpha ignored): the CPU twin of
/// `gpu::grey::rgba_to_grey_gpu`.
pub fn rgba_to_grey(rgba: &[u8]) -> Vec<f32> {
    rgba.chunks_exact(4).map(|px| luma(px[0], px[1], px[2])).collect()
}

fn finish_intake(
    file_name: &str,
    image: DynamicImage,
    exif: Option<ExifData>,
    options: &IntakeOptions,
) -> Result<IntakeImage> {
    finish_intake_oriented(file_name, image, exif, false, options)
}

/// `upright`: the pixels are already turned as the photo is meant to be
/// seen (the browser applied the orientation), so the EXIF orientation
/// only says which way the sensor's axes lie.
fn finish_intake_oriented(
    file_name: &str,
    mut image: DynamicImage,
    exif: Option<ExifData>,
    upright: bool,
    options: &IntakeOptions,
) -> Result<IntakeImage> {
    options.check()?;
    if image.width() == 0 || image.height() == 0 {
        return Err(Error::CorruptFile { file: file_name.to_string(), detail: "the image has no pixels".into() });
    }
    // Focal-plane tags refer to the stored (sensor) axes, so the focal
    // length is worked out before rotating; it does not change with it.
    let focal_original = if upright && sensor_axes_swapped(exif.as_ref(), image.width(), image.height()) {
        focal_from_exif(exif.as_ref(), image.height(), image.width())
    } else {
        focal_from_exif(exif.as_ref(), image.width(), image.height())
    };
    if !upright {
        apply_orientation(&mut image, exif.as_ref());
    }
    let (original_width, original_height) = (image.width(), image.height());
    let (w, h) = working_size(original_width, original_height, options.max_side_px);
    let working = if (w, h) == (original_width, original_height) {
        image
    } else {
        image.resize_exact(w, h, image::imageops::FilterType::Lanczos3)
    };
    let scale = w as f64 / original_width as f64;
    let grey_buffer = working.to_luma32f();
    let grey = GreyImage { width: w, height: h, pixels: grey_buffer.into_raw() };
    Ok(IntakeImage {
        name: file_name.to_string(),
        original_width,
        original_height,
        scale,
        rgba: to_decoded(&working),
        grey,
        exif,
        focal: focal_original.scaled(scale),
    })
}

/// Decodes a photo and prepares its working copy. A bad file is an error
/// naming it; callers go on with the other files.
pub fn intake(file_name: &str, bytes: &[u8], options: &IntakeOptions) -> Result<IntakeImage> {
    let (image, exif) = decode_dynamic(file_name, bytes)?;
    finish_intake(file_name, image, exif, options)
}

/// Prepares pixels the browser decoded (e.g. HEIC through
/// `createImageBitmap`, already upright). There is no EXIF, so the focal
/// length is the prior.
pub fn intake_rgba(file_name: &str, decoded: DecodedImage, options: &IntakeOptions) -> Result<IntakeImage> {
    let buffer = checked_rgba(file_name, decoded)?;
    finish_intake(file_name, DynamicImage::ImageRgba8(buffer), None, options)
}

/// RGBA pixels from outside the core (the browser's decoder) as an image,
/// once their size is within the photo limits and their byte count agrees
/// with it (in u64, the same on wasm32 as natively).
fn checked_rgba(file_name: &str, decoded: DecodedImage) -> Result<image::RgbaImage> {
    check_photo_size(file_name, decoded.width, decoded.height)?;
    let expected = decoded.width as u64 * decoded.height as u64 * 4;
    if decoded.rgba.len() as u64 != expected {
        return Err(Error::InvalidInput {
            detail: format!(
                "{file_name}: {} bytes of RGBA for {}x{} pixels (expected {expected})",
                decoded.rgba.len(),
                decoded.width,
                decoded.height
            ),
        });
    }
    image::RgbaImage::from_raw(decoded.width, decoded.height, decoded.rgba)
        .ok_or_else(|| Error::InvalidInput { detail: format!("{file_name}: pixel buffer does not match its size") })
}

/// Whether upright pixels of `width` x `height` lie across the sensor's
/// axes: the EXIF pixel dimensions say so when they are there (HEIF
/// writers differ on whether the EXIF orientation still applies after the
/// container's own rotation), else an orientation of 5 to 8 (a quarter turn).
fn sensor_axes_swapped(exif: Option<&ExifData>, width: u32, height: u32) -> bool {
    let Some(exif) = exif else { return false };
    match (exif.pixel_x_dimension, exif.pixel_y_dimension) {
        (Some(x), Some(y)) if x != y && width != height => (x > y) != (width > height),
        _ => matches!(exif.orientation, Some(5..=8)),
    }
}

/// Prepares pixels the browser decoded from `original` (HEIC on Safari,
/// AVIF), already upright, with the EXIF the container carries (see
/// [`super::containers`]): the focal length from the 35 mm equivalent or
/// the focal plane, as for a JPEG; the prior when there is none.
pub fn intake_browser_decoded(
    file_name: &str,
    decoded: DecodedImage,
    original: &[u8],
    options: &IntakeOptions,
) -> Result<IntakeImage> {
    let buffer = checked_rgba(file_name, decoded)?;
    let exif = super::containers::exif_block(original).and_then(|block| parse_exif(&block));
    finish_intake_oriented(file_name, DynamicImage::ImageRgba8(buffer), exif, true, options)
}

#[cfg(test)]
mod tests {
    use super::*;

    use super::super::exif::test_support::{jpeg_with_exif, tiff_block, Value};
    use super::super::exif::FocalSource;

    fn encode(image: DynamicImage, format: image::ImageFormat) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        image.write_to(&mut out, format).unwrap();
        out.into_inner()
    }

    fn intake_default(name: &str, bytes: &[u8]) -> IntakeImage {
        intake(name, bytes, &IntakeOptions::default()).unwrap()
    }

    #[test]
    fn png_depths_and_channels_decode_to_the_same_rgba() {
        let grey16 = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(4, 2, |x, _| image::Luma([x as u16 * 20000]));
        let decoded = decode("g16.png", &encode(DynamicImage::ImageLuma16(grey16), image::ImageFormat::Png)).unwrap();
        // 16-bit values scale to 8 bits: 20000 / 257 = 77.8 -> 78.
        assert_eq!(&decoded.rgba[4..8], &[78, 78, 78, 255]);
        let grey8 = image::GrayImage::from_fn(3, 3, |x, y| image::Luma([(x * 3 + y) as u8 * 10]));
        let decoded = decode("g8.png", &encode(DynamicImage::ImageLuma8(grey8), image::ImageFormat::Png)).unwrap();
        assert_eq!(&decoded.rgba[4 * 4..4 * 5], &[40, 40, 40, 255]); // (1, 1)
        let rgb16 = image::ImageBuffer::<image::Rgb<u16>, _>::from_pixel(2, 2, image::Rgb([65535, 0, 32896]));
        let decoded = decode("c16.png", &encode(DynamicImage::ImageRgb16(rgb16), image::ImageFormat::Png)).unwrap();
        assert_eq!(&decoded.rgba[..4], &[255, 0, 128, 255]);
        let rgba = image::RgbaImage::from_pixel(2, 1, image::Rgba([1, 2, 3, 4]));
        assert_eq!(
            decode("a.png", &encode(DynamicImage::ImageRgba8(rgba), image::ImageFormat::Png)).unwrap().rgba,
            vec![1, 2, 3, 4, 1, 2, 3, 4]
        );
    }

    #[test]
    fn pgm_and_ppm_decode() {
        let pgm = b"P5\n2 1\n255\n\x10\x20";
        assert_eq!(sniff_format(pgm), ContainerFormat::Pnm);
        assert_eq!(decode("a.pgm", pgm).unwrap().rgba, vec![16, 16, 16, 255, 32, 32, 32, 255]);
        let ppm = b"P3\n1 1\n255\n7 8 9\n";
        assert_eq!(decode("a.ppm", ppm).unwrap().rgba, vec![7, 8, 9, 255]);
        let err = decode("cut.pgm", &pgm[..pgm.len() - 1]).unwrap_err();
        assert_eq!(err.kind(), "corrupt-file");
    }

    #[test]
    fn exif_orientation_is_applied() {
        // The raster's red rises left to right and green top to bottom.
        let upright = decode("plain.jpg", &jpeg_with_exif(64, 32, None)).unwrap();
        assert_eq!((upright.width, upright.height), (64, 32));
        let red = |img: &DecodedImage, x: u32, y: u32| img.rgba[((y * img.width + x) * 4) as usize] as i32;
        let green = |img: &DecodedImage, x: u32, y: u32| img.rgba[((y * img.width + x) * 4 + 1) as usize] as i32;
        assert!(red(&upright, 60, 16) - red(&upright, 3, 16) > 150);

        // 6: the stored image is to be turned 90 degrees clockwise.
        let rotated =
            decode("rot.jpg", &jpeg_with_exif(64, 32, Some(&tiff_block(&[(0x0112, Value::Short(6))], &[], false))))
                .unwrap();
        assert_eq!((rotated.width, rotated.height), (32, 64));
        // The stored left column is now the top row: red rises downwards,
        // and the stored top row is the right column: green rises to the left.
        assert!(red(&rotated, 16, 60) - red(&rotated, 16, 3) > 150);
        assert!(green(&rotated, 2, 32) - green(&rotated, 29, 32) > 150);

        // 3: turned half way round.
        let flipped =
            decode("180.jpg", &jpeg_with_exif(64, 32, Some(&tiff_block(&[(0x0112, Value::Short(3))], &[], true))))
                .unwrap();
        assert_eq!((flipped.width, flipped.height), (64, 32));
        assert!(red(&flipped, 3, 16) - red(&flipped, 60, 16) > 150);
    }

    #[test]
    fn exif_focal_chain_branch_by_branch_on_jpeg_bytes() {
        let exif_jpeg = |ifd0: &[(u16, Value)], exif: &[(u16, Value)]| {
            jpeg_with_exif(400, 300, Some(&tiff_block(ifd0, exif, false)))
        };
        // 35 mm-equivalent: 28 mm * 500 px / 43.27 mm = 323.5 px.
        let a = intake_default(
            "a.jpg",
            &exif_jpeg(
                &[(0x0110, Value::Ascii("X100"))],
                &[(0xA405, Value::Short(28)), (0x920A, Value::Rational(23, 1))],
            ),
        );
        assert_eq!(a.focal.source, FocalSource::Equivalent35mm);
        assert!((a.focal.focal_px - 28.0 * 500.0 / 43.266_615_305_567_87).abs() < 1e-9);
        // FocalLength + FocalPlaneXResolution (px per mm, unit 4): 5 mm * 80 px/mm = 400 px.
        let b = intake_default(
            "b.jpg",
            &exif_jpeg(
                &[],
                &[(0x920A, Value::Rational(5, 1)), (0xA20E, Value::Rational(80, 1)), (0xA210, Value::Short(4))],
            ),
        );
        assert_eq!(b.focal.source, FocalSource::FocalPlaneResolution);
        assert!((b.focal.focal_px - 400.0).abs() < 1e-9);
        // A 35 mm focal of 1 is absurd: the focal-plane branch answers.
        let c = intake_default(
            "c.jpg",
            &exif_jpeg(
                &[],
                &[
                    (0xA405, Value::Short(1)),
                    (0x920A, Value::Rational(5, 1)),
                    (0xA20E, Value::Rational(80, 1)),
                    (0xA210, Value::Short(4)),
                ],
            ),
        );
        assert_eq!(c.focal.source, FocalSource::FocalPlaneResolution);
        // Nothing usable: the prior, 1.2 x 400 px, marked as a guess.
        let d = intake_default("d.jpg", &jpeg_with_exif(400, 300, None));
        assert_eq!((d.focal.source, d.focal.focal_px), (FocalSource::Prior, 480.0));
        assert!(d.focal.is_guess() && d.exif.is_none());
        // Downscaled to 200 px: the focal length halves with the image.
        let small =
            intake("a.jpg", &exif_jpeg(&[], &[(0xA405, Value::Short(28))]), &IntakeOptions { max_side_px: 200 })
                .unwrap();
        assert_eq!((small.rgba.width, small.rgba.height, small.scale), (200, 150, 0.5));
        assert!((small.focal.focal_px - a.focal.focal_px / 2.0).abs() < 1e-9);
    }

    #[test]
    fn downscale_filters_instead_of_aliasing() {
        // One-pixel stripes have no place at 0.8x: a proper filter greys them,
        // point sampling would keep (aliased) black and white.
        let stripes = image::GrayImage::from_fn(200, 100, |x, _| image::Luma([if x % 2 == 0 { 0 } else { 255 }]));
        let bytes = encode(DynamicImage::ImageLuma8(stripes), image::ImageFormat::Png);
        let out = intake("stripes.png", &bytes, &IntakeOptions { max_side_px: 160 }).unwrap();
        assert_eq!((out.grey.width, out.grey.height, out.original_width), (160, 80, 200));
        // Away from the borders; Lanczos3 leaves a little ringing.
        const STRIPE_GREY_TOL: f32 = 0.2;
        for x in 10..150 {
            let v = out.grey.get(x, 40);
            assert!((v - 0.5).abs() < STRIPE_GREY_TOL, "x {x}: {v}");
        }
        let small = intake_default("s.png", &bytes);
        assert_eq!((small.scale, small.rgba.width), (1.0, 200), "small photos are kept as they are");
        assert!(intake("s.png", &bytes, &IntakeOptions { max_side_px: 8 }).is_err());
    }

    #[test]
    fn truncated_jpeg_is_a_corrupt_file_naming_it() {
        let jpeg = jpeg_with_exif(64, 64, Some(&tiff_block(&[(0x0112, Value::Short(1))], &[], false)));
        decode("whole.jpg", &jpeg).unwrap();
        for cut in [jpeg.len() - 2, jpeg.len() / 2, 40] {
            let err = decode("cut.jpg", &jpeg[..cut]).unwrap_err();
            assert_eq!(err.kind(), "corrupt-file", "cut at {cut}");
            assert!(err.to_string().starts_with("cut.jpg:"), "{err}");
        }
    }

    #[test]
    fn browser_decoded_pixels_take_the_same_path() {
        let pixels = DecodedImage { width: 3200, height: 100, rgba: vec![200; 3200 * 100 * 4] };
        let out = intake_rgba("IMG_1.HEIC", pixels, &IntakeOptions::default()).unwrap();
        assert_eq!((out.rgba.width, out.rgba.height), (1600, 50));
        assert!((out.grey.get(800, 25) - 200.0 / 255.0).abs() < 1e-3);
        assert_eq!(out.focal.focal_px, 1.2 * 1600.0);
        let short = DecodedImage { width: 4, height: 4, rgba: vec![0; 10] };
        assert!(intake_rgba("x", short, &IntakeOptions::default()).unwrap_err().to_string().contains("x:"));
    }

    fn png_bytes(width: u32, height: u32) -> Vec<u8> {
        let raster =
            image::RgbaImage::from_fn(width, height, |x, y| image::Rgba([(x * 40) as u8, (y * 60) as u8, 7, 255]));
        let mut out = std::io::Cursor::new(Vec::new());
        raster.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    }

    #[test]
    fn decodes_png_with_its_size_and_pixels() {
        let decoded = decode("a.png", &png_bytes(5, 3)).unwrap();
        assert_eq!((decoded.width, decoded.height), (5, 3));
        assert_eq!(&decoded.rgba[4 * 6..4 * 7], &[40, 60, 7, 255]); // pixel (1, 1)
    }

    #[test]
    fn truncated_png_is_a_corrupt_file_naming_it() {
        let bytes = png_bytes(32, 32);
        let err = decode("half.png", &bytes[..bytes.len() / 2]).unwrap_err();
        assert_eq!(err.kind(), "corrupt-file");
        assert!(err.to_string().starts_with("half.png:"), "{err}");
    }

    #[test]
    fn heic_is_recognised_and_told_to_export_jpeg() {
        let mut heic = vec![0, 0, 0, 24];
        heic.extend_from_slice(b"ftypheic\0\0\0\0mif1heic");
        let err = decode("IMG_0001.HEIC", &heic).unwrap_err();
        assert_eq!(err.kind(), "unsupported-format");
        assert!(err.to_string().contains("JPEG"), "{err}");
    }

    #[test]
    fn text_file_is_not_an_image() {
        let err = decode("notes.txt", b"shopping list").unwrap_err();
        assert_eq!(err.kind(), "unsupported-format");
        assert!(err.to_string().contains("notes.txt"));
    }
}
