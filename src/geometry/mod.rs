//! Camera models, rigid transforms and triangulation, in f64 with nalgebra.
//! Everything the estimators, SfM and exports agree on about how a 3D point
//! becomes a pixel lives here.

pub mod camera;
pub mod least_squares;
pub mod mesh;
pub mod reconstruction;
pub mod rigid;
pub mod triangulation;

pub use camera::{Camera, CameraModel};
pub use mesh::Mesh;
pub use reconstruction::{Image, Keypoint, Point3D, Reconstruction, TrackElement};
pub use rigid::{look_at, Rigid3};
