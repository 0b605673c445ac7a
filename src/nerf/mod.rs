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
//! everything runs on the calling thread. To use several Web Workers, the
//! trainer's worker calls [`trainer::Trainer::share_step`] each step and
//! posts [`trainer::Trainer::params`] and one share of the batch to each of
//! the others, which trace it with a [`trainer::ShareTracer`] (no photos,
//! no optimiser state) and post the gradient back; the trainer traces its
//! own share and [`trainer::Trainer::finish_shared_step`] sums them in share
//! order. The field is bit for bit the one a trainer gets with as many
//! gradient chunks as workers (a test checks it).

pub mod activations;
pub mod adam;
pub mod encoding;
pub mod eval;
pub mod field;
pub mod gpu;
pub mod hash_grid;
pub mod mlp;
pub mod occupancy;
pub mod photo_corrections;
pub mod render;
pub mod scene;
pub mod trainer;
pub mod weights;

pub use eval::{psnr, render_view, ssim};
pub use field::{Field, FieldOptions};
pub use scene::SceneBox;
pub use trainer::{StepReport, TrainOptions, TrainReport, TrainView, Trainer};
