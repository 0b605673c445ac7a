//! The CPU reference NeRF (issue 7): an instant-ngp-style radiance field
//! (multiresolution hash encoding, small MLPs, truncated-exp density,
//! sigmoid colour, SH view encoding), an occupancy grid for empty-space
//! skipping, ray marching with early termination and analytic backward,
//! Adam training over random rays, and evaluation (PSNR, SSIM). It runs
//! natively on all cores and in wasm on one thread; the WebGPU path mirrors
//! it kernel by kernel. `scene` is where the f64 SfM world becomes f32.
//!
//! Typical use: build a [`scene::SceneBox`] and [`trainer::TrainView`]s,
//! make a [`trainer::Trainer`], call `step()` until time is up, then render
//! views with [`eval::render_view`] and score them with [`eval::psnr`] and
//! [`eval::ssim`]. Defaults and the 64 MB budget are stated in [`field`].

pub mod activations;
#[cfg(not(target_arch = "wasm32"))]
pub mod cli;
pub mod encoding;
pub mod eval;
pub mod field;
pub mod gpu;
pub mod hash_grid;
pub mod mlp;
pub mod occupancy;
pub mod parallel;
pub mod render;
pub mod scene;
pub mod trainer;

pub use eval::{psnr, render_view, ssim};
pub use field::{Field, FieldOptions};
pub use scene::SceneBox;
pub use trainer::{StepReport, TrainOptions, TrainView, Trainer};
