//! What the GPU trainer draws at random, drawn on the GPU: each training
//! ray's photo, pixel, sub-pixel offset, background and start jitter
//! (`nerf_ray_draw`, which also fetches the target from the photos resident
//! in GPU memory), and the cells and points of an occupancy-grid update
//! (`nerf_occupancy_points`). Both key the counter-based generator
//! [`crate::rng::counter_draw`] by (ray or draw, step or update), so no
//! state is shared and the CPU twins here give the same draws bit for bit.
//!
//! Streams: 0-2 a ray's draws, 3 an update's uniform cells (and every
//! cell's point in a full update), 4 its draws among the occupied cells.

use super::march::view_rows;
use super::{read, storage_buffer, storage_from, uniform_words, Launch, NerfKernels};
use crate::error::{Error, Result};
use crate::gpu::{ErrorScope, GpuContext};
use crate::nerf::occupancy::{is_shadowed_cell, OccupancyOptions};
use crate::nerf::scene::{SceneBox, TrainView};
use crate::rng::{counter_draw, unit_f32};

/// Rows per view in the training view table: [`view_rows`]'s five, then
/// (width, height, first pixel, 0) as u32 bits.
pub const VIEW_ROWS: usize = 6;

/// Skip marker of an occupancy draw (its cell word).
pub const SKIP: u32 = u32::MAX;

/// The photos as the GPU holds them: the view table and every pixel as an
/// RGBA8 word (R in the low byte), photo after photo.
pub fn view_table(views: &[TrainView], scene: &SceneBox) -> Result<(Vec<[f32; 4]>, Vec<u32>)> {
    let mut rows = Vec::with_capacity(views.len() * VIEW_ROWS);
    let total: u64 = views.iter().map(|v| v.image.width as u64 * v.image.height as u64).sum();
    if total > u32::MAX as u64 / 2 {
        return Err(Error::InvalidInput {
            detail: format!("{total} training pixels are more than the GPU trainer indexes"),
        });
    }
    let mut pixels = Vec::with_capacity(total as usize);
    for view in views {
        rows.extend(view_rows(&view.camera, &view.cam_from_world, scene)?);
        let first = pixels.len() as u32;
        rows.push([view.image.width, view.image.height, first, 0].map(f32::from_bits));
        pixels.extend(view.image.rgba.chunks_exact(4).map(|p| u32::from_le_bytes([p[0], p[1], p[2], p[3]])));
    }
    Ok((rows, pixels))
}

/// One drawn training ray before its direction is computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrawnRay {
    pub view: u32,
    pub pixel: [f32; 2],
    pub jitter: f32,
    pub background: [f32; 3],
    pub target: [f32; 3],
}

/// CPU twin of `nerf_ray_draw` for ray `ray` of step `step`: `sizes` are the
/// photos' (width, height), `texel(view, x, y)` their RGBA.
pub fn draw_ray(
    seed: u64,
    step: u32,
    ray: u32,
    sizes: &[(u32, u32)],
    background: Option<[f32; 3]>,
    texel: impl Fn(usize, u32, u32) -> [u8; 4],
) -> DrawnRay {
    let a = counter_draw(seed, 0, ray, step);
    let b = counter_draw(seed, 1, ray, step);
    let c = counter_draw(seed, 2, ray, step);
    let view = a[0] % sizes.len() as u32;
    let (w, h) = sizes[view as usize];
    let (x, y) = (a[1] % w, a[2] % h);
    let pixel = [x as f32 + unit_f32(a[3]), y as f32 + unit_f32(b[0])];
    let background = background.unwrap_or([unit_f32(b[1]), unit_f32(b[2]), unit_f32(b[3])]);
    let t = texel(view as usize, x, y).map(|v| v as f32 / 255.0);
    let target = [0, 1, 2].map(|k| t[k] * t[3] + background[k] * (1.0 - t[3]));
    DrawnRay { view, pixel, jitter: unit_f32(c[0]), background, target }
}

/// Records the draw of `n_rays` training rays for step `step` into `rays`.
pub fn record_ray_draw(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    views: &wgpu::Buffer,
    n_views: u32,
    pixels: &wgpu::Buffer,
    rays: &wgpu::Buffer,
    n_rays: u32,
    seed: u64,
    step: u32,
    background: Option<[f32; 3]>,
) {
    let [r, g, b] = background.unwrap_or([0.0; 3]);
    let uniform = uniform_words(&[
        n_rays,
        n_views,
        seed as u32,
        (seed >> 32) as u32,
        step,
        background.is_some() as u32,
        0,
        0,
        r.to_bits(),
        g.to_bits(),
        b.to_bits(),
        0,
    ]);
    kernels.ray_draw.record(gpu, encoder, &uniform, &[views, pixels, rays], n_rays);
}

/// GPU twin of [`draw_ray`]: the rays of one step as the sampler reads them
/// (4 rows each: origin and jitter, direction, background, target).
pub async fn draw_rays(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    views: &[TrainView],
    scene: &SceneBox,
    n_rays: u32,
    seed: u64,
    step: u32,
    background: Option<[f32; 3]>,
) -> Result<Vec<[[f32; 4]; 4]>> {
    let (rows, pixels) = view_table(views, scene)?;
    let views_buffer = storage_from(gpu, "nerf views", &rows)?;
    let pixels = storage_from(gpu, "nerf photos", &pixels)?;
    let rays = storage_buffer(gpu, "nerf rays", n_rays as u64 * 64)?;
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    let n_views = views.len() as u32;
    record_ray_draw(gpu, kernels, &mut encoder, &views_buffer, n_views, &pixels, &rays, n_rays, seed, step, background);
    gpu.queue.submit([encoder.finish()]);
    scope.check("the ray draw").await?;
    let flat: Vec<[f32; 4]> = read(gpu, &rays, n_rays as usize * 4).await?;
    Ok(flat.chunks_exact(4).map(|r| [r[0], r[1], r[2], r[3]]).collect())
}

fn point_in_cell(cell: u32, u: [f32; 3], options: &OccupancyOptions) -> [u32; 4] {
    let r = options.resolution as u32;
    let per = r.pow(3);
    let (k, local) = (cell / per, cell % per);
    let side = 1.0 / (1u32 << (options.cascades as u32 - 1 - k)) as f32;
    let low = 0.5 - side / 2.0;
    let c = [local % r, local / r % r, local / (r * r)];
    let p = [0, 1, 2].map(|a| low + (c[a] as f32 + u[a]) / r as f32 * side);
    [p[0].to_bits(), p[1].to_bits(), p[2].to_bits(), cell]
}

/// Which cells an update evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateCells {
    /// Every cell (cells an inner cascade covers are skipped).
    All,
    /// `n` uniform cells, then `n` among the occupied.
    Partial(u32),
}

/// CPU twin of `nerf_occupancy_points`: the rows (point as f32 bits, cell)
/// of update `update` given the grid's bits (bit `c % 32` of word `c / 32`).
pub fn occupancy_points(
    seed: u64,
    update: u32,
    cells: UpdateCells,
    options: &OccupancyOptions,
    bits: &[u32],
) -> Vec<[u32; 4]> {
    let r = options.resolution as u32;
    let total = r.pow(3) * options.cascades as u32;
    let row = |cell: u32, d: [u32; 4]| {
        if cell == SKIP || is_shadowed_cell(cell as usize, r as usize) {
            [0, 0, 0, SKIP]
        } else {
            point_in_cell(cell, [unit_f32(d[1]), unit_f32(d[2]), unit_f32(d[3])], options)
        }
    };
    match cells {
        UpdateCells::All => (0..total).map(|c| row(c, counter_draw(seed, 3, c, update))).collect(),
        UpdateCells::Partial(n) => {
            let occupied: Vec<u32> = (0..total).filter(|c| bits[*c as usize / 32] >> (c % 32) & 1 == 1).collect();
            let uniform = (0..n).map(|i| {
                let d = counter_draw(seed, 3, i, update);
                row(d[0] % total, d)
            });
            let among = (0..n).map(|i| {
                let d = counter_draw(seed, 4, i, update);
                let cell = if occupied.is_empty() { SKIP } else { occupied[(d[0] % occupied.len() as u32) as usize] };
                row(cell, d)
            });
            uniform.chain(among).collect()
        }
    }
}

/// Records the draw of an update's points into `points` (the prefix of the
/// occupied cells first, for a partial update); returns how many rows it writes.
pub fn record_occupancy_points(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    encoder: &mut wgpu::CommandEncoder,
    options: &OccupancyOptions,
    bits: &wgpu::Buffer,
    prefix: &wgpu::Buffer,
    points: &wgpu::Buffer,
    seed: u64,
    update: u32,
    cells: UpdateCells,
) -> u32 {
    let r = options.resolution as u32;
    let total = r.pow(3) * options.cascades as u32;
    let (mode, n, rows) = match cells {
        UpdateCells::All => (1, 0, total),
        UpdateCells::Partial(n) => (2, n, 2 * n),
    };
    let uniform = |mode: u32| {
        uniform_words(&[mode, total, r, options.cascades as u32, n, update, seed as u32, (seed >> 32) as u32])
    };
    let kernel = &kernels.occupancy_points;
    if mode == 2 {
        kernel.record_launch(gpu, encoder, &uniform(0), &[bits, prefix, points], Launch::Threads(256), 256);
    }
    kernel.record_launch(gpu, encoder, &uniform(mode), &[bits, prefix, points], Launch::Threads(rows), 256);
    rows
}

/// Words of the occupied-cell prefix for a grid of these options.
pub fn prefix_words(options: &OccupancyOptions) -> u64 {
    (options.resolution as u64).pow(3) * options.cascades as u64 / 32 + 2
}

/// GPU twin of [`occupancy_points`].
pub async fn draw_occupancy_points(
    gpu: &GpuContext,
    kernels: &NerfKernels,
    seed: u64,
    update: u32,
    cells: UpdateCells,
    options: &OccupancyOptions,
    bits: &[u32],
) -> Result<Vec<[u32; 4]>> {
    let bits_buffer = storage_from(gpu, "nerf occupancy bits", bits)?;
    let prefix = storage_buffer(gpu, "nerf occupied prefix", prefix_words(options) * 4)?;
    let most = match cells {
        UpdateCells::All => (options.resolution as u64).pow(3) * options.cascades as u64,
        UpdateCells::Partial(n) => 2 * n as u64,
    };
    let points = storage_buffer(gpu, "nerf occupancy points", most * 16)?;
    let scope = ErrorScope::push(&gpu.device);
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    let rows = record_occupancy_points(
        gpu,
        kernels,
        &mut encoder,
        options,
        &bits_buffer,
        &prefix,
        &points,
        seed,
        update,
        cells,
    );
    gpu.queue.submit([encoder.finish()]);
    scope.check("the occupancy draws").await?;
    read(gpu, &points, rows as usize).await
}
