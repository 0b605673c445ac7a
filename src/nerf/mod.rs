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
//!
//! The page's worker, after SfM: [`scene::views_from_reconstruction`]
//! (pictures downscaled as it likes), `Trainer::new` with
//! [`TrainOptions::browser`] (16 MB, one thread), then `step_for(k)` between
//! progress messages, `render` for preview frames, `save_weights` for the
//! download / share file and [`weights::decode`] to view one. In wasm
//! everything runs on the calling thread. To use several Web Workers, give
//! each a trainer made the same way (options, seed, views); every step each
//! calls `partial_gradients(i, n)`, posts its `values` (a Float32Array,
//! transferable), sums all n in part order and calls `apply_gradients`;
//! the fields stay bit-identical, equal to one trainer on n threads (a test
//! checks it), so any worker can render or save.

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
pub mod render;
pub mod scene;
pub mod trainer;
pub mod weights;

pub use eval::{psnr, render_view, ssim};
pub use field::{Field, FieldOptions};
pub use scene::SceneBox;
pub use trainer::{StepReport, TrainOptions, TrainReport, TrainView, Trainer};
