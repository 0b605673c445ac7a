//! Surfaces from the radiance field (issue 10): an iso-surface of the
//! density on a regular grid ([`marching`]), cleaned ([`clean`]: small
//! components removed, optional decimation by vertex clustering), coloured
//! by the radiance field seen along each vertex normal, and a dense point
//! cloud fused from expected-termination depth at the training views
//! ([`radiance`]). [`raster`] draws meshes for silhouettes (IoU against
//! alpha masks) and shaded previews. Meshes are indexed (shared vertices);
//! the exporters live in `io` (PLY, OBJ, GLB). Natively the grid is split
//! over threads; under wasm32 it runs on the calling thread.

pub mod clean;
pub mod marching;
pub mod radiance;
pub mod raster;

pub use clean::{decimate, remove_small_components, MeshStats};
pub use marching::{extract_isosurface, GridOptions};
pub use radiance::{dense_points, mesh_from_field, DensePointOptions, FieldMeshOptions};

pub(crate) use crate::geometry::mesh::triangle_cross;
/// The mesh type lives in `geometry`, below `io`, whose exporters write it.
pub use crate::geometry::mesh::Mesh;
