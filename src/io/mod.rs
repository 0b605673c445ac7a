//! The edge of the crate: bytes in and out. Image decoding, and the formats of
//! the field (COLMAP models, PLY, transforms.json, glTF).

pub mod colmap;
pub mod containers;
pub mod exif;
pub mod gltf;
pub mod ground_truth;
pub mod image;
pub mod json;
pub mod obj;
pub mod ply;
pub mod transforms_json;
pub mod zip;
