//! What the fuzz targets share: their bodies as plain functions in
//! [`targets`] (also replayed natively by the main crate's
//! `tests/fuzz_replay.rs`), and the input splitters they use.

pub mod targets;

pub use targets::{join_by_lengths, split, split_by_lengths};
