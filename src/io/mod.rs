//! The edge of the crate: bytes in and out. Image decoding, and the formats of
//! the field (COLMAP models, PLY, transforms.json, glTF).

pub mod colmap;
pub mod image;
pub mod ply;
