//! The SIFT scale space on the GPU (`shaders/scale_space.wgsl`): every blur,
//! difference of Gaussians and octave decimation runs there, level by level,
//! and each level is read back for the CPU detector
//! ([`super::sift::detect_in_scale_space`]), so the GPU path finds what the
//! CPU twin ([`super::sift::build_scale_space_cpu`]) finds. Only the current
//! level, its predecessor and one scratch plane live on the GPU at a time.

use super::plane::{gaussian_kernel, Plane};
use super::sift::{check_input, detect_in_scale_space, octave_is_usable, plan_scale_space, ScaleSpace, ScaleSpacePlan, SiftFeatures, SiftOptions};
use crate::error::{Error, Result};
use crate::gpu::{dispatch_grid, readback, shaders, upload_buffer, ErrorScope, GpuContext};

const WORKGROUP_SIZE: u32 = 64;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    width: u32,
    height: u32,
    radius: u32,
    row_stride: u32,
    row_stride_source: u32,
    _pad: [u32; 3],
}

/// A plane resident on the GPU (the buffer handle is shared when cloned).
struct GpuPlane {
    buffer: wgpu::Buffer,
    width: usize,
    height: usize,
}

struct Kernels<'a> {
    gpu: &'a GpuContext,
    layout: wgpu::BindGroupLayout,
    blur_rows: wgpu::ComputePipeline,
    blur_columns: wgpu::ComputePipeline,
    subtract: wgpu::ComputePipeline,
    halve: wgpu::ComputePipeline,
    /// Bound where an entry point does not read that binding.
    placeholder: wgpu::Buffer,
}

impl<'a> Kernels<'a> {
    fn new(gpu: &'a GpuContext) -> Self {
        let device = &gpu.device;
        let storage = |binding: u32, read_only: bool| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Storage { read_only }, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("scale_space"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: false, min_binding_size: None },
                    count: None,
                },
                storage(1, true),
                storage(2, true),
                storage(3, true),
                storage(4, false),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scale_space"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let module = shaders::module(device, "scale_space", shaders::SCALE_SPACE);
        let pipeline = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let placeholder = upload_buffer(device, &gpu.queue, "scale_space placeholder", &[0u8; 4], wgpu::BufferUsages::STORAGE);
        Self {
            gpu,
            blur_rows: pipeline("blur_rows"),
            blur_columns: pipeline("blur_columns"),
            subtract: pipeline("subtract"),
            halve: pipeline("halve"),
            layout,
            placeholder,
        }
    }

    fn plane(&self, width: usize, height: usize) -> GpuPlane {
        let buffer = self.gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("scale_space plane"),
            size: (width * height * 4).max(4) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        GpuPlane { buffer, width, height }
    }

    fn upload(&self, plane: &Plane) -> GpuPlane {
        let gpu_plane = self.plane(plane.width, plane.height);
        self.gpu.queue.write_buffer(&gpu_plane.buffer, 0, bytemuck::cast_slice(&plane.data));
        gpu_plane
    }

    /// Records one dispatch writing `output` (its size is the dispatch size).
    #[allow(clippy::too_many_arguments)]
    fn dispatch(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        pipeline: &wgpu::ComputePipeline,
        input: &wgpu::Buffer,
        subtrahend: Option<&wgpu::Buffer>,
        weights: Option<&wgpu::Buffer>,
        output: &GpuPlane,
        extra: (u32, u32),
    ) {
        let count = (output.width * output.height) as u32;
        let (groups_x, groups_y) = dispatch_grid(count, WORKGROUP_SIZE, self.gpu.report.max_compute_workgroups_per_dimension);
        let params = Params {
            width: output.width as u32,
            height: output.height as u32,
            radius: extra.0,
            row_stride: groups_x * WORKGROUP_SIZE,
            row_stride_source: extra.1,
            _pad: [0; 3],
        };
        let params_buffer = upload_buffer(&self.gpu.device, &self.gpu.queue, "scale_space params", bytemuck::bytes_of(&params), wgpu::BufferUsages::UNIFORM);
        let bind_group = self.gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("scale_space"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: params_buffer.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: input.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: subtrahend.unwrap_or(&self.placeholder).as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: weights.unwrap_or(&self.placeholder).as_entire_binding() },
                wgpu::BindGroupEntry { binding: 4, resource: output.buffer.as_entire_binding() },
            ],
        });
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("scale_space"), timestamp_writes: None });
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(groups_x, groups_y, 1);
    }

    /// Gaussian blur of `input` into a new plane, through a scratch plane.
    fn blur(&self, encoder: &mut wgpu::CommandEncoder, input: &GpuPlane, sigma: f32) -> GpuPlane {
        let kernel = gaussian_kernel(sigma);
        let radius = (kernel.len() / 2) as u32;
        let weights = upload_buffer(&self.gpu.device, &self.gpu.queue, "scale_space weights", bytemuck::cast_slice(&kernel), wgpu::BufferUsages::STORAGE);
        let rows = self.plane(input.width, input.height);
        self.dispatch(encoder, &self.blur_rows, &input.buffer, None, Some(&weights), &rows, (radius, 0));
        let out = self.plane(input.width, input.height);
        self.dispatch(encoder, &self.blur_columns, &rows.buffer, None, Some(&weights), &out, (radius, 0));
        out
    }

    fn minus(&self, encoder: &mut wgpu::CommandEncoder, a: &GpuPlane, b: &GpuPlane) -> GpuPlane {
        let out = self.plane(a.width, a.height);
        self.dispatch(encoder, &self.subtract, &a.buffer, Some(&b.buffer), None, &out, (0, 0));
        out
    }

    fn half(&self, encoder: &mut wgpu::CommandEncoder, input: &GpuPlane) -> GpuPlane {
        let out = self.plane((input.width / 2).max(1), (input.height / 2).max(1));
        self.dispatch(encoder, &self.halve, &input.buffer, None, None, &out, (input.width as u32, input.height as u32));
        out
    }

    /// Submits `encoder`, checks it for errors, and reads `planes` back.
    async fn finish(&self, encoder: wgpu::CommandEncoder, scope: ErrorScope, planes: &[&GpuPlane]) -> Result<Vec<Plane>> {
        self.gpu.queue.submit([encoder.finish()]);
        scope.check("scale space").await?;
        let mut out = Vec::with_capacity(planes.len());
        for plane in planes {
            let bytes = readback::read_buffer(&self.gpu.device, &self.gpu.queue, &plane.buffer, (plane.width * plane.height * 4) as u64).await?;
            out.push(Plane::from_pixels(plane.width, plane.height, bytemuck::cast_slice(&bytes).to_vec()));
        }
        Ok(out)
    }
}

/// GPU twin of [`super::sift::build_scale_space_cpu`].
pub async fn build_scale_space_gpu(gpu: &GpuContext, plan: &ScaleSpacePlan) -> Result<ScaleSpace> {
    let bytes = (plan.base.width * plan.base.height * 4) as u64;
    if bytes > gpu.report.max_storage_buffer_binding_size {
        return Err(Error::Gpu { detail: format!("a {}x{} scale space exceeds this GPU's buffer limit", plan.base.width, plan.base.height) });
    }
    let kernels = Kernels::new(gpu);
    let s = plan.octave_resolution;
    let mut space = ScaleSpace { gaussians: Vec::new(), dogs: Vec::new(), image_per_octave0: plan.image_per_octave0 };
    let mut carried: Option<GpuPlane> = None;
    for _ in 0..plan.octaves {
        let scope = ErrorScope::push(&gpu.device);
        let mut encoder = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("scale_space octave") });
        let first = match &carried {
            None => {
                let base = kernels.upload(&plan.base);
                kernels.blur(&mut encoder, &base, plan.initial_blur)
            }
            Some(previous) => kernels.half(&mut encoder, previous),
        };
        if !octave_is_usable(first.width, first.height) {
            break;
        }
        let mut gaussians = kernels.finish(encoder, scope, &[&first]).await?;
        let mut dogs = Vec::with_capacity(s + 2);
        let mut previous = first;
        for (level, sigma) in plan.increments.iter().enumerate() {
            let scope = ErrorScope::push(&gpu.device);
            let mut encoder = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("scale_space level") });
            let next = kernels.blur(&mut encoder, &previous, *sigma);
            let dog = kernels.minus(&mut encoder, &next, &previous);
            let mut planes = kernels.finish(encoder, scope, &[&next, &dog]).await?;
            dogs.push(planes.pop().expect("two planes were read back"));
            gaussians.push(planes.pop().expect("two planes were read back"));
            if level + 1 == s {
                // Gaussian level s (twice the base blur) starts the next octave.
                carried = Some(GpuPlane { buffer: next.buffer.clone(), width: next.width, height: next.height });
            }
            previous = next;
        }
        space.gaussians.push(gaussians);
        space.dogs.push(dogs);
    }
    Ok(space)
}

/// GPU version of [`super::detect_and_describe`]: the scale space on the
/// GPU, detection and description on the CPU.
pub async fn detect_and_describe_gpu(gpu: &GpuContext, width: usize, height: usize, pixels: &[f32], options: &SiftOptions) -> Result<SiftFeatures> {
    if !check_input(width, height, pixels, options)? {
        return Ok(SiftFeatures::default());
    }
    let plan = plan_scale_space(width, height, pixels, options);
    Ok(detect_in_scale_space(&build_scale_space_gpu(gpu, &plan).await?, options))
}
