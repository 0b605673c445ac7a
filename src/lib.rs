//! Instant3D: 3D reconstruction from photos, natively and in the browser.
//!
//! The crate is one library with layers that point one way:
//!
//! ```text
//! geometry -> estimators -> features / sfm -> nerf      (the numerical core, f64 SfM, f32 NeRF)
//! nerf -> mesh                                         (iso-surfaces, dense points, mesh rasteriser)
//! gpu                                                  (device selection, the one place shaders load)
//! io                                                   (images, COLMAP, PLY, transforms.json: the edge)
//! error, limits                                        (named by every layer: the error type, what a file may ask for)
//! view                                                 (orbit camera and point-cloud rendering, GPU and CPU)
//! session                                              (what a front end drives: images in, events out)
//! web (wasm32 only), bin/instant3d (native CLI)         (front ends; nothing else touches js-sys/web-sys)
//! ```
//!
//! Lower layers never name higher ones. Every GPU kernel under `gpu` or `view`
//! has a CPU twin in the same module and a parity test.

pub mod error;
pub mod estimators;
pub mod features;
pub mod geometry;
pub mod gpu;
pub mod io;
pub mod limits;
pub mod mesh;
pub mod nerf;
pub mod session;
pub mod sfm;
pub mod synthetic;
pub mod view;

#[cfg(target_arch = "wasm32")]
pub mod web;

pub use error::{Error, Result};
