//! Synthetic scenes with exact ground truth, for tests and the page's demo
//! sample. Seeded, so a test sees the same scene every run.

pub mod render;
pub mod rng;
pub mod scene;

pub use rng::Rng;
