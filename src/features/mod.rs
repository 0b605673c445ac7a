//! Features: scale-invariant keypoints with 128-D descriptors (SIFT, Lowe
//! 2004, with RootSIFT normalisation) and nearest-neighbour matching with
//! Lowe's ratio test and a mutual check. Correspondences are what every
//! later stage lives on.
//!
//! Keypoint coordinates follow COLMAP: the centre of the top-left pixel is
//! (0.5, 0.5), so they go straight into the camera models.

#[cfg(not(target_arch = "wasm32"))]
pub mod cli;
pub mod evaluation;
pub mod gpu_matching;
pub mod gpu_sift;
pub mod matching;
pub mod pairs;
pub mod plane;
pub mod sift;

pub use matching::{match_descriptors, MatchOptions};
pub use plane::Plane;
pub use sift::{detect_and_describe, Keypoint, SiftFeatures, SiftOptions};
