//! The crate's one error type. Every message says what went wrong *and what
//! the user can do about it*, because front ends show it as-is.

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// A file's bytes are not a format we decode. `hint` says what to do.
    UnsupportedFormat { file: String, format: String, hint: String },
    /// A file claims to be a format we decode but its bytes are broken.
    CorruptFile { file: String, detail: String },
    /// No GPU adapter (no WebGPU in this browser, or no Vulkan/Metal/DX12 natively).
    GpuUnavailable { detail: String },
    /// The GPU was there but an operation on it failed.
    Gpu { detail: String },
    /// An input that the API cannot work with (empty, out of range).
    InvalidInput { detail: String },
    /// Reading or writing a file failed (native only).
    Io { path: String, detail: String },
    /// A file asks for more than a limit in [`crate::limits`] allows.
    LimitExceeded { file: String, limit: &'static str, value: u64, max: u64 },
}

/// What to do about a damaged file depends on where it came from: a photo is
/// copied again from the camera; a share, weight, model or JSON file is
/// asked for again from whoever made it.
fn remedy(file: &str) -> &'static str {
    let ext = file.rsplit_once('.').map(|(_, e)| e.to_ascii_lowercase()).unwrap_or_default();
    if matches!(
        ext.as_str(),
        "jpg" | "jpeg" | "png" | "heic" | "heif" | "avif" | "webp" | "pgm" | "ppm" | "pnm" | "tif" | "tiff" | "gif"
    ) {
        "Copy it again from the camera or re-export it."
    } else {
        "Ask whoever sent it for a fresh copy, or export it again."
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Reading or writing `path` failed with `err`: the one way an
    /// [`Error::Io`] is made, so every front end words it the same.
    pub fn io(path: impl AsRef<std::path::Path>, err: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().display().to_string(), detail: err.to_string() }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::UnsupportedFormat { file, format, hint } => {
                write!(f, "{file}: {format} is not supported. {hint}")
            }
            Error::CorruptFile { file, detail } => write!(f, "{file}: the file is damaged or incomplete ({detail}). {}", remedy(file)),
            Error::GpuUnavailable { detail } => write!(
                f,
                "No GPU is available ({detail}); continuing on the CPU, which is slower. \
                 For WebGPU use a current Chrome, Edge or Safari, or enable WebGPU in your browser's settings."
            ),
            Error::Gpu { detail } => write!(f, "The GPU reported an error: {detail}"),
            Error::InvalidInput { detail } => write!(f, "{detail}"),
            Error::Io { path, detail } => write!(f, "{path}: {detail}"),
            Error::LimitExceeded { file, limit, value, max } => write!(
                f,
                "{file}: it asks for {value} {limit}, more than the {max} this build allows; it was not opened. If you made it yourself, export it again with smaller settings."
            ),
        }
    }
}

impl std::error::Error for Error {}

impl Error {
    /// A short stable name for the kind of error, for front ends and tests.
    pub fn kind(&self) -> &'static str {
        match self {
            Error::UnsupportedFormat { .. } => "unsupported-format",
            Error::CorruptFile { .. } => "corrupt-file",
            Error::GpuUnavailable { .. } => "gpu-unavailable",
            Error::Gpu { .. } => "gpu",
            Error::InvalidInput { .. } => "invalid-input",
            Error::Io { .. } => "io",
            Error::LimitExceeded { .. } => "limit-exceeded",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_damaged_file_gets_advice_that_fits_where_it_came_from() {
        let photo = Error::CorruptFile { file: "IMG 1.JPG".into(), detail: "x".into() }.to_string();
        assert!(photo.contains("from the camera"), "{photo}");
        for file in ["model.instant3d", "NeRF weight file", "transforms.json", "images.bin"] {
            let text = Error::CorruptFile { file: file.into(), detail: "x".into() }.to_string();
            assert!(!text.contains("camera") && text.contains("fresh copy"), "{text}");
        }
    }
}
