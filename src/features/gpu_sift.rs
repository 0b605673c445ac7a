//! SIFT on the GPU. The scale space (`shaders/scale_space.wgsl`: blurs,
//! differences of Gaussians, octave decimation), the DoG extrema with their
//! refinement and tests (`shaders/sift_extrema.wgsl`), orientations and
//! descriptors (`shaders/sift_describe.wgsl`) all run there. The CPU only
//! sorts the extrema into the CPU twin's order, applies the feature budget
//! (a sort over a few thousand records) and unpacks the results, so the GPU
//! path finds what [`super::sift::detect_and_describe`] finds.
//!
//! [`build_scale_space_gpu`] reads every level back, for the parity test.

use super::plane::{gaussian_kernel, Plane};
use super::sift::{
    check_input, octave_is_usable, plan_scale_space, select_candidates, to_keypoint, Candidate, ScaleSpace,
    ScaleSpacePlan, SiftFeatures, SiftOptions, DESCRIPTOR_LEN,
};
use crate::error::{Error, Result};
use crate::gpu::{dispatch_grid, output_buffer, readback, shaders, upload_buffer, ErrorScope, GpuContext};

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
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("scale_space"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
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
        let placeholder =
            upload_buffer(device, &gpu.queue, "scale_space placeholder", &[0u8; 4], wgpu::BufferUsages::STORAGE);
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
        let (groups_x, groups_y) =
            dispatch_grid(count, WORKGROUP_SIZE, self.gpu.report.max_compute_workgroups_per_dimension);
        let params = Params {
            width: output.width as u32,
            height: output.height as u32,
            radius: extra.0,
            row_stride: groups_x * WORKGROUP_SIZE,
            row_stride_source: extra.1,
            _pad: [0; 3],
        };
        let params_buffer = upload_buffer(
            &self.gpu.device,
            &self.gpu.queue,
            "scale_space params",
            bytemuck::bytes_of(&params),
            wgpu::BufferUsages::UNIFORM,
        );
        let bind_group = self.gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("scale_space"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: params_buffer.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: input.as_entire_binding() },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: subtrahend.unwrap_or(&self.placeholder).as_entire_binding(),
                },
                wgpu::BindGroupEntry { binding: 3, resource: weights.unwrap_or(&self.placeholder).as_entire_binding() },
                wgpu::BindGroupEntry { binding: 4, resource: output.buffer.as_entire_binding() },
            ],
        });
        let mut pass = encoder
            .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("scale_space"), timestamp_writes: None });
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(groups_x, groups_y, 1);
    }

    /// Gaussian blur of `input` into a new plane, through a scratch plane.
    fn blur(&self, encoder: &mut wgpu::CommandEncoder, input: &GpuPlane, sigma: f32) -> GpuPlane {
        let kernel = gaussian_kernel(sigma);
        let radius = (kernel.len() / 2) as u32;
        let weights = upload_buffer(
            &self.gpu.device,
            &self.gpu.queue,
            "scale_space weights",
            bytemuck::cast_slice(&kernel),
            wgpu::BufferUsages::STORAGE,
        );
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
    async fn finish(
        &self,
        encoder: wgpu::CommandEncoder,
        scope: ErrorScope,
        planes: &[&GpuPlane],
    ) -> Result<Vec<Plane>> {
        self.gpu.queue.submit([encoder.finish()]);
        scope.check("scale space").await?;
        let mut out = Vec::with_capacity(planes.len());
        for plane in planes {
            let bytes = readback::read_buffer(
                &self.gpu.device,
                &self.gpu.queue,
                &plane.buffer,
                (plane.width * plane.height * 4) as u64,
            )
            .await?;
            out.push(Plane::from_pixels(plane.width, plane.height, bytemuck::cast_slice(&bytes).to_vec()));
        }
        Ok(out)
    }
}

/// GPU twin of [`super::sift::build_scale_space_cpu`].
pub async fn build_scale_space_gpu(gpu: &GpuContext, plan: &ScaleSpacePlan) -> Result<ScaleSpace> {
    let bytes = (plan.base.width * plan.base.height * 4) as u64;
    if bytes > gpu.report.max_storage_buffer_binding_size {
        return Err(Error::Gpu {
            detail: format!("a {}x{} scale space exceeds this GPU's buffer limit", plan.base.width, plan.base.height),
        });
    }
    let kernels = Kernels::new(gpu);
    let s = plan.octave_resolution;
    let mut space = ScaleSpace { gaussians: Vec::new(), dogs: Vec::new(), image_per_octave0: plan.image_per_octave0 };
    let mut carried: Option<GpuPlane> = None;
    for _ in 0..plan.octaves {
        let scope = ErrorScope::push(&gpu.device);
        let mut encoder =
            gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("scale_space octave") });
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
            let mut encoder =
                gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("scale_space level") });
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

/// Orientation slots per keypoint in `shaders/sift_describe.wgsl`.
const MAX_ORIENTATION_SLOTS: usize = 8;
/// Words per keypoint in the orientation buffer: a count, then the slots.
const ORIENTATION_STRIDE: usize = 1 + MAX_ORIENTATION_SLOTS;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ExtremaParams {
    width: u32,
    height: u32,
    row_stride: u32,
    capacity: u32,
    scales: u32,
    layer: u32,
    prefilter: f32,
    contrast_threshold: f32,
    edge_threshold: f32,
    sigma: f32,
    _pad: [u32; 2],
}

/// One refined extremum as `shaders/sift_extrema.wgsl` writes it.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Found {
    x: f32,
    y: f32,
    sigma: f32,
    response: f32,
    pixel: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DescribeParams {
    width: u32,
    height: u32,
    count: u32,
    max_orientations: u32,
    row_stride: u32,
    _pad: [u32; 3],
}

/// The detection and description pipelines (layouts derived from the shaders).
struct Detector<'a> {
    gpu: &'a GpuContext,
    extrema: wgpu::ComputePipeline,
    orientations: wgpu::ComputePipeline,
    describe: wgpu::ComputePipeline,
}

impl<'a> Detector<'a> {
    fn new(gpu: &'a GpuContext) -> Self {
        let device = &gpu.device;
        let pipeline = |module: &wgpu::ShaderModule, entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let extrema = shaders::module(device, "sift_extrema", shaders::SIFT_EXTREMA);
        let describe = shaders::module(device, "sift_describe", shaders::SIFT_DESCRIBE);
        Self {
            gpu,
            extrema: pipeline(&extrema, "main"),
            orientations: pipeline(&describe, "assign_orientations"),
            describe: pipeline(&describe, "describe"),
        }
    }

    fn dispatch(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        pipeline: &wgpu::ComputePipeline,
        buffers: &[&wgpu::Buffer],
        groups: (u32, u32),
    ) {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        let bind_group = self.gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("sift"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        let mut pass =
            encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("sift"), timestamp_writes: None });
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(groups.0, groups.1, 1);
    }

    /// Records the extremum search on DoG layer `layer` (with its neighbours
    /// below and above); returns the output and counter buffers.
    #[allow(clippy::too_many_arguments)]
    fn record_extrema(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        dogs: [&GpuPlane; 3],
        layer: usize,
        capacity: usize,
        options: &SiftOptions,
    ) -> (wgpu::Buffer, wgpu::Buffer) {
        let (device, queue) = (&self.gpu.device, &self.gpu.queue);
        let (w, h) = (dogs[1].width, dogs[1].height);
        let groups =
            dispatch_grid((w * h) as u32, WORKGROUP_SIZE, self.gpu.report.max_compute_workgroups_per_dimension);
        let s = options.octave_resolution;
        let params = ExtremaParams {
            width: w as u32,
            height: h as u32,
            row_stride: groups.0 * WORKGROUP_SIZE,
            capacity: capacity as u32,
            scales: s as u32,
            layer: layer as u32,
            prefilter: 0.5 * options.contrast_threshold / s as f32,
            contrast_threshold: options.contrast_threshold,
            edge_threshold: options.edge_threshold,
            sigma: options.sigma,
            _pad: [0; 2],
        };
        let params = upload_buffer(
            device,
            queue,
            "sift_extrema params",
            bytemuck::bytes_of(&params),
            wgpu::BufferUsages::UNIFORM,
        );
        let found = output_buffer(device, "sift_extrema found", (capacity * std::mem::size_of::<Found>()) as u64);
        let counter = upload_buffer(
            device,
            queue,
            "sift_extrema counter",
            &[0u8; 4],
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        );
        self.dispatch(
            encoder,
            &self.extrema,
            &[&params, &dogs[0].buffer, &dogs[1].buffer, &dogs[2].buffer, &found, &counter],
            groups,
        );
        (found, counter)
    }
}

/// GPU version of [`super::detect_and_describe`]: the same keypoints and
/// descriptors, computed on the GPU (see the module doc).
pub async fn detect_and_describe_gpu(
    gpu: &GpuContext,
    width: usize,
    height: usize,
    pixels: &[f32],
    options: &SiftOptions,
) -> Result<SiftFeatures> {
    if !check_input(width, height, pixels, options)? {
        return Ok(SiftFeatures::default());
    }
    if options.max_orientations > MAX_ORIENTATION_SLOTS {
        return Err(Error::InvalidInput {
            detail: format!(
                "the GPU SIFT keeps at most {MAX_ORIENTATION_SLOTS} orientations per keypoint; lower max_orientations"
            ),
        });
    }
    let plan = plan_scale_space(width, height, pixels, options);
    let bytes = (plan.base.width * plan.base.height * 4) as u64;
    if bytes > gpu.report.max_storage_buffer_binding_size {
        return Err(Error::Gpu {
            detail: format!(
                "a {}x{} scale space exceeds this GPU's buffer limit; lower the working size or turn off upsampling",
                plan.base.width, plan.base.height
            ),
        });
    }
    let kernels = Kernels::new(gpu);
    let detector = Detector::new(gpu);
    let s = plan.octave_resolution;
    // Gaussian levels 1..=s of each octave, where keypoints are described.
    let mut kept: Vec<Vec<GpuPlane>> = Vec::new();
    let mut candidates: Vec<Candidate> = Vec::new();
    let mut carried: Option<GpuPlane> = None;
    for octave in 0..plan.octaves {
        let scope = ErrorScope::push(&gpu.device);
        let mut encoder =
            gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("sift octave") });
        let first = match &carried {
            None => kernels.blur(&mut encoder, &kernels.upload(&plan.base), plan.initial_blur),
            Some(previous) => kernels.half(&mut encoder, previous),
        };
        if !octave_is_usable(first.width, first.height) {
            break;
        }
        let (w, h) = (first.width, first.height);
        let mut levels = vec![first];
        let mut dogs = Vec::with_capacity(s + 2);
        for sigma in &plan.increments {
            let previous = levels.last().expect("an octave starts with its base");
            let next = kernels.blur(&mut encoder, previous, *sigma);
            dogs.push(kernels.minus(&mut encoder, &next, previous));
            levels.push(next);
        }
        // Typical layers hold well under 1 % of their pixels as extrema; a
        // layer that overflows is searched again with room for all of them.
        let mut capacity = vec![(w * h / 32).max(1024); s + 1];
        let mut searches: Vec<(wgpu::Buffer, wgpu::Buffer)> = (1..=s)
            .map(|layer| {
                detector.record_extrema(
                    &mut encoder,
                    [&dogs[layer - 1], &dogs[layer], &dogs[layer + 1]],
                    layer,
                    capacity[layer],
                    options,
                )
            })
            .collect();
        gpu.queue.submit([encoder.finish()]);
        scope.check("SIFT scale space and extrema").await?;
        for layer in 1..=s {
            let count = read_u32s(gpu, &searches[layer - 1].1, 1).await?[0] as usize;
            if count > capacity[layer] {
                capacity[layer] = count;
                let scope = ErrorScope::push(&gpu.device);
                let mut encoder = gpu
                    .device
                    .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("sift extrema again") });
                searches[layer - 1] = detector.record_extrema(
                    &mut encoder,
                    [&dogs[layer - 1], &dogs[layer], &dogs[layer + 1]],
                    layer,
                    count,
                    options,
                );
                gpu.queue.submit([encoder.finish()]);
                scope.check("SIFT extrema").await?;
            }
            let mut found: Vec<Found> = if count == 0 {
                Vec::new()
            } else {
                let bytes = readback::read_buffer(
                    &gpu.device,
                    &gpu.queue,
                    &searches[layer - 1].0,
                    (count * std::mem::size_of::<Found>()) as u64,
                )
                .await?;
                bytemuck::pod_collect_to_vec(&bytes)
            };
            found.sort_by_key(|f| f.pixel);
            candidates.extend(found.iter().map(|f| Candidate {
                octave,
                layer,
                x_octave: f.x,
                y_octave: f.y,
                sigma_octave: f.sigma,
                response: f.response,
            }));
        }
        carried = Some(GpuPlane { buffer: levels[s].buffer.clone(), width: w, height: h });
        kept.push(levels.drain(1..=s).collect());
    }
    let Some(base) = kept.first().and_then(|levels| levels.first()) else { return Ok(SiftFeatures::default()) };
    let selected = select_candidates(candidates, options, base.width, base.height);
    describe_on_gpu(gpu, &detector, &kept, &selected, options.max_orientations, plan.image_per_octave0).await
}

/// Orientations and descriptors of `selected`, one batch per Gaussian level.
async fn describe_on_gpu(
    gpu: &GpuContext,
    detector: &Detector<'_>,
    levels: &[Vec<GpuPlane>],
    selected: &[Candidate],
    max_orientations: usize,
    image_per_octave0: f32,
) -> Result<SiftFeatures> {
    let (device, queue) = (&gpu.device, &gpu.queue);
    // Per selected candidate: (orientations, descriptors) filled batch by batch.
    let mut results: Vec<Vec<(f32, [u8; DESCRIPTOR_LEN])>> = vec![Vec::new(); selected.len()];
    let mut batches: std::collections::BTreeMap<(usize, usize), Vec<usize>> = Default::default();
    for (i, c) in selected.iter().enumerate() {
        batches.entry((c.octave, c.layer)).or_default().push(i);
    }
    for ((octave, layer), members) in batches {
        let plane = &levels[octave][layer - 1];
        let keypoints: Vec<[f32; 4]> = members
            .iter()
            .map(|&i| selected[i])
            .map(|c| [c.x_octave, c.y_octave, c.sigma_octave, c.response])
            .collect();
        let count = keypoints.len();
        let jobs = (count * max_orientations) as u32;
        let groups = dispatch_grid(jobs, WORKGROUP_SIZE, gpu.report.max_compute_workgroups_per_dimension);
        let params = DescribeParams {
            width: plane.width as u32,
            height: plane.height as u32,
            count: count as u32,
            max_orientations: max_orientations as u32,
            row_stride: groups.0 * WORKGROUP_SIZE,
            _pad: [0; 3],
        };
        let scope = ErrorScope::push(device);
        let params = upload_buffer(
            device,
            queue,
            "sift_describe params",
            bytemuck::bytes_of(&params),
            wgpu::BufferUsages::UNIFORM,
        );
        let keypoint_buffer = upload_buffer(
            device,
            queue,
            "sift_describe keypoints",
            bytemuck::cast_slice(&keypoints),
            wgpu::BufferUsages::STORAGE,
        );
        let orientation_buffer = output_buffer(device, "sift orientations", (count * ORIENTATION_STRIDE * 4) as u64);
        let descriptor_buffer = output_buffer(device, "sift descriptors", jobs as u64 * DESCRIPTOR_LEN as u64);
        let mut encoder =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("sift describe") });
        // The same grid covers the orientation pass (count <= jobs invocations).
        detector.dispatch(
            &mut encoder,
            &detector.orientations,
            &[&params, &plane.buffer, &keypoint_buffer, &orientation_buffer],
            groups,
        );
        detector.dispatch(
            &mut encoder,
            &detector.describe,
            &[&params, &plane.buffer, &keypoint_buffer, &orientation_buffer, &descriptor_buffer],
            groups,
        );
        queue.submit([encoder.finish()]);
        scope.check("SIFT orientations and descriptors").await?;
        let orientation_bytes =
            readback::read_buffer(device, queue, &orientation_buffer, (count * ORIENTATION_STRIDE * 4) as u64).await?;
        let orientations: Vec<f32> = bytemuck::pod_collect_to_vec(&orientation_bytes);
        let descriptors =
            readback::read_buffer(device, queue, &descriptor_buffer, jobs as u64 * DESCRIPTOR_LEN as u64).await?;
        for (k, &i) in members.iter().enumerate() {
            let found = (orientations[k * ORIENTATION_STRIDE] as usize).min(max_orientations);
            for slot in 0..found {
                let job = k * max_orientations + slot;
                let mut descriptor = [0u8; DESCRIPTOR_LEN];
                descriptor.copy_from_slice(&descriptors[job * DESCRIPTOR_LEN..(job + 1) * DESCRIPTOR_LEN]);
                results[i].push((orientations[k * ORIENTATION_STRIDE + 1 + slot], descriptor));
            }
        }
    }
    let mut features = SiftFeatures::default();
    for (candidate, described) in selected.iter().zip(results) {
        for (orientation, descriptor) in described {
            features.keypoints.push(to_keypoint(candidate, orientation, image_per_octave0));
            features.descriptors.extend_from_slice(&descriptor);
        }
    }
    Ok(features)
}

async fn read_u32s(gpu: &GpuContext, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<u32>> {
    let bytes = readback::read_buffer(&gpu.device, &gpu.queue, buffer, (count * 4) as u64).await?;
    Ok(bytemuck::pod_collect_to_vec(&bytes))
}
