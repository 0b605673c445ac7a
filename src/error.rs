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
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::UnsupportedFormat { file, format, hint } => {
                write!(f, "{file}: {format} is not supported. {hint}")
            }
            Error::CorruptFile { file, detail } => write!(
                f,
                "{file}: the file is damaged or incomplete ({detail}). Copy it again from the camera or re-export it."
            ),
            Error::GpuUnavailable { detail } => write!(
                f,
                "No GPU is available ({detail}); continuing on the CPU, which is slower. \
                 For WebGPU use a current Chrome, Edge or Safari, or enable WebGPU in your browser's settings."
            ),
            Error::Gpu { detail } => write!(f, "The GPU reported an error: {detail}"),
            Error::InvalidInput { detail } => write!(f, "{detail}"),
            Error::Io { path, detail } => write!(f, "{path}: {detail}"),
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
        }
    }
}
