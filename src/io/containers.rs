//! Where the EXIF block sits in the containers phones write besides JPEG:
//! HEIF/HEIC and AVIF (ISO-BMFF: the `meta` box's `iinf` names an item of
//! type `Exif`, its `iloc` entry says where the bytes are, in the file or
//! in `idat`) and WebP (RIFF: an `EXIF` chunk). The browser decodes these
//! photos' pixels; the focal length and orientation come from here.
//!
//! The bytes are hostile: every box and chunk size is checked against what
//! is left before it is used, offsets and lengths are checked arithmetic,
//! loops are bounded, and anything odd gives `None` (the photo only loses
//! its tags).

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
    /// Netpbm: PBM/PGM/PPM/PAM (`P1`..`P7`).
    Pnm,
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
            b"heic" | b"heix" | b"hevc" | b"hevx" | b"heim" | b"heis" | b"mif1" | b"msf1" => ContainerFormat::Heic,
            _ => ContainerFormat::Unknown,
        }
    } else if bytes.len() >= 12 && &bytes[0..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        ContainerFormat::Webp
    } else if bytes.starts_with(b"GIF8") {
        ContainerFormat::Gif
    } else if bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*") {
        ContainerFormat::Tiff
    } else if bytes.len() >= 3
        && bytes[0] == b'P'
        && (b'1'..=b'7').contains(&bytes[1])
        && bytes[2].is_ascii_whitespace()
    {
        ContainerFormat::Pnm
    } else {
        ContainerFormat::Unknown
    }
}

/// The most bytes an EXIF block may take (JPEG caps it at 64 KiB; phones
/// write a few KiB, with a thumbnail up to a few hundred).
const MAX_EXIF_BYTES: u64 = 4 << 20;
/// Boxes, items, extents and chunks looked at per level at most.
const MAX_CHILDREN: usize = 4096;

fn be16(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_be_bytes(b.get(at..at.checked_add(2)?)?.try_into().ok()?))
}
fn be32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_be_bytes(b.get(at..at.checked_add(4)?)?.try_into().ok()?))
}
fn be64(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_be_bytes(b.get(at..at.checked_add(8)?)?.try_into().ok()?))
}
/// A big-endian unsigned of 0, 4 or 8 bytes (iloc's field sizes).
fn be_sized(b: &[u8], at: usize, size: u8) -> Option<u64> {
    match size {
        0 => Some(0),
        4 => be32(b, at).map(u64::from),
        8 => be64(b, at),
        _ => None,
    }
}

/// One ISO-BMFF box: its type and its body (after the header).
struct Bmff<'a> {
    kind: [u8; 4],
    body: &'a [u8],
}

/// The boxes laid end to end in `bytes`; stops at the first broken header.
fn boxes(bytes: &[u8]) -> impl Iterator<Item = Bmff<'_>> {
    let mut at = 0usize;
    std::iter::from_fn(move || {
        let rest = bytes.get(at..)?;
        let size32 = be32(rest, 0)?;
        let kind: [u8; 4] = rest.get(4..8)?.try_into().ok()?;
        let (header, size) = match size32 {
            0 => (8u64, rest.len() as u64),
            1 => (16, be64(rest, 8)?),
            n => (8, u64::from(n)),
        };
        if size < header || size > rest.len() as u64 {
            at = bytes.len();
            return None;
        }
        let body = rest.get(header as usize..size as usize)?;
        at += size as usize;
        Some(Bmff { kind, body })
    })
    .take(MAX_CHILDREN)
}

fn child<'a>(bytes: &'a [u8], kind: &[u8; 4]) -> Option<&'a [u8]> {
    boxes(bytes).find(|b| &b.kind == kind).map(|b| b.body)
}

/// The item id of the first `infe` of type `Exif` in an `iinf` body.
fn exif_item_id(iinf: &[u8]) -> Option<u32> {
    let version = *iinf.first()?;
    let children = if version == 0 { iinf.get(6..)? } else { iinf.get(8..)? };
    boxes(children).filter(|b| &b.kind == b"infe").find_map(|infe| {
        let body = infe.body;
        let (id, kind_at) = match *body.first()? {
            2 => (u32::from(be16(body, 4)?), 8),
            3 => (be32(body, 4)?, 10),
            _ => return None, // versions 0 and 1 carry no item type
        };
        (body.get(kind_at..kind_at + 4)? == b"Exif").then_some(id)
    })
}

/// Where an item's bytes are: construction method (0 file, 1 idat) and extents.
struct Location {
    method: u8,
    extents: Vec<(u64, u64)>,
}

fn item_location(iloc: &[u8], item: u32) -> Option<Location> {
    let version = *iloc.first()?;
    if version > 2 {
        return None;
    }
    let sizes = be16(iloc, 4)?;
    let (offset_size, length_size, base_size) = ((sizes >> 12) as u8, (sizes >> 8 & 15) as u8, (sizes >> 4 & 15) as u8);
    let index_size = if version == 0 { 0 } else { (sizes & 15) as u8 };
    let (count, mut at) = if version < 2 { (u32::from(be16(iloc, 6)?), 8usize) } else { (be32(iloc, 6)?, 10usize) };
    for _ in 0..(count as usize).min(MAX_CHILDREN) {
        let id = if version < 2 { u32::from(be16(iloc, at)?) } else { be32(iloc, at)? };
        at += if version < 2 { 2 } else { 4 };
        let method = if version == 0 {
            0
        } else {
            at += 2;
            (be16(iloc, at - 2)? & 15) as u8
        };
        at += 2; // data_reference_index
        let base = be_sized(iloc, at, base_size)?;
        at += base_size as usize;
        let extent_count = be16(iloc, at)? as usize;
        at += 2;
        let mut extents = Vec::new();
        for _ in 0..extent_count.min(MAX_CHILDREN) {
            at += index_size as usize;
            let offset = be_sized(iloc, at, offset_size)?;
            at += offset_size as usize;
            let length = be_sized(iloc, at, length_size)?;
            at += length_size as usize;
            extents.push((base.checked_add(offset)?, length));
        }
        if id == item {
            return Some(Location { method, extents });
        }
    }
    None
}

/// The EXIF payload of a HEIF/AVIF file: the item's bytes after their
/// 4-byte offset to the TIFF header (ISO/IEC 23008-12 A.2.1).
fn bmff_exif(bytes: &[u8]) -> Option<Vec<u8>> {
    let meta = child(bytes, b"meta")?;
    let meta_children = meta.get(4..)?; // a full box: version and flags first
    let id = exif_item_id(child(meta_children, b"iinf")?)?;
    let location = item_location(child(meta_children, b"iloc")?, id)?;
    let source = match location.method {
        0 => bytes,
        1 => child(meta_children, b"idat")?,
        _ => return None,
    };
    let mut payload = Vec::new();
    for (offset, length) in location.extents {
        // Length 0 means "to the end of the source".
        let end = if length == 0 { source.len() as u64 } else { offset.checked_add(length)? };
        if end > source.len() as u64 || offset > end || payload.len() as u64 + (end - offset) > MAX_EXIF_BYTES {
            return None;
        }
        payload.extend_from_slice(&source[offset as usize..end as usize]);
    }
    let skip = be32(&payload, 0)? as usize;
    let tiff_at = skip.checked_add(4)?;
    let block = payload.get(tiff_at..)?;
    // Some writers count the offset to "Exif\0\0", some to the TIFF header:
    // parse_exif takes either.
    Some(block.to_vec())
}

/// The EXIF payload of a WebP file: its `EXIF` chunk (with or without an
/// `Exif\0\0` prefix, which some writers add).
fn riff_exif(bytes: &[u8]) -> Option<Vec<u8>> {
    if bytes.get(0..4)? != b"RIFF" || bytes.get(8..12)? != b"WEBP" {
        return None;
    }
    let riff_size = u32::from_le_bytes(bytes.get(4..8)?.try_into().ok()?) as usize;
    let body = bytes.get(12..riff_size.checked_add(8)?.min(bytes.len()))?;
    let mut at = 0usize;
    for _ in 0..MAX_CHILDREN {
        let kind = body.get(at..at.checked_add(4)?)?;
        let size = u32::from_le_bytes(body.get(at + 4..at + 8)?.try_into().ok()?) as usize;
        let data = body.get(at + 8..(at + 8).checked_add(size)?)?;
        if kind == b"EXIF" {
            return (data.len() as u64 <= MAX_EXIF_BYTES).then(|| data.to_vec());
        }
        at = at + 8 + size + (size & 1);
    }
    None
}

/// The EXIF (TIFF) block of a HEIF/HEIC, AVIF or WebP file, for
/// [`super::exif::parse_exif`]; `None` for other formats or when there is
/// none or it cannot be found safely.
pub fn exif_block(bytes: &[u8]) -> Option<Vec<u8>> {
    match sniff_format(bytes) {
        ContainerFormat::Heic | ContainerFormat::Avif => bmff_exif(bytes),
        ContainerFormat::Webp => riff_exif(bytes),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::super::exif::parse_exif;
    use super::super::exif::test_support::{tiff_block, Value};
    use super::*;

    fn bmff_box(kind: &[u8; 4], body: &[u8]) -> Vec<u8> {
        [&((body.len() + 8) as u32).to_be_bytes()[..], kind, body].concat()
    }

    fn tiff() -> Vec<u8> {
        tiff_block(
            &[(0x0110, Value::Ascii("Pixel 8")), (0x0112, Value::Short(6))],
            &[(0xA405, Value::Short(24))],
            false,
        )
    }

    /// A HEIC skeleton: ftyp, meta (hdlr, iinf with a hvc1 and an Exif
    /// item, iloc version 1 with 4-byte offsets and lengths), mdat holding
    /// the Exif payload (4-byte offset, "Exif\0\0", TIFF).
    fn heic(in_idat: bool) -> Vec<u8> {
        let payload = [&6u32.to_be_bytes()[..], b"Exif\0\0", &tiff()].concat();
        let infe = |id: u16, kind: &[u8; 4]| {
            bmff_box(b"infe", &[&[2, 0, 0, 0][..], &id.to_be_bytes(), &[0, 0], kind, b"\0"].concat())
        };
        let iinf =
            bmff_box(b"iinf", &[&[0, 0, 0, 0][..], &2u16.to_be_bytes(), &infe(1, b"hvc1"), &infe(7, b"Exif")].concat());
        let ftyp = bmff_box(b"ftyp", b"heic\0\0\0\0mif1heic");
        let hdlr = bmff_box(b"hdlr", &[&[0u8; 8][..], b"pict", &[0u8; 13]].concat());
        let idat = if in_idat { bmff_box(b"idat", &payload) } else { Vec::new() };
        let iloc = |offset: u32| {
            let item = |id: u16, method: u16, offset: u32, length: u32| {
                [
                    &id.to_be_bytes()[..],
                    &method.to_be_bytes(),
                    &[0, 0],
                    &1u16.to_be_bytes(),
                    &offset.to_be_bytes(),
                    &length.to_be_bytes(),
                ]
                .concat()
            };
            let body = [
                &[1, 0, 0, 0][..],
                &[0x44, 0x00],
                &2u16.to_be_bytes(),
                &item(1, 0, 0, 10),
                &item(7, in_idat as u16, offset, payload.len() as u32),
            ]
            .concat();
            bmff_box(b"iloc", &body)
        };
        let meta = |offset: u32| bmff_box(b"meta", &[&[0, 0, 0, 0][..], &hdlr, &iinf, &iloc(offset), &idat].concat());
        if in_idat {
            return [ftyp, meta(0)].concat();
        }
        let before = ftyp.len() + meta(0).len() + 8;
        [ftyp, meta(before as u32), bmff_box(b"mdat", &payload)].concat()
    }

    fn webp() -> Vec<u8> {
        let vp8 = [b"VP8 ", &5u32.to_le_bytes()[..], &[1, 2, 3, 4, 5, 0]].concat();
        let exif = [b"EXIF", &(tiff().len() as u32).to_le_bytes()[..], &tiff()].concat();
        let body = [&b"WEBP"[..], &vp8, &exif].concat();
        [&b"RIFF"[..], &(body.len() as u32).to_le_bytes(), &body].concat()
    }

    #[test]
    fn finds_exif_in_heic_mdat_and_idat_and_in_webp() {
        for file in [heic(false), heic(true), webp()] {
            let exif = parse_exif(&exif_block(&file).expect("an EXIF block")).expect("a TIFF header");
            assert_eq!(
                (exif.model.as_deref(), exif.orientation, exif.focal_length_35mm),
                (Some("Pixel 8"), Some(6), Some(24.0))
            );
        }
        // JPEG and PNG are not containers this reads (the image crate does).
        assert_eq!(exif_block(b"\xFF\xD8\xFF\xE0 not here"), None);
    }

    #[test]
    fn malformed_containers_give_none_never_a_panic() {
        for file in [heic(false), heic(true), webp()] {
            // Every truncation, and every single-byte corruption to 0x00 and 0xFF.
            for len in 0..file.len() {
                let _ = exif_block(&file[..len]);
            }
            for at in 0..file.len() {
                for byte in [0x00, 0xFF] {
                    let mut bad = file.clone();
                    bad[at] = byte;
                    if let Some(block) = exif_block(&bad) {
                        let _ = parse_exif(&block);
                    }
                }
            }
        }
        // A meta box claiming to be larger than the file.
        let mut huge = heic(false);
        let meta_at = 24;
        huge[meta_at..meta_at + 4].copy_from_slice(&u32::MAX.to_be_bytes());
        assert_eq!(exif_block(&huge), None);
        // A size of 1 says a 64-bit size follows; here those bytes are the next box's.
        let mut tiny = heic(false);
        tiny[meta_at..meta_at + 4].copy_from_slice(&1u32.to_be_bytes());
        assert_eq!(exif_block(&tiny), None);
        // An iloc extent pointing past the end of the file.
        let far = {
            let good = heic(false);
            let at = good.windows(4).position(|w| w == b"iloc").unwrap();
            let mut far = good.clone();
            // item 7's offset: header(8) + version/flags(4) + sizes(2) + count(2) + item 1 (16) + id, method, dref, count (8).
            let offset_at = at - 4 + 8 + 4 + 2 + 2 + 16 + 8;
            far[offset_at..offset_at + 4].copy_from_slice(&(good.len() as u32 - 4).to_be_bytes());
            far
        };
        assert_eq!(exif_block(&far), None);
        // A WebP chunk whose size runs past the file.
        let mut webp_bad = webp();
        let exif_at = webp_bad.windows(4).position(|w| w == b"EXIF").unwrap();
        webp_bad[exif_at + 4..exif_at + 8].copy_from_slice(&0x7FFF_FFF0u32.to_le_bytes());
        assert_eq!(exif_block(&webp_bad), None);
    }
}
