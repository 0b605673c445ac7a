//! The one place WGSL sources enter the crate. Each kernel file in
//! `shaders/` is named for what it computes and has a CPU twin beside the
//! Rust that launches it.

pub const RGBA_TO_GREY: &str = include_str!("../../shaders/rgba_to_grey.wgsl");
pub const POINT_SPLAT: &str = include_str!("../../shaders/point_splat.wgsl");
pub const SCALE_SPACE: &str = include_str!("../../shaders/scale_space.wgsl");
pub const SIFT_EXTREMA: &str = include_str!("../../shaders/sift_extrema.wgsl");
pub const SIFT_DESCRIBE: &str = include_str!("../../shaders/sift_describe.wgsl");
pub const MATCH_DESCRIPTORS: &str = include_str!("../../shaders/match_descriptors.wgsl");

/// Compiles a WGSL source into a module, labelled for error messages.
pub fn module(device: &wgpu::Device, label: &str, source: &str) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    })
}
