//! The seeded generator, kept at this path for the code and tests that name
//! `synthetic::rng`; it lives in [`crate::rng`], the one family.

pub use crate::rng::*;
