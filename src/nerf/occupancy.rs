//! Occupancy grid for empty-space skipping (instant-ngp): a 128^3 grid over
//! the unit cube holding, per cell, an exponential moving maximum of the
//! field's optical thickness over one march step (`density * step`), and a
//! bit per cell saying whether the ray marcher should sample there. Until
//! `warmup_steps` every cell is occupied; then one pass evaluates every
//! cell, and every `update_interval` steps after that all values decay by
//! `decay` and a random set of cells (half uniform, half among the occupied)
//! is re-evaluated at a random point inside each. A cell is occupied when its
//! value exceeds `min(threshold, mean value)`. One cascade: scenes with
//! background far outside the box are cut at its faces (cascades not done).

use super::parallel;
use crate::error::{Error, Result};
use crate::synthetic::rng::Rng;

#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyOptions {
    /// Cells per side (128 in instant-ngp).
    pub resolution: usize,
    /// Per-update decay of the stored values (instant-ngp: 0.95).
    pub decay: f32,
    /// Optical thickness over one step above which a cell is occupied
    /// (instant-ngp's NERF_MIN_OPTICAL_THICKNESS, 0.01).
    pub threshold: f32,
    /// Training steps between updates (instant-ngp: 16).
    pub update_interval: usize,
    /// Steps before the first full evaluation; until then nothing is skipped.
    /// instant-ngp evaluates every cell every 16 steps for its first 256; a
    /// full pass over 2M cells costs the CPU seconds, so there is one, at
    /// step 16 (before it a CPU step marches every ray through the whole cube).
    pub warmup_steps: usize,
    /// Cells re-evaluated per update, uniform ones and as many occupied ones.
    pub cells_per_update: usize,
}

impl Default for OccupancyOptions {
    fn default() -> Self {
        Self { resolution: 128, decay: 0.95, threshold: 0.01, update_interval: 16, warmup_steps: 16, cells_per_update: 1 << 16 }
    }
}

impl OccupancyOptions {
    pub fn check(&self) -> Result<()> {
        let ok = (2..=512).contains(&self.resolution) && self.decay > 0.0 && self.decay <= 1.0 && self.threshold > 0.0 && self.update_interval >= 1 && self.cells_per_update >= 1;
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidInput { detail: format!("occupancy options {self:?}: need resolution 2-512, decay in (0, 1], a positive threshold, interval and cell count") })
        }
    }
}

#[derive(Debug, Clone)]
pub struct OccupancyGrid {
    pub options: OccupancyOptions,
    values: Vec<f32>,
    bits: Vec<u64>,
    /// False until the first full evaluation: every cell counts as occupied.
    initialised: bool,
}

impl OccupancyGrid {
    pub fn new(options: &OccupancyOptions) -> Result<Self> {
        options.check()?;
        let cells = options.resolution.pow(3);
        Ok(Self { options: options.clone(), values: vec![0.0; cells], bits: vec![u64::MAX; cells.div_ceil(64)], initialised: false })
    }

    pub fn resolution(&self) -> usize {
        self.options.resolution
    }

    pub fn num_cells(&self) -> usize {
        self.values.len()
    }

    /// Cell index of a point of the unit cube, `None` outside it.
    #[inline]
    pub fn cell_of(&self, pos: [f32; 3]) -> Option<usize> {
        let r = self.options.resolution;
        let mut index = 0;
        for axis in (0..3).rev() {
            if !(0.0..=1.0).contains(&pos[axis]) {
                return None;
            }
            let c = ((pos[axis] * r as f32) as usize).min(r - 1);
            index = index * r + c;
        }
        Some(index)
    }

    #[inline]
    pub fn is_occupied_cell(&self, cell: usize) -> bool {
        self.bits[cell / 64] >> (cell % 64) & 1 == 1
    }

    #[inline]
    pub fn is_occupied(&self, pos: [f32; 3]) -> bool {
        self.cell_of(pos).is_some_and(|cell| self.is_occupied_cell(cell))
    }

    pub fn occupied_fraction(&self) -> f64 {
        let ones: u64 = (0..self.num_cells()).filter(|c| self.is_occupied_cell(*c)).count() as u64;
        ones as f64 / self.num_cells() as f64
    }

    /// A random point inside `cell`.
    fn point_in_cell(&self, cell: usize, rng: &mut Rng) -> [f32; 3] {
        let r = self.options.resolution;
        let (x, y, z) = (cell % r, cell / r % r, cell / (r * r));
        [x, y, z].map(|c| ((c as f64 + rng.next_f64()) / r as f64) as f32)
    }

    /// Runs the grid's schedule for training step `step` (0-based): nothing
    /// during warm-up, one full pass when it ends, partial updates after.
    /// `density` is the field's density at a unit-cube point; `step_size`
    /// the march step in unit-cube units.
    pub fn maybe_update(&mut self, step: usize, density: &(dyn Fn([f32; 3]) -> f32 + Sync), step_size: f32, rng: &mut Rng, threads: usize) -> bool {
        if step + 1 < self.options.warmup_steps || (self.initialised && !(step + 1 - self.options.warmup_steps).is_multiple_of(self.options.update_interval)) {
            return false;
        }
        let cells: Vec<usize> = if !self.initialised {
            (0..self.num_cells()).collect()
        } else {
            let occupied: Vec<usize> = (0..self.num_cells()).filter(|c| self.is_occupied_cell(*c)).collect();
            let n = self.options.cells_per_update;
            let mut cells: Vec<usize> = (0..n).map(|_| rng.below(self.num_cells() as u64) as usize).collect();
            if !occupied.is_empty() {
                cells.extend((0..n).map(|_| occupied[rng.below(occupied.len() as u64) as usize]));
            }
            cells
        };
        let mut points: Vec<([f32; 3], f32)> = cells.iter().map(|c| (self.point_in_cell(*c, rng), 0.0)).collect();
        parallel::for_each_chunk(&mut points, threads, |_, chunk| {
            for (pos, value) in chunk.iter_mut() {
                *value = density(*pos) * step_size;
            }
        });
        if self.initialised {
            for v in &mut self.values {
                *v *= self.options.decay;
            }
        }
        for (cell, (_, value)) in cells.iter().zip(&points) {
            let v = &mut self.values[*cell];
            *v = v.max(*value);
        }
        self.initialised = true;
        self.refresh_bits();
        true
    }

    /// Sets every cell to `value` (tests, and loading a trained grid).
    pub fn set_all(&mut self, value: f32) {
        self.values.fill(value);
        self.initialised = true;
        self.refresh_bits();
    }

    fn refresh_bits(&mut self) {
        let mean = (self.values.iter().map(|v| *v as f64).sum::<f64>() / self.values.len() as f64) as f32;
        let threshold = self.options.threshold.min(mean);
        self.bits.fill(0);
        for (cell, v) in self.values.iter().enumerate() {
            if *v > threshold {
                self.bits[cell / 64] |= 1 << (cell % 64);
            }
        }
    }

    /// Distance along a ray from `pos` (inside cell bounds) to where it leaves
    /// the cell it is in; `inv_dir` holds 1 / direction per axis.
    #[inline]
    pub fn distance_to_cell_exit(&self, pos: [f32; 3], inv_dir: [f32; 3]) -> f32 {
        let r = self.options.resolution as f32;
        let mut exit = f32::INFINITY;
        for axis in 0..3 {
            let cell = (pos[axis] * r).floor();
            let boundary = if inv_dir[axis] > 0.0 { (cell + 1.0) / r } else { cell / r };
            let t = (boundary - pos[axis]) * inv_dir[axis];
            if t.is_finite() {
                exit = exit.min(t.max(0.0));
            }
        }
        exit
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ball(pos: [f32; 3]) -> f32 {
        let d2: f32 = pos.iter().map(|p| (p - 0.5) * (p - 0.5)).sum();
        if d2 < 0.2 * 0.2 { 50.0 } else { 0.0 }
    }

    #[test]
    fn the_grid_finds_a_ball_and_frees_the_rest() {
        let options = OccupancyOptions { resolution: 32, warmup_steps: 4, update_interval: 2, cells_per_update: 256, ..Default::default() };
        let mut grid = OccupancyGrid::new(&options).unwrap();
        let mut rng = Rng::new(1);
        assert!(grid.is_occupied([0.01, 0.01, 0.01]), "before warm-up ends every cell is occupied");
        assert!(!grid.maybe_update(0, &ball, 0.01, &mut rng, 2));
        assert!(grid.maybe_update(3, &ball, 0.01, &mut rng, 2));
        assert!(grid.is_occupied([0.5, 0.5, 0.5]) && !grid.is_occupied([0.05, 0.9, 0.1]));
        // The ball fills 4/3 pi 0.2^3 = 3.4% of the cube; edge cells are hit or missed by their random point.
        let fraction = grid.occupied_fraction();
        assert!((0.02..0.05).contains(&fraction), "occupied fraction {fraction}");
        assert!(!grid.maybe_update(4, &ball, 0.01, &mut rng, 1));
        assert!(grid.maybe_update(5, &ball, 0.01, &mut rng, 1));
        assert_eq!(grid.cell_of([1.5, 0.0, 0.0]), None);
    }

    #[test]
    fn decay_frees_cells_whose_density_went_away() {
        let options = OccupancyOptions { resolution: 8, warmup_steps: 1, update_interval: 1, cells_per_update: 4096, ..Default::default() };
        let mut grid = OccupancyGrid::new(&options).unwrap();
        let mut rng = Rng::new(2);
        grid.maybe_update(0, &|_| 10.0, 0.01, &mut rng, 1);
        assert_eq!(grid.occupied_fraction(), 1.0);
        // Density gone: values 0.1 decay by 0.95 per update and fall below 0.01 after 45 updates.
        for step in 1..60 {
            grid.maybe_update(step, &|_| 0.0, 0.01, &mut rng, 1);
        }
        assert_eq!(grid.occupied_fraction(), 0.0);
    }

    #[test]
    fn cell_exit_distance_reaches_the_next_face() {
        let grid = OccupancyGrid::new(&OccupancyOptions { resolution: 4, ..Default::default() }).unwrap();
        // From x = 0.3 moving +x, the cell [0.25, 0.5) ends at 0.5.
        let t = grid.distance_to_cell_exit([0.3, 0.1, 0.1], [1.0, f32::INFINITY, f32::INFINITY]);
        assert!((t - 0.2).abs() < 1e-6, "{t}");
        let t = grid.distance_to_cell_exit([0.3, 0.1, 0.1], [-1.0, f32::INFINITY, f32::INFINITY]);
        assert!((t - 0.05).abs() < 1e-6, "{t}");
    }
}
