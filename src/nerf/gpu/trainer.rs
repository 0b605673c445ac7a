//! The GPU trainer: the CPU [`crate::nerf::Trainer`]'s step as one command
//! buffer that needs nothing from the CPU but a few uniforms: rays drawn
//! and targets fetched on the GPU from the resident photos
//! ([`super::draws`]), the two-pass sampler with the CPU's cascades and
//! cone-angle steps, the batch compacted ([`super::compact`]) so that the
//! encoding, the MLPs and their backward passes run over live samples only,
//! compositing, loss and their backward, Adam, and the occupancy grid
//! updated on the CPU trainer's schedule with cells drawn on the GPU.
//! [`GpuTrainer::steps`] records several steps and reads their tallies once.
//!
//! Randomness comes from the counter-based generator keyed by (ray, step),
//! not from the CPU trainer's sequential one, so the two paths see batches
//! with the same statistics, not the same batches; each kernel's parity
//! with its CPU twin is tested on its own (tests/common/nerf_parity.rs).

use super::compact::{self, HASH_ARGS, STATS_WORDS};
use super::draws::{self, UpdateCells};
use super::field::GpuField;
use super::march::{self, RayJob, SampleSpec, SamplerPass};
use super::mlp::{self, DELTA_LEN, RECORD_LEN};
use super::optim::{self, adam_step_size, GpuOccupancy};
use super::{read, storage_buffer, storage_from, Launch, NerfKernels};
use crate::error::{Error, Result};
use crate::gpu::{ErrorScope, GpuContext};
use crate::nerf::field::Field;
use crate::nerf::scene::SceneBox;
use crate::nerf::trainer::{StepReport, TrainOptions, TrainView, MIN_RAYS_PER_BATCH};

/// Samples a step on a real GPU (instant-ngp's 2^18), what the page's options
/// ask for; the trainer holds it to the adapter's limits.
pub const GPU_SAMPLES_PER_BATCH: u64 = 1 << 18;

/// Batch buffers: per ray (`max_rays`) and per sample (`capacity`).
struct Batch {
    views: wgpu::Buffer,
    pixels: wgpu::Buffer,
    rays: wgpu::Buffer,
    spans: wgpu::Buffer,
    positions: wgpu::Buffer,
    dirs: wgpu::Buffer,
    enc: wgpu::Buffer,
    record: wgpu::Buffer,
    deltas: wgpu::Buffer,
    weight_partials: wgpu::Buffer,
    d_samples: wgpu::Buffer,
    out: wgpu::Buffer,
    header: wgpu::Buffer,
    stats: wgpu::Buffer,
    occupancy_points: wgpu::Buffer,
    occupied_prefix: wgpu::Buffer,
    /// The bits of the innermost cascade only, the outer ones clear (the display's grid).
    innermost_bits: wgpu::Buffer,
}

/// Timestamp queries between a step's stages, where the device has them.
struct Timestamps {
    set: wgpu::QuerySet,
    resolved: wgpu::Buffer,
}

/// The stages a profiled step reports, in order.
pub const STAGES: [&str; 10] = [
    "ray draw",
    "sampler + compaction",
    "termination (density pass)",
    "hash encode",
    "MLP forward",
    "compositing, loss, backward",
    "MLP backward + weight gradients",
    "hash backward",
    "adam",
    "tallies",
];

pub struct GpuTrainer {
    pub options: TrainOptions,
    pub scene: SceneBox,
    pub spec: SampleSpec,
    gpu: GpuContext,
    kernels: NerfKernels,
    /// The field's shape, and where [`GpuTrainer::download_field`] copies to.
    template: Field,
    field: GpuField,
    moments: wgpu::Buffer,
    occupancy: GpuOccupancy,
    occupancy_updates: usize,
    views: Vec<TrainView>,
    batch: Batch,
    /// Samples the batch buffers hold, rays they hold.
    capacity: u32,
    max_rays: usize,
    /// Mean samples a ray took over the last read tallies.
    samples_per_ray: f64,
    step: usize,
    timestamps: Option<Timestamps>,
    profiling: bool,
    /// Per-stage seconds of the last profiled step.
    profile: Option<Vec<(&'static str, f64)>>,
}

/// Seconds on a monotonic clock (natively; the browser has no `Instant`).
fn web_time_now() -> f64 {
    #[cfg(not(target_arch = "wasm32"))]
    {
        use std::sync::OnceLock;
        static START: OnceLock<std::time::Instant> = OnceLock::new();
        START.get_or_init(std::time::Instant::now).elapsed().as_secs_f64()
    }
    #[cfg(target_arch = "wasm32")]
    {
        0.0
    }
}

fn wait_idle(device: &wgpu::Device) {
    #[cfg(not(target_arch = "wasm32"))]
    let _ = device.poll(wgpu::PollType::wait_indefinitely());
    #[cfg(target_arch = "wasm32")]
    let _ = device;
}

impl GpuTrainer {
    pub async fn new(
        gpu: &GpuContext,
        options: &TrainOptions,
        scene: SceneBox,
        mut views: Vec<TrainView>,
    ) -> Result<Self> {
        options.check()?;
        if views.is_empty() {
            return Err(Error::InvalidInput { detail: "NeRF training needs at least one image with a camera".into() });
        }
        if options.march.contraction.is_some() {
            return Err(Error::InvalidInput {
                detail: "scene contraction trains on the CPU only: the GPU marcher has no kernel for it yet".into(),
            });
        }
        if options.corrections.any() {
            return Err(Error::InvalidInput {
                detail: "per-photo corrections (appearance codes, pose refinement) train on the CPU only: the GPU trainer has no kernels for them yet".into(),
            });
        }
        for view in &mut views {
            let (w, h) = (view.image.width, view.image.height);
            if view.image.rgba.len() != (w * h * 4) as usize || w == 0 || h == 0 {
                return Err(Error::InvalidInput {
                    detail: format!("a {w}x{h} training image has {} bytes of RGBA", view.image.rgba.len()),
                });
            }
            if (view.camera.width, view.camera.height) != (w, h) {
                view.camera = view.camera.scaled(w as f64 / view.camera.width as f64, w, h);
            }
        }
        let template = Field::new(&options.field)?;
        mlp::check_shape(&template)?;
        let kernels = NerfKernels::new(gpu).await?;
        let field = GpuField::upload(gpu, &template)?;
        let moments = storage_buffer(gpu, "nerf adam moments", field.layout.total as u64 * 8)?;
        let o = &options.occupancy;
        let occupancy = GpuOccupancy::new(gpu, o.resolution, o.cascades)?;
        // A ray crosses the cube in at most sqrt(3) / step steps (plus the jitter's one).
        let crossing = (3f32.sqrt() / options.march.step).ceil() as usize + 2;
        let max_samples = crossing.min(options.march.max_samples) as u32;
        let spec = SampleSpec::new(&options.march, o, max_samples);
        let max_rays = options.rays_per_batch;
        let n = max_rays as u64;
        let dim = field.layout.encoding_dim as u64;
        // The widest per-sample buffer is the backward deltas.
        let per_sample = DELTA_LEN as u64 * 4;
        let wish = (n * max_samples as u64).max(options.samples_per_batch as u64);
        let levels = field.levels.len() as u32;
        let capacity = compact::sample_capacity(&gpu.report, per_sample, levels, wish);
        let slots = capacity as u64;
        let (rows, pixels) = draws::view_table(&views, &scene)?;
        let photo_bytes = pixels.len() as u64 * 4;
        if photo_bytes > gpu.report.max_storage_buffer_binding_size {
            return Err(Error::Gpu {
                detail: format!(
                    "the {} training photos need {} MiB of GPU memory, over this GPU's {} MiB binding limit; train on smaller copies or on the CPU",
                    views.len(),
                    photo_bytes >> 20,
                    gpu.report.max_storage_buffer_binding_size >> 20
                ),
            });
        }
        let sized = |label: &str, bytes: u64| {
            storage_buffer(gpu, label, bytes).map_err(|_| Error::Gpu {
                detail: format!(
                    "a batch of {n} rays, {capacity} samples needs {} MiB for its {label}, over this GPU's {} MiB binding limit; use fewer rays a step",
                    bytes >> 20,
                    gpu.report.max_storage_buffer_binding_size >> 20
                ),
            })
        };
        let occupancy_rows = (occupancy.cells as u64).max(2 * o.cells_per_update as u64);
        let batch = Batch {
            views: storage_from(gpu, "nerf views", &rows)?,
            pixels: storage_from(gpu, "nerf photos", &pixels)?,
            rays: sized("rays", n * 64)?,
            spans: sized("ray spans", n * 8)?,
            positions: sized("sample positions", slots * 16)?,
            dirs: sized("sample directions", slots * 16)?,
            enc: sized("encodings", slots * dim * 4)?,
            record: sized("sample records", slots * RECORD_LEN as u64 * 4)?,
            deltas: sized("backward deltas", slots * DELTA_LEN as u64 * 4)?,
            weight_partials: sized(
                "weight-gradient partial sums",
                mlp::weight_partials_bytes(&field.layout, capacity),
            )?,
            d_samples: sized("sample gradients", slots * 16)?,
            out: sized("ray colours", n * 32)?,
            header: compact::header_buffer(gpu, "nerf batch header"),
            stats: storage_buffer(gpu, "nerf step tallies", STATS_WORDS as u64 * 4)?,
            occupancy_points: sized("occupancy points", occupancy_rows * 16)?,
            occupied_prefix: sized("occupied-cell prefix", draws::prefix_words(o) * 4)?,
            innermost_bits: sized("innermost occupancy bits", (occupancy.cells as u64).div_ceil(32) * 4)?,
        };
        let features = gpu.device.features();
        let timestamps = features
            .contains(wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS)
            .then(|| Timestamps {
                set: gpu.device.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("nerf stage timestamps"),
                    ty: wgpu::QueryType::Timestamp,
                    count: STAGES.len() as u32 + 1,
                }),
                resolved: gpu.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("nerf stage timestamps"),
                    size: (STAGES.len() as u64 + 1) * 8,
                    usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
            });
        log::info!(
            "GPU trainer: up to {max_rays} rays and {capacity} samples a step, {} occupancy cascades; profiling by {}",
            o.cascades,
            if timestamps.is_some() { "timestamp queries" } else { "the wall clock" }
        );
        Ok(Self {
            options: options.clone(),
            scene,
            spec,
            gpu: gpu.clone(),
            kernels,
            template,
            field,
            moments,
            occupancy,
            occupancy_updates: 0,
            views,
            batch,
            capacity,
            max_rays,
            samples_per_ray: max_samples as f64,
            step: 0,
            timestamps,
            profiling: false,
            profile: None,
        })
    }

    /// Times each stage of the following steps: with timestamp queries where
    /// the device has them, else by waiting for the GPU after each stage (a
    /// profiled step is then a little slower).
    pub fn set_profiling(&mut self, on: bool) {
        self.profiling = on;
    }

    /// Per-stage seconds of the last profiled step.
    pub fn last_profile(&self) -> Option<&[(&'static str, f64)]> {
        self.profile.as_deref()
    }

    /// Whether profiles come from timestamp queries (else the wall clock).
    pub fn profiles_by_timestamps(&self) -> bool {
        self.timestamps.is_some()
    }

    pub fn steps_done(&self) -> usize {
        self.step
    }

    /// Samples the batch buffers hold (a step's most).
    pub fn sample_capacity(&self) -> u32 {
        self.capacity
    }

    /// Rays the next step takes: the sample budget over the mean samples a
    /// ray took lately, within `[MIN_RAYS_PER_BATCH, rays_per_batch]`.
    pub fn rays_next_step(&self) -> usize {
        let budget = match self.options.samples_per_batch {
            0 => self.capacity as f64,
            wish => (wish as f64).min(self.capacity as f64),
        };
        let rays = (budget / self.samples_per_ray.max(1.0)).floor() as usize;
        rays.clamp(MIN_RAYS_PER_BATCH.min(self.max_rays), self.max_rays)
    }

    /// One training step; reads back its loss and sample count.
    pub async fn step(&mut self) -> Result<StepReport> {
        self.steps(1).await
    }

    /// `count` (at least one) training steps, their tallies read back once at
    /// the end: the report's loss is their mean, its rays and samples their
    /// sums, its step the last one's.
    pub async fn steps(&mut self, count: usize) -> Result<StepReport> {
        let count = count.max(1);
        let gpu = self.gpu.clone();
        gpu.queue.write_buffer(&self.batch.stats, 0, &[0u8; STATS_WORDS * 4]);
        let scope = ErrorScope::push(&gpu.device);
        let (mut occupancy_updated, mut learning_rate) = (false, 0.0);
        for i in 0..count {
            let profiled = self.profiling && i + 1 == count;
            learning_rate = self.record_step(profiled);
            occupancy_updated |= self.maybe_update_occupancy();
            self.step += 1;
        }
        scope.check("NeRF training steps").await?;
        let stats: Vec<u32> = read(&gpu, &self.batch.stats, STATS_WORDS).await?;
        if self.profiling {
            self.read_timestamps().await?;
        }
        let (squared_error, samples, rays) = (f32::from_bits(stats[0]) as f64, stats[1] as usize, stats[2] as usize);
        let traced = rays + stats[3] as usize;
        if rays > 0 {
            self.samples_per_ray = (samples as f64 / rays as f64).max(1.0);
        }
        Ok(StepReport {
            step: self.step - 1,
            loss: squared_error / (3 * rays.max(1)) as f64,
            rays: traced,
            samples,
            learning_rate,
            occupancy_updated,
        })
    }

    /// The sampler's counting pass over `n_rays` rays through `bits`.
    fn record_count(&self, encoder: &mut wgpu::CommandEncoder, bits: &wgpu::Buffer, n_rays: u32) {
        let b = &self.batch;
        let (gpu, k, s) = (&self.gpu, &self.kernels, &self.spec);
        let pass = SamplerPass::Count;
        march::record_sampler(gpu, k, encoder, s, &b.rays, bits, &b.spans, &b.positions, &b.dirs, n_rays, pass);
    }

    /// The batch packed from the rays' counts: the scan, the sampler's
    /// writing pass and the padding marked dead.
    fn record_pack(&self, encoder: &mut wgpu::CommandEncoder, bits: &wgpu::Buffer, n_rays: u32) {
        let b = &self.batch;
        let (gpu, k, s, cap) = (&self.gpu, &self.kernels, &self.spec, self.capacity);
        let levels = self.field.levels.len() as u32;
        let per_chunk = mlp::weight_grad_invocations_for(&self.field);
        compact::record_scan(gpu, k, encoder, &b.spans, &b.header, n_rays, cap, levels, per_chunk);
        let pass = SamplerPass::Write;
        march::record_sampler(gpu, k, encoder, s, &b.rays, bits, &b.spans, &b.positions, &b.dirs, n_rays, pass);
        compact::record_tail(gpu, k, encoder, &b.header, &b.positions, &b.dirs, &b.d_samples, cap);
    }

    /// Records and submits one step; returns its learning rate.
    fn record_step(&mut self, profiled: bool) -> f32 {
        let n = self.rays_next_step();
        let gpu = &self.gpu;
        let k = &self.kernels;
        let b = &self.batch;
        let f = &self.field;
        let n32 = n as u32;
        let cap = self.capacity;
        let dim = f.layout.encoding_dim as u32;
        let lr = self.options.learning_rate_at(self.step);
        let t = crate::nerf::adam::count(self.step);
        let (b1, b2) = (self.options.adam_beta1, self.options.adam_beta2);
        // The generator's counter: the step, wrapping after 2^32 steps.
        let step32 = self.step as u32;
        let mut encoder =
            gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("nerf training step") });
        // Stage boundaries: timestamps where the device writes them, else a
        // submit and wait per stage (profiled steps only).
        let stamps = if profiled { self.timestamps.as_ref() } else { None };
        let by_clock = profiled && stamps.is_none();
        let mut times = Vec::new();
        let mut stage_start = web_time_now();
        let mut boundary = |index: usize, encoder: &mut wgpu::CommandEncoder| {
            if let Some(ts) = stamps {
                encoder.write_timestamp(&ts.set, index as u32);
            } else if by_clock && index > 0 {
                let done = std::mem::replace(encoder, gpu.device.create_command_encoder(&Default::default()));
                gpu.queue.submit([done.finish()]);
                wait_idle(&gpu.device);
                let now = web_time_now();
                times.push((STAGES[index - 1], now - stage_start));
                stage_start = now;
            }
        };
        boundary(0, &mut encoder);
        let bg = self.options.background;
        let nv = self.views.len() as u32;
        draws::record_ray_draw(
            gpu,
            k,
            &mut encoder,
            &b.views,
            nv,
            &b.pixels,
            &b.rays,
            n32,
            self.options.seed,
            step32,
            bg,
        );
        boundary(1, &mut encoder);
        let (s, bits) = (&self.spec, &self.occupancy.bits);
        self.record_count(&mut encoder, bits, n32);
        self.record_pack(&mut encoder, bits, n32);
        boundary(2, &mut encoder);
        // Where each ray stops: the density net on every sample, the counts
        // cut to what compositing uses, packed and written again.
        let hash_launch = Launch::Indirect(&b.header, HASH_ARGS);
        super::field::record_encode_launch(gpu, k, f, &mut encoder, &b.positions, &b.enc, cap, dim, hash_launch);
        mlp::record_forward_compacted(gpu, k, f, &mut encoder, &b.enc, dim, &b.dirs, &b.record, cap, &b.header, true);
        march::record_terminate(gpu, k, &mut encoder, s, &b.spans, &b.record, &b.positions, n32);
        self.record_pack(&mut encoder, bits, n32);
        boundary(3, &mut encoder);
        super::field::record_encode_launch(gpu, k, f, &mut encoder, &b.positions, &b.enc, cap, dim, hash_launch);
        boundary(4, &mut encoder);
        mlp::record_forward_compacted(gpu, k, f, &mut encoder, &b.enc, dim, &b.dirs, &b.record, cap, &b.header, false);
        boundary(5, &mut encoder);
        let (spans, record, out) = (&b.spans, &b.record, &b.out);
        march::record_composite_and_loss(gpu, k, &mut encoder, s, &b.rays, spans, record, &b.positions, out, n32);
        march::record_composite_backward(gpu, k, &mut encoder, s, spans, record, out, &b.positions, &b.d_samples, n32);
        boundary(6, &mut encoder);
        let (enc, deltas, partials) = (&b.enc, &b.deltas, &b.weight_partials);
        let header = Some(&b.header);
        mlp::record_backward_launch(
            gpu,
            k,
            f,
            &mut encoder,
            enc,
            dim,
            record,
            &b.d_samples,
            deltas,
            partials,
            cap,
            header,
        );
        boundary(7, &mut encoder);
        let d_stride = DELTA_LEN as u32;
        super::field::record_backward_launch(gpu, k, f, &mut encoder, &b.positions, deltas, cap, d_stride, hash_launch);
        boundary(8, &mut encoder);
        let (params, grads, total) = (&f.params, &f.grads, f.layout.total as u32);
        let step_size = adam_step_size(lr, b1, b2, t);
        let eps = self.options.adam_eps;
        optim::record_adam(gpu, k, &mut encoder, params, &self.moments, grads, total, step_size, b1, b2, eps);
        boundary(9, &mut encoder);
        compact::record_stats(gpu, k, &mut encoder, out, &b.header, &b.stats, n32);
        boundary(10, &mut encoder);
        if let Some(ts) = stamps {
            encoder.resolve_query_set(&ts.set, 0..STAGES.len() as u32 + 1, &ts.resolved, 0);
        }
        gpu.queue.submit([encoder.finish()]);
        if by_clock {
            self.profile = Some(times);
        }
        lr
    }

    /// The per-stage seconds of a step profiled with timestamps.
    async fn read_timestamps(&mut self) -> Result<()> {
        let Some(ts) = &self.timestamps else { return Ok(()) };
        let ticks: Vec<u64> = read(&self.gpu, &ts.resolved, STAGES.len() + 1).await?;
        let period = self.gpu.queue.get_timestamp_period() as f64 * 1e-9;
        self.profile = Some(
            STAGES
                .iter()
                .enumerate()
                .map(|(i, name)| (*name, ticks[i + 1].wrapping_sub(ticks[i]) as f64 * period))
                .collect(),
        );
        Ok(())
    }

    /// The CPU grid's schedule (`OccupancyGrid::maybe_update`), its cells
    /// and points drawn on the GPU from the GPU's bits: nothing is read back.
    fn maybe_update_occupancy(&mut self) -> bool {
        let o = &self.options.occupancy;
        let step = self.step;
        let initialised = self.occupancy_updates > 0;
        if step + 1 < o.warmup_steps || (initialised && !(step + 1 - o.warmup_steps).is_multiple_of(o.update_interval))
        {
            return false;
        }
        let cells = if !initialised || self.occupancy_updates < o.full_updates {
            UpdateCells::All
        } else {
            UpdateCells::Partial(o.cells_per_update as u32)
        };
        let (gpu, k, b) = (&self.gpu, &self.kernels, &self.batch);
        let mut encoder = gpu.device.create_command_encoder(&Default::default());
        let update = self.occupancy_updates as u32;
        let (bits, prefix, points) = (&self.occupancy.bits, &b.occupied_prefix, &b.occupancy_points);
        let seed = self.options.seed;
        let rows = draws::record_occupancy_points(gpu, k, &mut encoder, o, bits, prefix, points, seed, update, cells);
        let decay = initialised.then_some(o.decay);
        let step_size = self.options.march.step;
        let (f, grid) = (&self.field, &self.occupancy);
        optim::record_occupancy_update(gpu, k, f, grid, &mut encoder, points, rows, step_size, decay, o.threshold);
        gpu.queue.submit([encoder.finish()]);
        self.occupancy_updates += 1;
        true
    }

    /// Renders a view of the field as it is now, like the CPU's
    /// [`crate::nerf::eval::render_view`] (pixel centres, jitter 0.5, the
    /// camera scaled to `width`), through the GPU occupancy grid, in chunks
    /// whose samples fit the training batch's buffers (reusing them).
    pub async fn render_view(
        &self,
        camera: &crate::geometry::Camera,
        cam_from_world: &crate::geometry::Rigid3,
        width: u32,
        height: u32,
        background: [f32; 3],
    ) -> Result<crate::nerf::eval::RgbImage> {
        self.render_through(&self.occupancy.bits, camera, cam_from_world, width, height, background).await
    }

    /// [`GpuTrainer::render_view`] through the innermost cascade only (the
    /// CPU's `OccupancyGrid::innermost_only`): the object without the room
    /// around it, as the page's orbit view shows it. With one cascade, the same.
    pub async fn render_view_innermost(
        &self,
        camera: &crate::geometry::Camera,
        cam_from_world: &crate::geometry::Rigid3,
        width: u32,
        height: u32,
        background: [f32; 3],
    ) -> Result<crate::nerf::eval::RgbImage> {
        let inner_words = (self.occupancy.resolution as u64).pow(3).div_ceil(32);
        let mut encoder = self.gpu.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(&self.occupancy.bits, 0, &self.batch.innermost_bits, 0, inner_words * 4);
        self.gpu.queue.submit([encoder.finish()]);
        self.render_through(&self.batch.innermost_bits, camera, cam_from_world, width, height, background).await
    }

    async fn render_through(
        &self,
        bits: &wgpu::Buffer,
        camera: &crate::geometry::Camera,
        cam_from_world: &crate::geometry::Rigid3,
        width: u32,
        height: u32,
        background: [f32; 3],
    ) -> Result<crate::nerf::eval::RgbImage> {
        if width == 0 || height == 0 {
            return Err(Error::InvalidInput { detail: format!("cannot render a {width}x{height} view") });
        }
        let camera = camera.scaled(width as f64 / camera.width as f64, width, height);
        let view =
            storage_from(&self.gpu, "nerf render view", &march::view_rows(&camera, cam_from_world, &self.scene)?)?;
        let (gpu, k, b, f) = (&self.gpu, &self.kernels, &self.batch, &self.field);
        let chunk = self.max_rays.min((self.capacity / self.spec.max_samples).max(1) as usize);
        let pixels = (width * height) as usize;
        let dim = f.layout.encoding_dim as u32;
        let cap = self.capacity;
        let mut rgb = Vec::with_capacity(pixels * 3);
        let jobs_buffer = storage_buffer(gpu, "nerf render jobs", chunk as u64 * 48)?;
        for first in (0..pixels).step_by(chunk) {
            let count = chunk.min(pixels - first);
            let jobs: Vec<RayJob> = (first..first + count)
                .map(|p| RayJob {
                    pixel: [(p as u32 % width) as f32 + 0.5, (p as u32 / width) as f32 + 0.5],
                    view: 0,
                    jitter: 0.5,
                    background,
                    target: [0.0; 3],
                })
                .collect();
            gpu.queue.write_buffer(&jobs_buffer, 0, bytemuck::cast_slice(&march::job_rows(&jobs)));
            let n = count as u32;
            let scope = ErrorScope::push(&gpu.device);
            let mut encoder =
                gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("nerf render") });
            march::record_ray_gen(gpu, k, &mut encoder, &view, 1, &jobs_buffer, &b.rays, n);
            self.record_count(&mut encoder, bits, n);
            self.record_pack(&mut encoder, bits, n);
            let s = &self.spec;
            let launch = Launch::Indirect(&b.header, HASH_ARGS);
            super::field::record_encode_launch(gpu, k, f, &mut encoder, &b.positions, &b.enc, cap, dim, launch);
            mlp::record_forward_compacted(
                gpu,
                k,
                f,
                &mut encoder,
                &b.enc,
                dim,
                &b.dirs,
                &b.record,
                cap,
                &b.header,
                false,
            );
            let (spans, record, out) = (&b.spans, &b.record, &b.out);
            march::record_composite_and_loss(gpu, k, &mut encoder, s, &b.rays, spans, record, &b.positions, out, n);
            gpu.queue.submit([encoder.finish()]);
            scope.check("rendering a NeRF view").await?;
            let out: Vec<[f32; 4]> = read(gpu, &b.out, count * 2).await?;
            rgb.extend(out.chunks_exact(2).flat_map(|r| [r[0][0], r[0][1], r[0][2]]));
        }
        Ok(crate::nerf::eval::RgbImage { width, height, rgb })
    }

    /// The trained field, copied back into a CPU [`Field`] (to render, save or evaluate).
    pub async fn download_field(&self) -> Result<Field> {
        let mut field = self.template.clone();
        super::field::unflatten_params(&self.field.read_params(&self.gpu).await?, &mut field)?;
        Ok(field)
    }

    /// The CPU grid matching the GPU's bits (every cascade).
    async fn occupancy_grid(&self) -> Result<crate::nerf::occupancy::OccupancyGrid> {
        let words = self.occupancy.read_bits(&self.gpu).await?;
        let mut occupancy = crate::nerf::occupancy::OccupancyGrid::new(&self.options.occupancy)?;
        let cells = self.occupancy.cells as usize;
        let mut bits = vec![0u64; occupancy.bits().len()];
        for c in (0..cells).filter(|c| words[c / 32] >> (c % 32) & 1 == 1) {
            bits[c / 64] |= 1 << (c % 64);
        }
        occupancy.set_bits(&bits)?;
        Ok(occupancy)
    }

    /// The field and occupancy bits as they are now, as a weight file
    /// holds them (to save, mesh or render on the CPU).
    pub async fn snapshot(&self) -> Result<crate::nerf::weights::Model> {
        let field = self.download_field().await?;
        Ok(crate::nerf::weights::Model {
            field_options: self.options.field.clone(),
            field,
            occupancy: self.occupancy_grid().await?,
            march: self.options.march.clone(),
            scene: self.scene,
            steps: self.step as u64,
        })
    }

    pub fn views(&self) -> &[TrainView] {
        &self.views
    }

    /// The occupancy grid's fraction of occupied cells (of those a lookup
    /// reaches, as the CPU grid counts them).
    pub async fn occupied_fraction(&self) -> Result<f64> {
        Ok(self.occupancy_grid().await?.occupied_fraction())
    }
}
