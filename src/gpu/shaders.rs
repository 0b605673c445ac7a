//! The one place WGSL sources enter the crate. Each kernel file in
//! `shaders/` is named for what it computes and has a CPU twin beside the
//! Rust that launches it.

pub const RGBA_TO_GREY: &str = include_str!("../../shaders/rgba_to_grey.wgsl");
pub const POINT_SPLAT: &str = include_str!("../../shaders/point_splat.wgsl");
pub const SCALE_SPACE: &str = include_str!("../../shaders/scale_space.wgsl");
pub const SIFT_EXTREMA: &str = include_str!("../../shaders/sift_extrema.wgsl");
pub const SIFT_DESCRIBE: &str = include_str!("../../shaders/sift_describe.wgsl");
pub const MATCH_DESCRIPTORS: &str = include_str!("../../shaders/match_descriptors.wgsl");
// The NeRF's kernels (src/nerf/gpu).
pub const NERF_HASH_ENCODE: &str = include_str!("../../shaders/nerf_hash_encode.wgsl");
pub const NERF_HASH_BACKWARD: &str = include_str!("../../shaders/nerf_hash_backward.wgsl");
pub const NERF_FIXED_TO_FLOAT: &str = include_str!("../../shaders/nerf_fixed_to_float.wgsl");
pub const NERF_MLP_FORWARD: &str =
    concat!(include_str!("../../shaders/nerf_mlp_tiles.wgsl"), include_str!("../../shaders/nerf_mlp_forward.wgsl"));
pub const NERF_MLP_BACKWARD: &str =
    concat!(include_str!("../../shaders/nerf_mlp_tiles.wgsl"), include_str!("../../shaders/nerf_mlp_backward.wgsl"));
pub const NERF_MLP_WEIGHT_GRAD: &str = include_str!("../../shaders/nerf_mlp_weight_grad.wgsl");
pub const NERF_MLP_WEIGHT_REDUCE: &str = include_str!("../../shaders/nerf_mlp_weight_reduce.wgsl");
pub const NERF_RAY_GEN: &str =
    concat!(include_str!("../../shaders/nerf_pinhole.wgsl"), include_str!("../../shaders/nerf_ray_gen.wgsl"));
pub const NERF_RAY_DRAW: &str = concat!(
    include_str!("../../shaders/nerf_counter_rng.wgsl"),
    include_str!("../../shaders/nerf_pinhole.wgsl"),
    include_str!("../../shaders/nerf_ray_draw.wgsl")
);
pub const NERF_SAMPLER: &str = include_str!("../../shaders/nerf_sampler.wgsl");
pub const NERF_RAY_TERMINATE: &str = include_str!("../../shaders/nerf_ray_terminate.wgsl");
pub const NERF_BATCH_SCAN: &str =
    concat!(include_str!("../../shaders/nerf_workgroup_scan.wgsl"), include_str!("../../shaders/nerf_batch_scan.wgsl"));
pub const NERF_BATCH_TAIL: &str = include_str!("../../shaders/nerf_batch_tail.wgsl");
pub const NERF_BATCH_STATS: &str = include_str!("../../shaders/nerf_batch_stats.wgsl");
pub const NERF_COMPOSITE_FORWARD: &str = include_str!("../../shaders/nerf_composite_forward.wgsl");
pub const NERF_LOSS: &str = include_str!("../../shaders/nerf_loss.wgsl");
pub const NERF_COMPOSITE_BACKWARD: &str = include_str!("../../shaders/nerf_composite_backward.wgsl");
pub const NERF_ADAM: &str = include_str!("../../shaders/nerf_adam.wgsl");
pub const NERF_DENSITY_MAX: &str = include_str!("../../shaders/nerf_density_max.wgsl");
pub const NERF_OCCUPANCY_DECAY: &str = include_str!("../../shaders/nerf_occupancy_decay.wgsl");
pub const NERF_OCCUPANCY_BITS: &str = concat!(
    include_str!("../../shaders/nerf_occupancy_cells.wgsl"),
    include_str!("../../shaders/nerf_occupancy_bits.wgsl")
);
pub const NERF_OCCUPANCY_POINTS: &str = concat!(
    include_str!("../../shaders/nerf_counter_rng.wgsl"),
    include_str!("../../shaders/nerf_occupancy_cells.wgsl"),
    include_str!("../../shaders/nerf_workgroup_scan.wgsl"),
    include_str!("../../shaders/nerf_occupancy_points.wgsl")
);

/// Compiles a WGSL source into a module, labelled for error messages.
pub fn module(device: &wgpu::Device, label: &str, source: &str) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    })
}
