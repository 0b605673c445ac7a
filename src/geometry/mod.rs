//! Camera models, rigid transforms and triangulation, in f64 with nalgebra.
//! Everything the estimators, SfM and exports agree on about how a 3D point
//! becomes a pixel lives here.
pub mod triangulation;
