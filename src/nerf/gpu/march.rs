//! Rays and volume rendering on the GPU: ray generation for pinhole views,
//! the occupancy-skipping sampler (with the CPU's cascades and cone-angle
//! steps), compositing forward, the loss, and compositing backward. Each
//! ray owns a span of sample slots (first, count) that the sampler and
//! [`super::compact`] pack one after another; each sample carries its own
//! step `dt` (position row `w`).

use super::{read, storage_buffer, storage_from, uniform_words, NerfKernels};
use crate::error::{Error, Result};
use crate::geometry::{Camera, CameraModel, Rigid3};
use crate::gpu::{ErrorScope, GpuContext};
use crate::nerf::occupancy::OccupancyGrid;
use crate::nerf::render::Ray;
use crate::nerf::scene::SceneBox;

/// A view as the ray-generation kernel reads it: 5 `vec4` rows.
pub fn view_rows(camera: &Camera, cam_from_world: &Rigid3, scene: &SceneBox) -> Result<[[f32; 4]; 5]> {
    camera.check()?;
    let p = &camera.params;
    let (fx, fy, cx, cy) = match camera.model {
        CameraModel::SimplePinhole => (p[0], p[0], p[1], p[2]),
        CameraModel::Pinhole => (p[0], p[1], p[2], p[3]),
        other => {
            return Err(Error::InvalidInput {
                detail: format!(
                    "the GPU NeRF takes pinhole cameras; undistort {other:?} images first or train on the CPU"
                ),
            });
        }
    };
    let origin = scene.unit_from_world(&cam_from_world.origin_of_target_in_source());
    let world_from_cam = cam_from_world.rotation.inverse().to_rotation_matrix();
    let m = world_from_cam.matrix();
    let row = |r: usize| [m[(r, 0)] as f32, m[(r, 1)] as f32, m[(r, 2)] as f32, 0.0];
    Ok([[fx as f32, fy as f32, cx as f32, cy as f32], [origin[0], origin[1], origin[2], 0.0], row(0), row(1), row(2)])
}

/// One training ray before generation: pixel (with sub-pixel offset), view,
/// start jitter, background and target colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayJob {
    pub pixel: [f32; 2],
    pub view: u32,
    pub jitter: f32,
    pub background: [f32; 3],
    pub target: [f32; 3],
}

pub fn job_rows(jobs: &[RayJob]) -> Vec<[f32; 4]> {
    jobs.iter()
        .flat_map(|j| {
            [
                [j.pixel[0], j.pixel[1], j.view as f32, j.jitter],
                [j.background[0], j.background[1], j.background[2], 0.0],
                [j.target[0], j.target[1], j.target[2], 0.0],
            ]
        })
        .collect()
}

/// Rays in the layout the sampler reads (4 rows each), from explicit rays.
pub fn ray_rows(rays: &[Ray], jitters: &[f32], backgrounds: &[[f32; 3]], targets: &[[f32; 3]]) -> Vec<[f32; 4]> {
    let mut out = Vec::with_capacity(rays.len() * 4);
    for (i, ray) in rays.iter().enumerate() {
        let (b, t) = (backgrounds.get(i).copied().unwrap_or([0.0; 3]), targets.get(i).copied().unwrap_or([0.0; 3]));
        out.push([ray.origin[0], ray.origin[1], ray.origin[2], jitters.get(i).copied().unwrap_or(0.5)]);
        out.push([ray.dir[0], ray.dir[1], ray.dir[2], 0.0]);
        out.push([b[0], b[1], b[2], 0.0]);
        out.push([t[0], t[1], t[2], 0.0]);
    }
    out
}

/// The occupancy bits as the sampler reads them (bit `c % 32` of word `c / 32`).
pub fn occupancy_words(grid: &OccupancyGrid) -> Vec<u32> {
    let cells = grid.num_cells();
    let mut words = vec![0u32; cells.div_ceil(32)];
    for c in 0..cells {
        if grid.is_occupied_cell(c) {
            words[c / 32] |= 1 << (c % 32);
        }
    }
    words
}

pub fn record_ray_gen(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    views: &wgpu::Buffer,
    n_views: u32,
    jobs: &wgpu::Buffer,
    rays: &wgpu::Buffer,
    n_rays: u32,
) {
    kernels.ray_gen.record(gpu, encoder, &uniform_words(&[n_rays, n_views]), &[views, jobs, rays], n_rays);
}

/// Sampler settings shared by the per-ray kernels: the CPU's
/// [`crate::nerf::render::MarchOptions`] and occupancy grid shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleSpec {
    pub max_samples: u32,
    pub step: f32,
    pub min_transmittance: f32,
    pub occupancy_resolution: u32,
    pub cascades: u32,
    pub cone_angle: f32,
    pub max_step: f32,
    /// Samples start this far from the ray's origin at least.
    pub near: f32,
}

impl SampleSpec {
    /// The march of `march` through a grid of `occupancy`, at most `max_samples` a ray.
    pub fn new(
        march: &crate::nerf::render::MarchOptions,
        occupancy: &crate::nerf::occupancy::OccupancyOptions,
        max_samples: u32,
    ) -> Self {
        Self {
            max_samples,
            step: march.step,
            min_transmittance: march.min_transmittance,
            occupancy_resolution: occupancy.resolution as u32,
            cascades: occupancy.cascades as u32,
            cone_angle: march.cone_angle,
            max_step: march.max_step,
            near: march.near,
        }
    }
}

/// The sampler's two launches: [`SamplerPass::Count`] writes each ray's
/// sample count into its span; after [`super::compact::record_scan`],
/// [`SamplerPass::Write`] writes the samples into the span's slots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SamplerPass {
    Count,
    Write,
}

pub fn record_sampler(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    spec: &SampleSpec,
    rays: &wgpu::Buffer,
    bits: &wgpu::Buffer,
    spans: &wgpu::Buffer,
    positions: &wgpu::Buffer,
    dirs: &wgpu::Buffer,
    n_rays: u32,
    pass: SamplerPass,
) {
    let uniform = uniform_words(&[
        n_rays,
        spec.max_samples,
        spec.occupancy_resolution,
        spec.cascades,
        spec.step.to_bits(),
        spec.cone_angle.to_bits(),
        spec.max_step.to_bits(),
        (pass == SamplerPass::Write) as u32,
        spec.near.to_bits(),
    ]);
    kernels.sampler.record(gpu, encoder, &uniform, &[rays, bits, spans, positions, dirs], n_rays);
}

fn composite_uniform(spec: &SampleSpec, n_rays: u32) -> Vec<u8> {
    uniform_words(&[n_rays, spec.min_transmittance.to_bits()])
}

/// CPU twin of `nerf_ray_terminate`: how many of a ray's samples
/// `(sigma, dt)` compositing uses before its transmittance falls to `min_transmittance`.
pub fn samples_used(samples: &[(f32, f32)], min_transmittance: f32) -> u32 {
    let mut transmittance = 1.0f32;
    let mut used = 0;
    for (sigma, dt) in samples {
        if transmittance <= min_transmittance {
            break;
        }
        let alpha = 1.0 - (-sigma * dt).exp();
        transmittance *= 1.0 - alpha;
        used += 1;
    }
    used
}

/// Records the termination pass: each ray's count cut to the samples compositing uses.
pub fn record_terminate(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    spec: &SampleSpec,
    spans: &wgpu::Buffer,
    record: &wgpu::Buffer,
    positions: &wgpu::Buffer,
    n_rays: u32,
) {
    kernels.ray_terminate.record(gpu, encoder, &composite_uniform(spec, n_rays), &[spans, record, positions], n_rays);
}

/// Compositing forward then the loss (scale 2 / (3 n), the mean's) into `out`.
pub fn record_composite_and_loss(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    spec: &SampleSpec,
    rays: &wgpu::Buffer,
    spans: &wgpu::Buffer,
    record: &wgpu::Buffer,
    positions: &wgpu::Buffer,
    out: &wgpu::Buffer,
    n_rays: u32,
) {
    kernels.composite_forward.record(
        gpu,
        encoder,
        &composite_uniform(spec, n_rays),
        &[rays, spans, record, positions, out],
        n_rays,
    );
    let scale = 2.0 / (3.0 * n_rays as f32);
    kernels.loss.record(gpu, encoder, &uniform_words(&[n_rays, scale.to_bits()]), &[rays, spans, out], n_rays);
}

pub fn record_composite_backward(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    spec: &SampleSpec,
    spans: &wgpu::Buffer,
    record: &wgpu::Buffer,
    out: &wgpu::Buffer,
    positions: &wgpu::Buffer,
    d_samples: &wgpu::Buffer,
    n_rays: u32,
) {
    kernels.composite_backward.record(
        gpu,
        encoder,
        &composite_uniform(spec, n_rays),
        &[spans, record, out, positions, d_samples],
        n_rays,
    );
}

/// GPU twin of [`SceneBox::ray_through_pixel`] for pinhole views.
pub async fn generate_rays(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    views: &[[[f32; 4]; 5]],
    jobs: &[RayJob],
) -> Result<Vec<Ray>> {
    let flat: Vec<[f32; 4]> = views.iter().flatten().copied().collect();
    let views_buffer = storage_from(gpu, "nerf views", &flat)?;
    let jobs_buffer = storage_from(gpu, "nerf jobs", &job_rows(jobs))?;
    let rays = storage_buffer(gpu, "nerf rays", (jobs.len() * 64) as u64)?;
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    record_ray_gen(
        gpu,
        kernels,
        &mut encoder,
        &views_buffer,
        views.len() as u32,
        &jobs_buffer,
        &rays,
        jobs.len() as u32,
    );
    gpu.queue.submit([encoder.finish()]);
    scope.check("ray generation").await?;
    let rows: Vec<[f32; 4]> = read(gpu, &rays, jobs.len() * 4).await?;
    Ok(rows
        .chunks_exact(4)
        .map(|r| Ray { origin: [r[0][0], r[0][1], r[0][2]], dir: [r[1][0], r[1][1], r[1][2]] })
        .collect())
}

/// GPU twin of the sampling part of `march_ray`: each ray's samples
/// (position and step), through both sampler passes and the scan.
pub async fn sample(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    spec: &SampleSpec,
    grid: &OccupancyGrid,
    rays: &[Ray],
    jitters: &[f32],
) -> Result<Vec<Vec<[f32; 4]>>> {
    let n = rays.len();
    let chunk = super::mlp::WEIGHT_CHUNK_LEN as usize;
    let capacity = (n * spec.max_samples as usize).div_ceil(chunk) * chunk;
    let rays_buffer = storage_from(gpu, "nerf rays", &ray_rows(rays, jitters, &[], &[]))?;
    let bits = storage_from(gpu, "nerf occupancy bits", &occupancy_words(grid))?;
    let positions = storage_buffer(gpu, "nerf positions", (capacity * 16) as u64)?;
    let dirs = storage_buffer(gpu, "nerf sample directions", (capacity * 16) as u64)?;
    let spans = storage_buffer(gpu, "nerf spans", (n * 8) as u64)?;
    let header = super::compact::header_buffer(gpu, "nerf batch header");
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    let (b, s) = (&rays_buffer, spec);
    record_sampler(gpu, kernels, &mut encoder, s, b, &bits, &spans, &positions, &dirs, n as u32, SamplerPass::Count);
    super::compact::record_scan(gpu, kernels, &mut encoder, &spans, &header, n as u32, capacity as u32, 1, 1);
    record_sampler(gpu, kernels, &mut encoder, s, b, &bits, &spans, &positions, &dirs, n as u32, SamplerPass::Write);
    gpu.queue.submit([encoder.finish()]);
    scope.check("sampler").await?;
    let spans: Vec<[u32; 2]> = read(gpu, &spans, n).await?;
    let rows: Vec<[f32; 4]> = read(gpu, &positions, capacity).await?;
    Ok(spans.iter().map(|&[first, count]| rows[first as usize..][..count as usize].to_vec()).collect())
}

/// GPU twin of [`samples_used`] for rays of samples `(sigma, dt)`.
pub async fn terminate(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    spec: &SampleSpec,
    samples: &[Vec<(f32, f32)>],
) -> Result<Vec<u32>> {
    let n = samples.len();
    let mut spans = Vec::with_capacity(n);
    let (mut record, mut positions) = (Vec::new(), Vec::new());
    for ray in samples {
        spans.push([positions.len() as u32, ray.len() as u32]);
        for (sigma, dt) in ray {
            record.push(*sigma);
            record.extend([0.0; super::mlp::RECORD_LEN - 1]);
            positions.push([0.0, 0.0, 0.0, *dt]);
        }
    }
    record.push(0.0);
    positions.push([0.0; 4]);
    let spans = storage_from(gpu, "nerf spans", &spans)?;
    let record = storage_from(gpu, "nerf records", &record)?;
    let positions = storage_from(gpu, "nerf positions", &positions)?;
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    record_terminate(gpu, kernels, &mut encoder, spec, &spans, &record, &positions, n as u32);
    gpu.queue.submit([encoder.finish()]);
    scope.check("ray termination").await?;
    let spans: Vec<[u32; 2]> = read(gpu, &spans, n).await?;
    Ok(spans.iter().map(|s| s[1]).collect())
}

/// What compositing a ray gave: colour, transmittance, squared error,
/// d loss / d colour, and per sample d loss / d (sigma, rgb).
#[derive(Debug, Clone, PartialEq)]
pub struct CompositedRay {
    pub rgb: [f32; 3],
    pub transmittance: f32,
    pub squared_error: f32,
    pub d_rgb: [f32; 3],
    pub d_samples: Vec<[f32; 4]>,
}

/// GPU twin of compositing, the loss and compositing backward for given
/// per-ray samples `(sigma, rgb)`, backgrounds and targets.
pub async fn composite(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    spec: &SampleSpec,
    samples: &[Vec<(f32, [f32; 3])>],
    backgrounds: &[[f32; 3]],
    targets: &[[f32; 3]],
) -> Result<Vec<CompositedRay>> {
    let n = samples.len();
    let max = spec.max_samples as usize;
    if samples.iter().any(|s| s.len() > max) || backgrounds.len() != n || targets.len() != n {
        return Err(Error::InvalidInput {
            detail: format!("{n} rays need as many backgrounds and targets and at most {max} samples each"),
        });
    }
    let dummy = vec![Ray { origin: [0.0; 3], dir: [0.0, 0.0, 1.0] }; n];
    let rays = storage_from(gpu, "nerf rays", &ray_rows(&dummy, &[], backgrounds, targets))?;
    let spans: Vec<[u32; 2]> = samples.iter().enumerate().map(|(r, s)| [(r * max) as u32, s.len() as u32]).collect();
    let spans = storage_from(gpu, "nerf spans", &spans)?;
    let positions = storage_from(gpu, "nerf positions", &vec![[0.0, 0.0, 0.0, spec.step]; n * max])?;
    let mut record = vec![0f32; n * max * super::mlp::RECORD_LEN];
    for (r, ray) in samples.iter().enumerate() {
        for (i, (sigma, rgb)) in ray.iter().enumerate() {
            let at = (r * max + i) * super::mlp::RECORD_LEN;
            record[at] = *sigma;
            record[at + 1..at + 4].copy_from_slice(rgb);
        }
    }
    let record = storage_from(gpu, "nerf records", &record)?;
    let out = storage_buffer(gpu, "nerf ray out", (n * 32) as u64)?;
    let d_samples = storage_buffer(gpu, "nerf d samples", (n * max * 16) as u64)?;
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    let (p, d) = (&positions, &d_samples);
    record_composite_and_loss(gpu, kernels, &mut encoder, spec, &rays, &spans, &record, p, &out, n as u32);
    record_composite_backward(gpu, kernels, &mut encoder, spec, &spans, &record, &out, p, d, n as u32);
    gpu.queue.submit([encoder.finish()]);
    scope.check("compositing").await?;
    let out: Vec<[f32; 4]> = read(gpu, &out, n * 2).await?;
    let d: Vec<[f32; 4]> = read(gpu, &d_samples, n * max).await?;
    Ok((0..n)
        .map(|r| CompositedRay {
            rgb: [out[2 * r][0], out[2 * r][1], out[2 * r][2]],
            transmittance: out[2 * r][3],
            squared_error: out[2 * r + 1][3],
            d_rgb: [out[2 * r + 1][0], out[2 * r + 1][1], out[2 * r + 1][2]],
            d_samples: d[r * max..][..samples[r].len()].to_vec(),
        })
        .collect())
}
