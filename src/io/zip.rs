//! A minimal ZIP writer (stored entries, no compression), so the page can
//! hand over a COLMAP model (several files) as one download. The files it
//! bundles are small next to the photos, and stored entries open in every
//! unzip tool; the CRC-32 is computed here rather than pulling in a crate.

use crate::error::{Error, Result};

/// CRC-32 (IEEE 802.3, reflected, as ZIP and PNG use).
pub fn crc32(bytes: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let mut table = [0u32; 256];
        for (n, entry) in table.iter_mut().enumerate() {
            let mut c = n as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
            }
            *entry = c;
        }
        table
    });
    !bytes.iter().fold(!0u32, |c, &b| table[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8))
}

/// Writes `files` (path inside the archive, contents) as one ZIP archive.
/// Paths use `/`; entries are stored with a fixed 1980-01-01 timestamp so
/// the same model gives the same bytes.
pub fn write_zip(files: &[(String, Vec<u8>)]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, data) in files {
        if name.is_empty()
            || name.starts_with('/')
            || name.split('/').any(|part| part == "..")
            || name.len() > u16::MAX as usize
        {
            return Err(Error::InvalidInput { detail: format!("zip entry name {name:?} must be a relative path") });
        }
        if data.len() >= u32::MAX as usize || out.len() >= u32::MAX as usize {
            return Err(Error::InvalidInput {
                detail: format!("zip entry {name} is too large for a ZIP without ZIP64 (4 GiB)"),
            });
        }
        let crc = crc32(data);
        let offset = out.len() as u32;
        let fixed = |buf: &mut Vec<u8>| {
            buf.extend_from_slice(&20u16.to_le_bytes()); // version needed
            buf.extend_from_slice(&0x0800u16.to_le_bytes()); // flags: UTF-8 names
            buf.extend_from_slice(&0u16.to_le_bytes()); // method: stored
            buf.extend_from_slice(&0u16.to_le_bytes()); // time
            buf.extend_from_slice(&0x0021u16.to_le_bytes()); // date: 1980-01-01
            buf.extend_from_slice(&crc.to_le_bytes());
            buf.extend_from_slice(&(data.len() as u32).to_le_bytes());
            buf.extend_from_slice(&(data.len() as u32).to_le_bytes());
            buf.extend_from_slice(&(name.len() as u16).to_le_bytes());
            buf.extend_from_slice(&0u16.to_le_bytes()); // extra length
        };
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        fixed(&mut out);
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(data);

        central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        central.extend_from_slice(&20u16.to_le_bytes()); // version made by
        fixed(&mut central);
        central.extend_from_slice(&0u16.to_le_bytes()); // comment length
        central.extend_from_slice(&0u16.to_le_bytes()); // disk
        central.extend_from_slice(&0u16.to_le_bytes()); // internal attributes
        central.extend_from_slice(&0u32.to_le_bytes()); // external attributes
        central.extend_from_slice(&offset.to_le_bytes());
        central.extend_from_slice(name.as_bytes());
    }
    if files.len() > u16::MAX as usize {
        return Err(Error::InvalidInput {
            detail: format!("{} zip entries; at most 65535 without ZIP64", files.len()),
        });
    }
    let central_offset = out.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0, 0, 0, 0]); // disk numbers
    out.extend_from_slice(&(files.len() as u16).to_le_bytes());
    out.extend_from_slice(&(files.len() as u16).to_le_bytes());
    out.extend_from_slice(&(central.len() as u32).to_le_bytes());
    out.extend_from_slice(&central_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    Ok(out)
}

/// Reads back an archive of stored entries (what [`write_zip`] makes):
/// for the page's own share files and for tests.
pub fn read_stored_zip(file_name: &str, bytes: &[u8]) -> Result<Vec<(String, Vec<u8>)>> {
    let corrupt = |detail: &str| Error::CorruptFile { file: file_name.to_string(), detail: detail.to_string() };
    let u16_at = |at: usize| {
        bytes.get(at..at + 2).map(|b| u16::from_le_bytes([b[0], b[1]]) as usize).ok_or_else(|| corrupt("truncated"))
    };
    let u32_at = |at: usize| {
        bytes
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .ok_or_else(|| corrupt("truncated"))
    };
    let mut files = Vec::new();
    let mut at = 0;
    while bytes.get(at..at + 4) == Some(&0x0403_4b50u32.to_le_bytes()) {
        if u16_at(at + 8)? != 0 {
            return Err(corrupt("compressed entries are not supported here; only what Instant3D writes"));
        }
        let crc = u32_at(at + 14)? as u32;
        let size = u32_at(at + 18)?;
        let (name_len, extra_len) = (u16_at(at + 26)?, u16_at(at + 28)?);
        crate::limits::at_most(file_name, "ZIP entries", files.len() as u64 + 1, crate::limits::MAX_SHARE_ENTRIES)?;
        // Offsets in u64: `data_at + size` wraps a 32-bit usize in wasm.
        let name_at = at + 30;
        let data_at = name_at + name_len + extra_len;
        let name = bytes.get(name_at..name_at + name_len).ok_or_else(|| corrupt("truncated name"))?;
        if data_at as u64 + size as u64 > bytes.len() as u64 {
            return Err(corrupt("truncated entry"));
        }
        let data = &bytes[data_at..data_at + size];
        if crc32(data) != crc {
            return Err(corrupt("an entry's checksum does not match: the file is damaged"));
        }
        files.push((String::from_utf8_lossy(name).into_owned(), data.to_vec()));
        at = data_at + size;
    }
    if files.is_empty() {
        return Err(corrupt("not a ZIP archive"));
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn archives_round_trip_and_damage_is_caught() {
        let files = vec![
            ("sparse/cameras.txt".to_string(), b"# cameras\n".to_vec()),
            ("points.ply".to_string(), vec![0u8, 1, 2, 255]),
        ];
        let zip = write_zip(&files).unwrap();
        assert_eq!(&zip[..4], b"PK\x03\x04");
        assert_eq!(read_stored_zip("m.zip", &zip).unwrap(), files);
        let mut damaged = zip.clone();
        damaged[30 + "sparse/cameras.txt".len() + 2] ^= 0xFF;
        assert_eq!(read_stored_zip("m.zip", &damaged).unwrap_err().kind(), "corrupt-file");
        assert!(write_zip(&[("../etc/passwd".into(), vec![])]).is_err());
        assert_eq!(read_stored_zip("x.zip", b"hello").unwrap_err().kind(), "corrupt-file");
    }

    #[test]
    fn pythons_zipfile_reads_what_we_write() {
        // python3's zipfile is a second, independent reader; CI machines have python3 (the benches need it).
        let zip = write_zip(&[("a/b.txt".into(), b"hello zip".to_vec()), ("c.bin".into(), vec![7u8; 1000])]).unwrap();
        let path = std::env::temp_dir().join(format!("instant3d-zip-{}.zip", std::process::id()));
        std::fs::write(&path, zip).unwrap();
        let script = "import sys, zipfile\nz = zipfile.ZipFile(sys.argv[1])\nassert z.testzip() is None\nprint(z.read('a/b.txt').decode(), len(z.read('c.bin')))";
        let Ok(out) = std::process::Command::new("python3").args(["-c", script]).arg(&path).output() else { return };
        std::fs::remove_file(&path).ok();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "hello zip 1000");
    }
}
