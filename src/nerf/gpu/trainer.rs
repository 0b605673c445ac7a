//! The GPU trainer: the CPU [`crate::nerf::Trainer`]'s step as one command
//! buffer of the kernels in this module's siblings (ray generation,
//! sampling, hash encoding, MLP forward, compositing, loss, compositing
//! backward, MLP backward and weight gradients, hash backward, Adam), plus
//! the occupancy grid on the CPU trainer's schedule.
//!
//! Randomness is drawn on the CPU from the same seeded generator in the
//! same order as the CPU trainer (each ray's view, pixel, sub-pixel offset,
//! background and jitter; then the occupancy cells and points), so for one
//! seed both paths see the same batches until their occupancy grids first
//! differ. Targets are looked up on the CPU, so the images stay there.

use super::field::GpuField;
use super::march::{self, RayJob, SampleSpec};
use super::mlp::{self, DirIndex, DELTA_LEN, RECORD_LEN};
use super::optim::{self, adam_step_size, GpuOccupancy};
use super::{read, storage_buffer, storage_from, NerfKernels};
use crate::error::{Error, Result};
use crate::gpu::{ErrorScope, GpuContext};
use crate::nerf::field::Field;
use crate::nerf::scene::SceneBox;
use crate::nerf::trainer::{StepReport, TrainOptions, TrainView};
use crate::synthetic::rng::Rng;

/// Batch buffers, sized for `rays x max_samples` slots.
struct Batch {
    views: wgpu::Buffer,
    jobs: wgpu::Buffer,
    rays: wgpu::Buffer,
    counts: wgpu::Buffer,
    positions: wgpu::Buffer,
    enc: wgpu::Buffer,
    record: wgpu::Buffer,
    deltas: wgpu::Buffer,
    weight_partials: wgpu::Buffer,
    d_samples: wgpu::Buffer,
    out: wgpu::Buffer,
}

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
    occupancy_initialised: bool,
    views: Vec<TrainView>,
    batch: Batch,
    rng: Rng,
    step: usize,
    /// Per-stage seconds of the last step, when profiling is on.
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
        let occupancy = GpuOccupancy::new(gpu, options.occupancy.resolution)?;
        // A ray crosses the cube in at most sqrt(3) / step steps (plus the jitter's one).
        let crossing = (3f32.sqrt() / options.march.step).ceil() as usize + 2;
        let max_samples = crossing.min(options.march.max_samples) as u32;
        let spec = SampleSpec {
            max_samples,
            step: options.march.step,
            min_transmittance: options.march.min_transmittance,
            occupancy_resolution: options.occupancy.resolution as u32,
        };
        let n = options.rays_per_batch as u64;
        let slots = n * max_samples as u64;
        let dim = field.layout.encoding_dim as u64;
        let rows: Vec<[f32; 4]> = views
            .iter()
            .map(|v| march::view_rows(&v.camera, &v.cam_from_world, &scene))
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .flatten()
            .collect();
        let sized = |label: &str, bytes: u64| {
            storage_buffer(gpu, label, bytes).map_err(|_| Error::Gpu {
                detail: format!(
                    "a batch of {n} rays x {max_samples} samples needs {} MiB for its {label}, over this GPU's {} MiB binding limit; use fewer rays a step or a longer march step",
                    bytes >> 20,
                    gpu.report.max_storage_buffer_binding_size >> 20
                ),
            })
        };
        let batch = Batch {
            views: storage_from(gpu, "nerf views", &rows)?,
            jobs: sized("ray jobs", n * 48)?,
            rays: sized("rays", n * 64)?,
            counts: sized("sample counts", n * 4)?,
            positions: sized("sample positions", slots * 16)?,
            enc: sized("encodings", slots * dim * 4)?,
            record: sized("sample records", slots * RECORD_LEN as u64 * 4)?,
            deltas: sized("backward deltas", slots * DELTA_LEN as u64 * 4)?,
            weight_partials: sized(
                "weight-gradient partial sums",
                mlp::weight_partials_bytes(&field.layout, slots as u32),
            )?,
            d_samples: sized("sample gradients", slots * 16)?,
            out: sized("ray colours", n * 32)?,
        };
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
            occupancy_initialised: false,
            views,
            batch,
            rng: Rng::new(options.seed),
            step: 0,
            profile: None,
        })
    }

    /// Times each stage of the following steps separately (natively; each
    /// stage then waits for the GPU, so a profiled step is a little slower).
    pub fn set_profiling(&mut self, on: bool) {
        self.profile = on.then(Vec::new);
    }

    /// Per-stage seconds of the last profiled step.
    pub fn last_profile(&self) -> Option<&[(&'static str, f64)]> {
        self.profile.as_deref()
    }

    pub fn steps_done(&self) -> usize {
        self.step
    }

    /// The CPU trainer's `draw_ray`, draw for draw.
    fn draw_job(&mut self) -> RayJob {
        let v = self.rng.below(self.views.len() as u64) as usize;
        let view = &self.views[v];
        let (w, h) = (view.image.width, view.image.height);
        let (x, y) = (self.rng.below(w as u64) as u32, self.rng.below(h as u64) as u32);
        let pixel = [(x as f64 + self.rng.next_f64()) as f32, (y as f64 + self.rng.next_f64()) as f32];
        let random = [0; 3].map(|_| self.rng.next_f64() as f32);
        let background = self.options.background.unwrap_or(random);
        let texel = &view.image.rgba[((y * w + x) * 4) as usize..((y * w + x) * 4 + 4) as usize];
        let alpha = texel[3] as f32 / 255.0;
        let target = [0, 1, 2].map(|k| texel[k] as f32 / 255.0 * alpha + background[k] * (1.0 - alpha));
        RayJob { pixel, view: v as u32, jitter: self.rng.next_f64() as f32, background, target }
    }

    /// One training step; reads back the loss and sample count.
    pub async fn step(&mut self) -> Result<StepReport> {
        let n = self.options.rays_per_batch;
        let jobs: Vec<RayJob> = (0..n).map(|_| self.draw_job()).collect();
        if let Some(times) = self.profile.as_mut() {
            times.clear();
        }
        let gpu = &self.gpu;
        let k = &self.kernels;
        let b = &self.batch;
        let f = &self.field;
        gpu.queue.write_buffer(&b.jobs, 0, bytemuck::cast_slice(&march::job_rows(&jobs)));
        let n32 = n as u32;
        let slots = n32 * self.spec.max_samples;
        let dim = f.layout.encoding_dim as u32;
        let lr = self.options.learning_rate_at(self.step);
        let t = (self.step + 1).min(i32::MAX as usize) as i32;
        let (b1, b2) = (self.options.adam_beta1, self.options.adam_beta2);
        let scope = ErrorScope::push(&gpu.device);
        let mut encoder =
            gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("nerf training step") });
        let mut stage_start = web_time_now();
        // With profiling on, each stage is submitted and waited for on its own.
        let mut stage =
            |name: &'static str, encoder: &mut wgpu::CommandEncoder, profile: &mut Option<Vec<(&'static str, f64)>>| {
                if let Some(times) = profile.as_mut() {
                    let done = std::mem::replace(encoder, gpu.device.create_command_encoder(&Default::default()));
                    gpu.queue.submit([done.finish()]);
                    wait_idle(&gpu.device);
                    let now = web_time_now();
                    times.push((name, now - stage_start));
                    stage_start = now;
                }
            };
        let profile = &mut self.profile;
        march::record_ray_gen(gpu, k, &mut encoder, &b.views, self.views.len() as u32, &b.jobs, &b.rays, n32);
        stage("ray generation", &mut encoder, profile);
        march::record_sampler(
            gpu,
            k,
            &mut encoder,
            &self.spec,
            &b.rays,
            &self.occupancy.bits,
            &b.positions,
            &b.counts,
            n32,
        );
        stage("sampler", &mut encoder, profile);
        super::field::record_encode(gpu, k, f, &mut encoder, &b.positions, &b.enc, slots, dim);
        stage("hash encode", &mut encoder, profile);
        let dirs = DirIndex { divisor: self.spec.max_samples, stride: 4, row: 1 };
        mlp::record_forward(gpu, k, f, &mut encoder, &b.enc, dim, &b.rays, dirs, &b.record, slots);
        stage("MLP forward", &mut encoder, profile);
        march::record_composite_and_loss(gpu, k, &mut encoder, &self.spec, &b.rays, &b.counts, &b.record, &b.out, n32);
        march::record_composite_backward(
            gpu,
            k,
            &mut encoder,
            &self.spec,
            &b.counts,
            &b.record,
            &b.out,
            &b.d_samples,
            n32,
        );
        stage("compositing, loss, backward", &mut encoder, profile);
        mlp::record_backward(
            gpu,
            k,
            f,
            &mut encoder,
            &b.enc,
            dim,
            &b.record,
            &b.d_samples,
            &b.deltas,
            &b.weight_partials,
            slots,
        );
        stage("MLP backward + weight gradients", &mut encoder, profile);
        super::field::record_backward(gpu, k, f, &mut encoder, &b.positions, &b.deltas, slots, DELTA_LEN as u32);
        stage("hash backward", &mut encoder, profile);
        optim::record_adam(
            gpu,
            k,
            &mut encoder,
            &f.params,
            &self.moments,
            &f.grads,
            f.layout.total as u32,
            adam_step_size(lr, b1, b2, t),
            b1,
            b2,
            self.options.adam_eps,
        );
        stage("adam", &mut encoder, profile);
        gpu.queue.submit([encoder.finish()]);
        scope.check("a NeRF training step").await?;
        let out: Vec<[f32; 4]> = read(gpu, &b.out, n * 2).await?;
        let counts: Vec<u32> = read(gpu, &b.counts, n).await?;
        let squared_error: f64 = out.chunks_exact(2).map(|r| r[1][3] as f64).sum();
        let occupancy_updated = self.maybe_update_occupancy().await?;
        let report = StepReport {
            step: self.step,
            loss: squared_error / (3 * n) as f64,
            rays: n,
            samples: counts.iter().map(|c| *c as usize).sum(),
            learning_rate: lr,
            occupancy_updated,
        };
        self.step += 1;
        Ok(report)
    }

    /// The CPU grid's schedule and draws (`OccupancyGrid::maybe_update`).
    async fn maybe_update_occupancy(&mut self) -> Result<bool> {
        let o = &self.options.occupancy;
        let step = self.step;
        if step + 1 < o.warmup_steps
            || (self.occupancy_initialised && !(step + 1 - o.warmup_steps).is_multiple_of(o.update_interval))
        {
            return Ok(false);
        }
        let cells = self.occupancy.cells as usize;
        let chosen: Vec<usize> = if !self.occupancy_initialised {
            (0..cells).collect()
        } else {
            let bits = self.occupancy.read_bits(&self.gpu).await?;
            let occupied: Vec<usize> = (0..cells).filter(|c| bits[c / 32] >> (c % 32) & 1 == 1).collect();
            let n = o.cells_per_update;
            let mut chosen: Vec<usize> = (0..n).map(|_| self.rng.below(cells as u64) as usize).collect();
            if !occupied.is_empty() {
                chosen.extend((0..n).map(|_| occupied[self.rng.below(occupied.len() as u64) as usize]));
            }
            chosen
        };
        let r = o.resolution;
        let points: Vec<[f32; 3]> = chosen
            .iter()
            .map(|&c| [c % r, c / r % r, c / (r * r)].map(|k| ((k as f64 + self.rng.next_f64()) / r as f64) as f32))
            .collect();
        let rows = storage_from(&self.gpu, "nerf occupancy points", &optim::occupancy_points(&chosen, &points))?;
        let scope = ErrorScope::push(&self.gpu.device);
        let mut encoder = self.gpu.device.create_command_encoder(&Default::default());
        let decay = self.occupancy_initialised.then_some(o.decay);
        optim::record_occupancy_update(
            &self.gpu,
            &self.kernels,
            &self.field,
            &self.occupancy,
            &mut encoder,
            &rows,
            chosen.len() as u32,
            self.options.march.step,
            decay,
            o.threshold,
        );
        self.gpu.queue.submit([encoder.finish()]);
        scope.check("the occupancy-grid update").await?;
        self.occupancy_initialised = true;
        Ok(true)
    }

    /// Renders a view of the field as it is now, like the CPU's
    /// [`crate::nerf::eval::render_view`] (pixel centres, jitter 0.5, the
    /// camera scaled to `width`), through the GPU occupancy grid, in chunks
    /// of the training batch's size (reusing its buffers).
    pub async fn render_view(
        &self,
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
        let chunk = self.options.rays_per_batch;
        let pixels = (width * height) as usize;
        let dim = f.layout.encoding_dim as u32;
        let mut rgb = Vec::with_capacity(pixels * 3);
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
            gpu.queue.write_buffer(&b.jobs, 0, bytemuck::cast_slice(&march::job_rows(&jobs)));
            let n = count as u32;
            let slots = n * self.spec.max_samples;
            let scope = ErrorScope::push(&gpu.device);
            let mut encoder =
                gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("nerf render") });
            march::record_ray_gen(gpu, k, &mut encoder, &view, 1, &b.jobs, &b.rays, n);
            march::record_sampler(
                gpu,
                k,
                &mut encoder,
                &self.spec,
                &b.rays,
                &self.occupancy.bits,
                &b.positions,
                &b.counts,
                n,
            );
            super::field::record_encode(gpu, k, f, &mut encoder, &b.positions, &b.enc, slots, dim);
            let dirs = DirIndex { divisor: self.spec.max_samples, stride: 4, row: 1 };
            mlp::record_forward(gpu, k, f, &mut encoder, &b.enc, dim, &b.rays, dirs, &b.record, slots);
            march::record_composite_and_loss(
                gpu,
                k,
                &mut encoder,
                &self.spec,
                &b.rays,
                &b.counts,
                &b.record,
                &b.out,
                n,
            );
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

    /// The field and occupancy bits as they are now, as a weight file
    /// holds them (to save, mesh or render on the CPU).
    pub async fn snapshot(&self) -> Result<crate::nerf::weights::Model> {
        let field = self.download_field().await?;
        let words = self.occupancy.read_bits(&self.gpu).await?;
        let mut occupancy = crate::nerf::occupancy::OccupancyGrid::new(&self.options.occupancy)?;
        let cells = self.occupancy.cells as usize;
        let mut bits = vec![0u64; occupancy.bits().len()];
        for c in (0..cells).filter(|c| words[c / 32] >> (c % 32) & 1 == 1) {
            bits[c / 64] |= 1 << (c % 64);
        }
        occupancy.set_bits(&bits)?;
        Ok(crate::nerf::weights::Model {
            field_options: self.options.field.clone(),
            field,
            occupancy,
            march: self.options.march.clone(),
            scene: self.scene,
            steps: self.step as u64,
        })
    }

    pub fn views(&self) -> &[TrainView] {
        &self.views
    }

    /// The occupancy grid's fraction of occupied cells.
    pub async fn occupied_fraction(&self) -> Result<f64> {
        let bits = self.occupancy.read_bits(&self.gpu).await?;
        let cells = self.occupancy.cells as usize;
        let ones = (0..cells).filter(|c| bits[c / 32] >> (c % 32) & 1 == 1).count();
        Ok(ones as f64 / cells as f64)
    }
}
