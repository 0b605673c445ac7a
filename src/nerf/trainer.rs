//! Training: each step draws a batch of random rays across all training
//! images (random pixel, random sub-pixel offset, random start jitter, and a
//! random background colour that images with alpha are composited on, so
//! the field cannot paint the background into empty space), renders them,
//! and takes one Adam step (beta 0.9 / 0.99, eps 1e-15, as instant-ngp) on
//! the mean squared colour error. The occupancy grid follows its own
//! schedule. Natively the batch is split into one contiguous chunk per
//! thread (`std::thread::scope`), each with its own gradient buffer, summed
//! in thread order; under wasm32 it runs on one thread. All randomness comes
//! from one seeded generator drawn on the calling thread, so a run is
//! deterministic for a seed and a thread count.

use nalgebra::Vector2;

use super::field::{Field, FieldGrads, FieldOptions};
use super::occupancy::{OccupancyGrid, OccupancyOptions};
use super::parallel;
use super::render::{backward_ray, march_ray, MarchOptions, Ray, RayScratch};
use super::scene::SceneBox;
use crate::error::{Error, Result};
use crate::geometry::{Camera, Rigid3};
use crate::io::image::DecodedImage;
use crate::synthetic::rng::Rng;

#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    pub field: FieldOptions,
    pub march: MarchOptions,
    pub occupancy: OccupancyOptions,
    /// Rays per step. instant-ngp aims at 2^18 samples a step on a GPU; on
    /// two CPU cores 2048 rays make a step of ~0.1 s on lego-400 once the
    /// occupancy grid skips empty space (~5 samples a ray on average,
    /// measured), ~1.2 s before it does.
    pub rays_per_batch: usize,
    /// Adam's step size before decay (instant-ngp: 1e-2).
    pub learning_rate: f32,
    /// The rate is multiplied by `lr_decay_factor` every `lr_decay_interval`
    /// steps after `lr_decay_start`, continuously (instant-ngp: x0.33 every
    /// 10k steps from 20k; a CPU run takes a few thousand, so sooner).
    pub lr_decay_start: usize,
    pub lr_decay_interval: usize,
    pub lr_decay_factor: f32,
    pub adam_beta1: f32,
    pub adam_beta2: f32,
    pub adam_eps: f32,
    /// Worker threads natively; 0 = all cores. Ignored (one) in wasm.
    pub threads: usize,
    pub seed: u64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            field: FieldOptions::default(),
            march: MarchOptions::default(),
            occupancy: OccupancyOptions::default(),
            rays_per_batch: 2048,
            learning_rate: 1e-2,
            lr_decay_start: 1500,
            lr_decay_interval: 1500,
            lr_decay_factor: 0.33,
            adam_beta1: 0.9,
            adam_beta2: 0.99,
            adam_eps: 1e-15,
            threads: 0,
            seed: 1,
        }
    }
}

impl TrainOptions {
    /// The defaults for a transforms.json scene of this `aabb_scale`
    /// (instant-ngp's: the box is that many NeRF units wide).
    pub fn for_scene(aabb_scale: f64) -> Self {
        let _ = aabb_scale;
        Self::default()
    }

    pub fn check(&self) -> Result<()> {
        self.field.check()?;
        self.march.check()?;
        self.occupancy.check()?;
        let ok = self.rays_per_batch >= 1
            && self.learning_rate > 0.0
            && self.lr_decay_interval >= 1
            && self.lr_decay_factor > 0.0
            && (0.0..1.0).contains(&self.adam_beta1)
            && (0.0..1.0).contains(&self.adam_beta2)
            && self.adam_eps > 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidInput { detail: format!("training options: need rays per batch >= 1, a positive learning rate and decay, Adam betas in [0, 1) and a positive eps ({self:?})") })
        }
    }

    /// The learning rate at `step`.
    pub fn learning_rate_at(&self, step: usize) -> f32 {
        let past = step.saturating_sub(self.lr_decay_start) as f32 / self.lr_decay_interval as f32;
        self.learning_rate * self.lr_decay_factor.powf(past)
    }
}

/// One training image: its camera (any model `Camera` has), pose, and RGBA pixels.
#[derive(Debug, Clone)]
pub struct TrainView {
    pub camera: Camera,
    pub cam_from_world: Rigid3,
    pub image: DecodedImage,
}

/// Adam's moments for one parameter tensor.
#[derive(Debug, Clone)]
struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Adam {
    fn new(n: usize) -> Self {
        Self { m: vec![0.0; n], v: vec![0.0; n] }
    }

    fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32, t: i32, options: &TrainOptions) {
        let (b1, b2) = (options.adam_beta1, options.adam_beta2);
        let lr_t = lr * (1.0 - b2.powi(t)).sqrt() / (1.0 - b1.powi(t));
        for (((p, g), m), v) in params.iter_mut().zip(grads).zip(&mut self.m).zip(&mut self.v) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= lr_t * *m / (v.sqrt() + options.adam_eps);
        }
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    pub step: usize,
    /// Mean squared error per channel over the batch (against the composited target).
    pub loss: f64,
    pub rays: usize,
    pub samples: usize,
    pub learning_rate: f32,
    pub occupancy_updated: bool,
}

/// A batch ray with its target.
#[derive(Debug, Clone, Copy)]
struct RayJob {
    ray: Ray,
    target: [f32; 3],
    background: [f32; 3],
    jitter: f32,
}

/// One worker's gradient buffer, scratch and tallies.
struct Worker {
    grads: FieldGrads,
    scratch: RayScratch,
    squared_error: f64,
    samples: usize,
}

pub struct Trainer {
    pub options: TrainOptions,
    pub field: Field,
    pub occupancy: OccupancyGrid,
    pub scene: SceneBox,
    views: Vec<TrainView>,
    adam: [Adam; 3],
    workers: Vec<Worker>,
    rng: Rng,
    step: usize,
}

impl Trainer {
    /// Views whose image size differs from their camera's get the camera scaled to the image.
    pub fn new(options: &TrainOptions, scene: SceneBox, mut views: Vec<TrainView>) -> Result<Self> {
        options.check()?;
        if views.is_empty() {
            return Err(Error::InvalidInput { detail: "NeRF training needs at least one image with a camera".into() });
        }
        for view in &mut views {
            let (w, h) = (view.image.width, view.image.height);
            if view.image.rgba.len() != (w * h * 4) as usize || w == 0 || h == 0 {
                return Err(Error::InvalidInput { detail: format!("a {w}x{h} training image has {} bytes of RGBA", view.image.rgba.len()) });
            }
            if (view.camera.width, view.camera.height) != (w, h) {
                view.camera = view.camera.scaled(w as f64 / view.camera.width as f64, w, h);
            }
        }
        let field = Field::new(&options.field)?;
        let occupancy = OccupancyGrid::new(&options.occupancy)?;
        let adam = [Adam::new(field.grid.num_params()), Adam::new(field.density.num_params()), Adam::new(field.colour.num_params())];
        let threads = parallel::resolve_threads(options.threads).clamp(1, options.rays_per_batch);
        let workers = (0..threads).map(|_| Worker { grads: field.zero_grads(), scratch: RayScratch::default(), squared_error: 0.0, samples: 0 }).collect();
        Ok(Self { options: options.clone(), field, occupancy, scene, views, adam, workers, rng: Rng::new(options.seed), step: 0 })
    }

    pub fn steps_done(&self) -> usize {
        self.step
    }

    pub fn views(&self) -> &[TrainView] {
        &self.views
    }

    fn draw_ray(&mut self) -> RayJob {
        let view = &self.views[self.rng.below(self.views.len() as u64) as usize];
        let (w, h) = (view.image.width, view.image.height);
        let (x, y) = (self.rng.below(w as u64) as u32, self.rng.below(h as u64) as u32);
        let pixel = Vector2::new(x as f64 + self.rng.next_f64(), y as f64 + self.rng.next_f64());
        let ray = self.scene.ray_through_pixel(&view.camera, &view.cam_from_world, pixel);
        let background = [0; 3].map(|_| self.rng.next_f64() as f32);
        let texel = &view.image.rgba[((y * w + x) * 4) as usize..((y * w + x) * 4 + 4) as usize];
        let alpha = texel[3] as f32 / 255.0;
        let target = [0, 1, 2].map(|k| texel[k] as f32 / 255.0 * alpha + background[k] * (1.0 - alpha));
        RayJob { ray, target, background, jitter: self.rng.next_f64() as f32 }
    }

    /// One training step.
    pub fn step(&mut self) -> StepReport {
        let n = self.options.rays_per_batch;
        let mut jobs: Vec<RayJob> = (0..n).map(|_| self.draw_ray()).collect();
        let field = &self.field;
        let occupancy = &self.occupancy;
        let march = &self.options.march;
        // d mean / d rgb of one ray: 2 (c - target) / (3 n).
        let scale = 2.0 / (3.0 * n as f32);
        parallel::for_each_chunk_with(&mut jobs, &mut self.workers, |_, chunk, worker| {
            worker.grads.zero();
            worker.squared_error = 0.0;
            worker.samples = 0;
            for job in chunk.iter() {
                let out = march_ray(field, occupancy, &job.ray, march, job.jitter, job.background, &mut worker.scratch);
                let diff = [0, 1, 2].map(|k| out.rgb[k] - job.target[k]);
                worker.squared_error += diff.iter().map(|d| (*d as f64).powi(2)).sum::<f64>();
                worker.samples += worker.scratch.num_samples();
                backward_ray(field, &out, diff.map(|d| d * scale), &mut worker.scratch, &mut worker.grads);
            }
        });
        // Small batches may fill fewer chunks than there are workers; the
        // others did not run this step and hold stale sums.
        let used = n.div_ceil(n.div_ceil(self.workers.len()));
        let (first, rest) = self.workers[..used].split_at_mut(1);
        for worker in rest.iter() {
            first[0].grads.add(&worker.grads);
        }
        let squared_error: f64 = self.workers[..used].iter().map(|w| w.squared_error).sum();
        let samples: usize = self.workers[..used].iter().map(|w| w.samples).sum();
        let lr = self.options.learning_rate_at(self.step);
        let t = (self.step + 1).min(i32::MAX as usize) as i32;
        let grads = &self.workers[0].grads;
        self.adam[0].step(&mut self.field.grid.table, &grads.grid, lr, t, &self.options);
        self.adam[1].step(&mut self.field.density.weights, &grads.density, lr, t, &self.options);
        self.adam[2].step(&mut self.field.colour.weights, &grads.colour, lr, t, &self.options);
        let field = &self.field;
        let density = |pos: [f32; 3]| field.density_at(pos);
        let occupancy_updated = self.occupancy.maybe_update(self.step, &density, self.options.march.step, &mut self.rng, self.workers.len());
        let report = StepReport { step: self.step, loss: squared_error / (3 * n) as f64, rays: n, samples, learning_rate: lr, occupancy_updated };
        self.step += 1;
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_check_and_the_schedule_decays_after_its_start() {
        let options = TrainOptions::default();
        options.check().unwrap();
        assert_eq!(options.learning_rate_at(0), 1e-2);
        assert_eq!(options.learning_rate_at(1500), 1e-2);
        assert!((options.learning_rate_at(3000) - 0.33e-2).abs() < 1e-7);
        assert!(TrainOptions { adam_beta2: 1.0, ..Default::default() }.check().is_err());
        assert!(Trainer::new(&options, SceneBox::new(nalgebra::Vector3::zeros(), 1.0).unwrap(), vec![]).is_err());
    }

    /// Five rays over four workers fill three chunks (2, 2, 1): the fourth
    /// worker must not add what it held from an earlier, larger step.
    #[test]
    fn a_batch_smaller_than_the_workers_uses_only_the_workers_that_ran() {
        let camera = Camera::simple_pinhole(20.0, 16, 16);
        let image = DecodedImage { width: 16, height: 16, rgba: vec![200; 16 * 16 * 4] };
        let poses = crate::synthetic::scene::camera_ring(4, 3.0, 1.0, &nalgebra::Vector3::zeros());
        let views: Vec<TrainView> = poses.iter().map(|p| TrainView { camera: camera.clone(), cam_from_world: *p, image: image.clone() }).collect();
        let small = |rays, threads| TrainOptions {
            field: FieldOptions { grid: crate::nerf::hash_grid::HashGridOptions { levels: 2, log2_table_size: 8, base_resolution: 4, finest_resolution: 8 }, seed: 1 },
            occupancy: OccupancyOptions { resolution: 4, ..Default::default() },
            march: MarchOptions { step: 0.1, ..Default::default() },
            rays_per_batch: rays,
            threads,
            ..Default::default()
        };
        let scene = SceneBox::new(nalgebra::Vector3::zeros(), 2.0).unwrap();
        let mut four = Trainer::new(&small(5, 4), scene, views.clone()).unwrap();
        for worker in &mut four.workers {
            worker.grads.grid.fill(1e3);
            worker.squared_error = 1e9;
        }
        let report = four.step();
        assert!(report.loss < 1.0, "stale worker tallies leaked into the loss: {}", report.loss);
        // Three workers cut the batch the same way (chunks of 2, 2, 1) and start clean.
        let mut three = Trainer::new(&small(5, 3), scene, views).unwrap();
        assert_eq!(three.step().loss, report.loss);
        assert_eq!(three.field.grid.table, four.field.grid.table);
    }

    #[test]
    fn adam_first_step_moves_each_parameter_by_the_learning_rate() {
        let options = TrainOptions::default();
        let mut adam = Adam::new(3);
        let mut params = vec![1.0f32, 1.0, 1.0];
        adam.step(&mut params, &[0.5, -2.0, 1e-6], 0.01, 1, &options);
        // With bias correction the first step is lr * g / |g| whatever |g| is (eps 1e-15).
        for (p, expected) in params.iter().zip([0.99f32, 1.01, 0.99]) {
            assert!((p - expected).abs() < 1e-5, "{p} vs {expected}");
        }
    }
}
