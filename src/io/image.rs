//! Image intake: bytes of a photo in, an RGBA8 raster out, or an error that
//! names the file and says what to do. Formats are recognised by their bytes,
//! not by the file name, because phones and browsers get extensions wrong.

use crate::error::{Error, Result};

/// A decoded image in row-major RGBA8, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedImage {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

/// What the first bytes of a file say it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContainerFormat {
    Jpeg,
    Png,
    Heic,
    Avif,
    Webp,
    Gif,
    Tiff,
    Unknown,
}

/// Recognises a file by its magic bytes.
pub fn sniff_format(bytes: &[u8]) -> ContainerFormat {
    if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        ContainerFormat::Jpeg
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        ContainerFormat::Png
    } else if bytes.len() >= 12 && &bytes[4..8] == b"ftyp" {
        // ISO-BMFF: the major brand says HEIF (HEIC) or AVIF.
        match &bytes[8..12] {
            b"avif" | b"avis" => ContainerFormat::Avif,
            b"heic" | b"heix" | b"hevc" | b"hevx" | b"heim" | b"heis" | b"mif1" | b"msf1" => {
                ContainerFormat::Heic
            }
            _ => ContainerFormat::Unknown,
        }
    } else if bytes.len() >= 12 && &bytes[0..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        ContainerFormat::Webp
    } else if bytes.starts_with(b"GIF8") {
        ContainerFormat::Gif
    } else if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        ContainerFormat::Tiff
    } else {
        ContainerFormat::Unknown
    }
}

/// Decodes a JPEG or PNG into RGBA8. `file_name` only labels errors.
pub fn decode(file_name: &str, bytes: &[u8]) -> Result<DecodedImage> {
    let format = match sniff_format(bytes) {
        ContainerFormat::Jpeg => image::ImageFormat::Jpeg,
        ContainerFormat::Png => image::ImageFormat::Png,
        ContainerFormat::Heic | ContainerFormat::Avif => {
            return Err(Error::UnsupportedFormat {
                file: file_name.to_string(),
                format: "HEIC/AVIF".into(),
                hint: "Export the photo as JPEG (on iPhone: Settings > Camera > Formats > Most Compatible), or open the page in a browser that decodes HEIC.".into(),
            })
        }
        other @ (ContainerFormat::Webp | ContainerFormat::Gif | ContainerFormat::Tiff) => {
            return Err(Error::UnsupportedFormat {
                file: file_name.to_string(),
                format: format!("{other:?}").to_uppercase(),
                hint: "Convert it to JPEG or PNG.".into(),
            })
        }
        ContainerFormat::Unknown => {
            return Err(Error::UnsupportedFormat {
                file: file_name.to_string(),
                format: "this file".into(),
                hint: "It is not a photo Instant3D can read; use JPEG or PNG images.".into(),
            })
        }
    };
    let decoded = image::load_from_memory_with_format(bytes, format).map_err(|err| {
        Error::CorruptFile { file: file_name.to_string(), detail: err.to_string() }
    })?;
    let rgba = decoded.to_rgba8();
    Ok(DecodedImage { width: rgba.width(), height: rgba.height(), rgba: rgba.into_raw() })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png_bytes(width: u32, height: u32) -> Vec<u8> {
        let raster = image::RgbaImage::from_fn(width, height, |x, y| {
            image::Rgba([(x * 40) as u8, (y * 60) as u8, 7, 255])
        });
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
