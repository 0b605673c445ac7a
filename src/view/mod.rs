//! The orbit view: a camera a person turns with the mouse, and a point cloud
//! drawn through it, on the GPU ([`gpu_points`]) or, where there is none, by
//! the CPU twin ([`cpu_points`]) into an RGBA buffer.

pub mod cloud;
pub mod cpu_points;
pub mod gpu_points;
pub mod model;
pub mod orbit;

pub use cloud::PointCloud;
pub use model::{model_cloud, DisplayFrame};
pub use orbit::OrbitCamera;

/// Background of the view, RGBA8 (a dark slate, so white and black points both show).
pub const BACKGROUND_RGBA: [u8; 4] = [24, 28, 36, 255];

/// Side of each drawn point in pixels (points are screen-aligned squares).
pub const DEFAULT_POINT_PX: f32 = 3.0;
