//! Point cloud rendering through wgpu: instanced squares with a depth test
//! (`shaders/point_splat.wgsl`), onto a canvas surface or an offscreen
//! texture. Its CPU twin is [`super::cpu_points::render`].

use glam::Mat4;

use super::PointCloud;
use crate::error::{Error, Result};
use crate::gpu::{readback, shaders, upload_buffer, GpuContext};

const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Bytes per point in the instance buffer: xyz f32 then RGBA8.
const VERTEX_STRIDE: u64 = 16;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ViewUniform {
    clip_from_world: [[f32; 4]; 4],
    viewport_px: [f32; 2],
    point_px: f32,
    _pad: f32,
}

pub struct GpuPointRenderer {
    pipeline: wgpu::RenderPipeline,
    uniform: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    points: Option<(wgpu::Buffer, u32)>,
    depth: Option<(wgpu::TextureView, u32, u32)>,
    pub format: wgpu::TextureFormat,
}

impl GpuPointRenderer {
    /// A renderer that draws into textures of `format`.
    pub fn new(device: &wgpu::Device, format: wgpu::TextureFormat) -> Self {
        let module = shaders::module(device, "point_splat", shaders::POINT_SPLAT);
        let attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Unorm8x4];
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("point_splat"),
            layout: None,
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: VERTEX_STRIDE,
                    step_mode: wgpu::VertexStepMode::Instance,
                    attributes: &attributes,
                })],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Greater),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState { format, blend: None, write_mask: wgpu::ColorWrites::ALL })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("point_splat view"),
            size: std::mem::size_of::<ViewUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("point_splat view"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() }],
        });
        Self { pipeline, uniform, bind_group, points: None, depth: None, format }
    }

    /// Uploads the cloud to draw from now on.
    pub fn set_cloud(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, cloud: &PointCloud) {
        self.points = (!cloud.is_empty()).then(|| {
            let vertices = cloud.gpu_vertices();
            let buffer = upload_buffer(
                device,
                queue,
                "point_splat points",
                bytemuck::cast_slice(&vertices),
                wgpu::BufferUsages::VERTEX,
            );
            (buffer, cloud.len() as u32)
        });
    }

    /// Clears `target` (of this renderer's format, `width` x `height`) to
    /// `background` and draws the cloud.
    #[allow(clippy::too_many_arguments)]
    pub fn draw(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        target: &wgpu::TextureView,
        (width, height): (u32, u32),
        clip_from_world: &Mat4,
        point_px: f32,
        background: [u8; 4],
    ) {
        if !matches!(&self.depth, Some((_, w, h)) if *w == width && *h == height) {
            let depth = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("point_splat depth"),
                size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: DEPTH_FORMAT,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
                view_formats: &[],
            });
            self.depth = Some((depth.create_view(&Default::default()), width, height));
        }
        let uniform = ViewUniform {
            clip_from_world: clip_from_world.to_cols_array_2d(),
            viewport_px: [width as f32, height as f32],
            point_px,
            _pad: 0.0,
        };
        queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&uniform));
        let clear = wgpu::Color {
            r: background[0] as f64 / 255.0,
            g: background[1] as f64 / 255.0,
            b: background[2] as f64 / 255.0,
            a: background[3] as f64 / 255.0,
        };
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("point_splat") });
        {
            let depth_view = &self.depth.as_ref().expect("depth texture was created above").0;
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("point_splat"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: target,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations { load: wgpu::LoadOp::Clear(clear), store: wgpu::StoreOp::Store },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: depth_view,
                    depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(0.0), store: wgpu::StoreOp::Discard }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            if let Some((buffer, count)) = &self.points {
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &self.bind_group, &[]);
                pass.set_vertex_buffer(0, buffer.slice(..));
                pass.draw(0..6, 0..*count);
            }
        }
        queue.submit([encoder.finish()]);
    }
}

/// Renders `cloud` offscreen and reads the RGBA8 pixels back: for tests,
/// screenshots and turntable exports.
pub async fn render_to_rgba(
    gpu: &GpuContext,
    cloud: &PointCloud,
    clip_from_world: &Mat4,
    width: u32,
    height: u32,
    point_px: f32,
    background: [u8; 4],
) -> Result<Vec<u8>> {
    let device = &gpu.device;
    let scope = crate::gpu::ErrorScope::push(device);
    let format = wgpu::TextureFormat::Rgba8Unorm;
    let texture = device.create_texture(&wgpu::TextureDescriptor {
        label: Some("offscreen points"),
        size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        view_formats: &[],
    });
    let mut renderer = GpuPointRenderer::new(device, format);
    renderer.set_cloud(device, &gpu.queue, cloud);
    renderer.draw(
        device,
        &gpu.queue,
        &texture.create_view(&Default::default()),
        (width, height),
        clip_from_world,
        point_px,
        background,
    );

    // Rows of a texture copy are padded to 256 bytes.
    let row_bytes = width * 4;
    let padded_row = row_bytes.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    let staging = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("offscreen points readback"),
        size: padded_row as u64 * height as u64,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder =
        device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("offscreen readback") });
    encoder.copy_texture_to_buffer(
        wgpu::TexelCopyTextureInfo {
            texture: &texture,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        wgpu::TexelCopyBufferInfo {
            buffer: &staging,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(padded_row),
                rows_per_image: Some(height),
            },
        },
        wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
    );
    gpu.queue.submit([encoder.finish()]);
    scope.check("point rendering").await?;
    let padded = readback::map_and_copy(device, &staging).await?;
    if padded.len() < (padded_row * height) as usize {
        return Err(Error::Gpu { detail: "offscreen readback came back short".into() });
    }
    Ok(padded.chunks_exact(padded_row as usize).flat_map(|row| &row[..row_bytes as usize]).copied().collect())
}
