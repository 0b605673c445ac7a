//! What the fuzz targets share: splitting one input into several files, and
//! the property every reader must have (an answer, never a panic, within the
//! memory cap libFuzzer is given).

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
        let len = u32::from_le_bytes(data[4 * i..4 * i + 4].try_into().unwrap()) as usize;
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
