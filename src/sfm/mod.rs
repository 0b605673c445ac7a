//! Structure from motion: tracks over verified matches, the incremental
//! mapper (COLMAP's order of calls) and the bundle adjustment it runs, plus
//! the similarity alignment used to compare a model with a reference.

pub mod alignment;
pub mod bundle_adjustment;
pub mod evaluation;
pub mod mapper;
pub mod matching;
pub mod observer;
pub mod pipeline;
pub mod sanity;
pub mod self_calibration;
#[cfg(test)]
pub(crate) mod test_support;
pub mod tracks;

#[cfg(not(target_arch = "wasm32"))]
pub mod cli;
