//! Instant3D: 3D reconstruction from photos, natively and in the browser.
//!
//! The crate is one library with layers that point one way, lowest first
//! (ARCHITECTURE.md says what each holds; `cargo xtask layers` checks it):
//!
//! ```text
//! error, limits                       (the one error type; what a file from outside may ask)
//! parallel, rng                       (the one thread pool rule and parallel map; the one seeded generator)
//! geometry                            (cameras, Rigid3, reconstructions, triangulation, the mesh type)
//! io                                  (images, COLMAP, PLY, transforms.json, glTF: the formats)
//! gpu                                 (device selection, the one place shaders load)
//! estimators                          (minimal solvers and the one RANSAC)
//! synthetic                           (seeded scenes and the rendered sample)
//! features -> sfm                     (SIFT and matching; mapping and bundle adjustment)
//! nerf -> mesh                        (the radiance field; its surfaces)
//! view                                (orbit camera and point-cloud rendering, GPU and CPU)
//! session                             (what a front end drives: images in, events out)
//! web (wasm32 only), bin/instant3d    (front ends; nothing else touches js-sys/web-sys)
//! ```
//!
//! Lower layers never name higher ones, and one module's files never name
//! each other in a circle. Every GPU kernel has a CPU twin and a parity test.

// `!(x > 0.0)` is how this crate says "not positive, or NaN": the negated
// comparison is the point, so the lint that asks for partial_cmp is off.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Index loops over small fixed-size matrices read like the equations they
// implement (essential matrix, Gram matrices, SIFT histograms).
#![allow(clippy::needless_range_loop)]

pub mod error;
pub mod estimators;
pub mod features;
pub mod geometry;
pub mod gpu;
pub mod io;
pub mod limits;
pub mod mesh;
pub mod nerf;
pub mod parallel;
pub mod rng;
pub mod session;
pub mod sfm;
pub mod synthetic;
pub mod view;

#[cfg(target_arch = "wasm32")]
pub mod web;

pub use error::{Error, Result};
