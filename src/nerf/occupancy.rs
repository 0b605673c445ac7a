//! Occupancy grid for empty-space skipping (instant-ngp): a 128^3 grid over
//! the unit cube holding, per cell, an exponential moving maximum of the
//! field's optical thickness over one march step (`density * step`), and a
//! bit per cell saying whether the ray marcher should sample there. Until
//! `warmup_steps` every cell is occupied; then every `update_interval`
//! steps all values decay by `decay` and cells are re-evaluated at a random
//! point inside each: every cell for the first `full_updates` updates, then
//! a random set (half uniform, half among the occupied). A cell is occupied when its
//! value exceeds `min(threshold, mean value of the innermost cascade)`.
//!
//! Cascades, for scenes with background (instant-ngp's aabb_scale > 1):
//! with `K` cascades, cascade `k` is a grid of the same resolution over the
//! cube centred in the unit cube with side `2^(k - K + 1)`, so the last one
//! is the unit cube and each inner one halves the cell size. A point is
//! looked up in the innermost cascade that holds it; cells of an outer
//! cascade that an inner one covers are never looked up or evaluated.
//! Cell indices run cascade after cascade (`k * resolution^3 + local`).

use crate::error::{Error, Result};
use crate::parallel;
use crate::synthetic::rng::Rng;

/// Cascades at most: the outermost then spans 2^7 = 128 times the innermost.
pub const MAX_CASCADES: usize = 8;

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
    /// The first this many updates (at least the first) evaluate every cell
    /// instead of `cells_per_update` random ones. instant-ngp does so for its
    /// first 256 steps (16 updates), while the field still changes fast: a
    /// cell emptied by a young field's noise comes back at the next full
    /// pass instead of waiting to be drawn among the random ones.
    pub full_updates: usize,
    /// Nested grids, 1 for an object in a box; instant-ngp uses
    /// `ceil(log2(aabb_scale)) + 1`. More than one needs a resolution divisible by 4.
    pub cascades: usize,
}

/// Points of an update each task evaluates.
const POINTS_PER_TASK: usize = 256;

impl Default for OccupancyOptions {
    fn default() -> Self {
        Self {
            resolution: 128,
            decay: 0.95,
            threshold: 0.01,
            update_interval: 16,
            warmup_steps: 16,
            cells_per_update: 1 << 16,
            full_updates: 1,
            cascades: 1,
        }
    }
}

impl OccupancyOptions {
    pub fn check(&self) -> Result<()> {
        let ok = (2..=512).contains(&self.resolution)
            && self.decay > 0.0
            && self.decay <= 1.0
            && self.threshold > 0.0
            && self.update_interval >= 1
            && self.cells_per_update >= 1;
        let cascades_ok =
            (1..=MAX_CASCADES).contains(&self.cascades) && (self.cascades == 1 || self.resolution.is_multiple_of(4));
        if ok && cascades_ok {
            let cells = crate::limits::product((self.resolution as u64).pow(3), self.cascades as u64);
            crate::limits::at_most("occupancy grid", "occupancy cells", cells, crate::limits::MAX_OCCUPANCY_CELLS)
        } else {
            Err(Error::InvalidInput {
                detail: format!("occupancy options {self:?}: need resolution 2-512 (a multiple of 4 with cascades), decay in (0, 1], a positive threshold, interval and cell count, 1-{MAX_CASCADES} cascades"),
            })
        }
    }
}

/// Whether `cell` (of a grid of `resolution`^3 cells a cascade) lies in an
/// outer cascade where an inner one is looked up instead: the inner cascade
/// covers the middle half of the next one on every axis.
pub fn is_shadowed_cell(cell: usize, resolution: usize) -> bool {
    let r = resolution;
    let k = cell / (r * r * r);
    if k == 0 {
        return false;
    }
    let local = cell % (r * r * r);
    let inner = |c: usize| (r / 4..r - r / 4).contains(&c);
    inner(local % r) && inner(local / r % r) && inner(local / (r * r))
}

#[derive(Debug, Clone)]
pub struct OccupancyGrid {
    pub options: OccupancyOptions,
    values: Vec<f32>,
    bits: Vec<u64>,
    /// False until the first full evaluation: every cell counts as occupied.
    initialised: bool,
    /// Updates done so far.
    updates: usize,
    /// Bumped whenever the bits may have changed, so a copy made from them
    /// (the display's innermost-only grid) knows when it is stale.
    revision: u64,
}

/// Fills the densities (second) of a run of unit-cube points (first).
pub type DensitiesOf<'a> = dyn Fn(&[[f32; 3]], &mut [f32]) + Sync + 'a;

impl OccupancyGrid {
    pub fn new(options: &OccupancyOptions) -> Result<Self> {
        options.check()?;
        let cells = options.resolution.pow(3) * options.cascades;
        Ok(Self {
            options: options.clone(),
            values: vec![0.0; cells],
            bits: vec![u64::MAX; cells.div_ceil(64)],
            initialised: false,
            updates: 0,
            revision: 0,
        })
    }

    pub fn resolution(&self) -> usize {
        self.options.resolution
    }

    pub fn cascades(&self) -> usize {
        self.options.cascades
    }

    /// Cells over all cascades.
    pub fn num_cells(&self) -> usize {
        self.values.len()
    }

    pub fn cells_per_cascade(&self) -> usize {
        self.options.resolution.pow(3)
    }

    /// Side of cascade `k`'s cube in unit-cube units (1 for the outermost).
    #[inline]
    pub fn cascade_side(&self, k: usize) -> f32 {
        1.0 / (1u32 << (self.options.cascades - 1 - k)) as f32
    }

    /// The innermost cascade's cube in unit-cube coordinates (min, max):
    /// the whole cube with one cascade, the object's box with several.
    pub fn innermost_bounds(&self) -> ([f32; 3], [f32; 3]) {
        let half = self.cascade_side(0) / 2.0;
        ([0.5 - half; 3], [0.5 + half; 3])
    }

    /// A copy in which every cell of the outer cascades reads empty, so a
    /// ray marched through it samples only the innermost cascade: the
    /// object without the background around it (the page's orbit view and
    /// mesh). With one cascade it is the same grid.
    pub fn innermost_only(&self) -> OccupancyGrid {
        let mut grid = self.clone();
        for cell in self.cells_per_cascade()..self.num_cells() {
            grid.bits[cell / 64] &= !(1u64 << (cell % 64));
        }
        grid
    }

    /// The innermost cascade holding a point of the unit cube, `None` outside it.
    #[inline]
    pub fn cascade_of(&self, pos: [f32; 3]) -> Option<usize> {
        if !pos.iter().all(|p| (0.0..=1.0).contains(p)) {
            return None;
        }
        let reach = pos.iter().fold(0f32, |m, p| m.max((p - 0.5).abs())) * 2.0;
        (0..self.options.cascades).find(|k| reach <= self.cascade_side(*k))
    }

    /// Cell index of a point of the unit cube, `None` outside it.
    #[inline]
    pub fn cell_of(&self, pos: [f32; 3]) -> Option<usize> {
        let r = self.options.resolution;
        let k = if self.options.cascades == 1 {
            if !pos.iter().all(|p| (0.0..=1.0).contains(p)) {
                return None;
            }
            0
        } else {
            self.cascade_of(pos)?
        };
        let side = self.cascade_side(k);
        let low = 0.5 - side / 2.0;
        let mut index = 0;
        for axis in (0..3).rev() {
            let c = (((pos[axis] - low) / side * r as f32) as usize).min(r - 1);
            index = index * r + c;
        }
        Some(k * r * r * r + index)
    }

    #[inline]
    pub fn is_occupied_cell(&self, cell: usize) -> bool {
        self.bits[cell / 64] >> (cell % 64) & 1 == 1
    }

    #[inline]
    pub fn is_occupied(&self, pos: [f32; 3]) -> bool {
        self.cell_of(pos).is_some_and(|cell| self.is_occupied_cell(cell))
    }

    /// Changes whenever the bits may have (an update, `set_all`, `set_bits`).
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// The occupancy bits, bit `cell % 64` of word `cell / 64` (for the GPU twin and weight files).
    pub fn bits(&self) -> &[u64] {
        &self.bits
    }

    /// Fraction of the cells a lookup can reach that are occupied.
    pub fn occupied_fraction(&self) -> f64 {
        let (mut reachable, mut ones) = (0usize, 0usize);
        for cell in (0..self.num_cells()).filter(|c| !self.is_shadowed(*c)) {
            reachable += 1;
            ones += self.is_occupied_cell(cell) as usize;
        }
        ones as f64 / reachable as f64
    }

    /// Whether `cell` lies in an outer cascade where an inner one is looked up instead.
    fn is_shadowed(&self, cell: usize) -> bool {
        is_shadowed_cell(cell, self.options.resolution)
    }

    /// A random point inside `cell`.
    fn point_in_cell(&self, cell: usize, rng: &mut Rng) -> [f32; 3] {
        let r = self.options.resolution;
        let k = cell / (r * r * r);
        let local = cell % (r * r * r);
        let side = self.cascade_side(k) as f64;
        let low = 0.5 - side / 2.0;
        let (x, y, z) = (local % r, local / r % r, local / (r * r));
        [x, y, z].map(|c| (low + (c as f64 + rng.next_f64()) / r as f64 * side) as f32)
    }

    /// Runs the grid's schedule for training step `step` (0-based): nothing
    /// during warm-up, full passes for the first `full_updates` updates,
    /// partial updates after.
    /// `density` is the field's density at a unit-cube point; `step_size`
    /// the march step in unit-cube units.
    pub fn maybe_update(
        &mut self,
        step: usize,
        density: &(dyn Fn([f32; 3]) -> f32 + Sync),
        step_size: f32,
        rng: &mut Rng,
        threads: usize,
    ) -> bool {
        let densities = |points: &[[f32; 3]], out: &mut [f32]| {
            for (value, pos) in out.iter_mut().zip(points) {
                *value = density(*pos);
            }
        };
        self.maybe_update_batched(step, &densities, step_size, rng, threads)
    }

    /// [`OccupancyGrid::maybe_update`] with `densities` filling the
    /// densities of a run of points at once (the field evaluates them a
    /// tile at a time).
    pub fn maybe_update_batched(
        &mut self,
        step: usize,
        densities: &DensitiesOf<'_>,
        step_size: f32,
        rng: &mut Rng,
        threads: usize,
    ) -> bool {
        if step + 1 < self.options.warmup_steps
            || (self.initialised
                && !(step + 1 - self.options.warmup_steps).is_multiple_of(self.options.update_interval))
        {
            return false;
        }
        let cells: Vec<usize> = if !self.initialised || self.updates < self.options.full_updates {
            (0..self.num_cells()).filter(|c| !self.is_shadowed(*c)).collect()
        } else {
            let occupied: Vec<usize> = (0..self.num_cells()).filter(|c| self.is_occupied_cell(*c)).collect();
            let n = self.options.cells_per_update;
            let mut cells: Vec<usize> =
                (0..n).map(|_| rng.below(self.num_cells() as u64) as usize).filter(|c| !self.is_shadowed(*c)).collect();
            if !occupied.is_empty() {
                cells.extend((0..n).map(|_| occupied[rng.below(occupied.len() as u64) as usize]));
            }
            cells
        };
        let points: Vec<[f32; 3]> = cells.iter().map(|c| self.point_in_cell(*c, rng)).collect();
        let mut values = vec![0f32; points.len()];
        // `threads`: a pool of that size, 0 the caller's; each point is its own, so any split gives one result.
        parallel::with_threads(threads, || {
            parallel::for_each_chunk_mut(&mut values, POINTS_PER_TASK, |start, chunk| {
                densities(&points[start..start + chunk.len()], chunk);
                for value in chunk.iter_mut() {
                    *value *= step_size;
                }
            })
        });
        if self.initialised {
            for v in &mut self.values {
                *v *= self.options.decay;
            }
        }
        for (cell, value) in cells.iter().zip(&values) {
            let v = &mut self.values[*cell];
            *v = v.max(*value);
        }
        self.initialised = true;
        self.updates += 1;
        self.refresh_bits();
        true
    }

    /// Sets every cell to `value` (tests, and loading a trained grid).
    pub fn set_all(&mut self, value: f32) {
        self.values.fill(value);
        self.initialised = true;
        self.updates = self.updates.max(self.options.full_updates);
        self.refresh_bits();
    }

    fn refresh_bits(&mut self) {
        self.revision += 1;
        // As instant-ngp: the mean of the innermost cascade.
        let inner = &self.values[..self.cells_per_cascade()];
        let mean = (inner.iter().map(|v| *v as f64).sum::<f64>() / inner.len() as f64) as f32;
        let threshold = self.options.threshold.min(mean);
        self.bits.fill(0);
        for (cell, v) in self.values.iter().enumerate() {
            if *v > threshold && !self.is_shadowed(cell) {
                self.bits[cell / 64] |= 1 << (cell % 64);
            }
        }
    }

    /// Occupancy as loaded from a weight file: values follow the bits (occupied
    /// cells get twice the threshold), so rendering skips what training skipped.
    pub fn set_bits(&mut self, bits: &[u64]) -> Result<()> {
        if bits.len() != self.bits.len() {
            return Err(Error::InvalidInput {
                detail: format!("occupancy bits: {} words for a grid of {}", bits.len(), self.bits.len()),
            });
        }
        self.bits.copy_from_slice(bits);
        self.revision += 1;
        let on = self.options.threshold * 2.0;
        for cell in 0..self.values.len() {
            self.values[cell] = if self.is_occupied_cell(cell) { on } else { 0.0 };
        }
        self.initialised = true;
        self.updates = self.updates.max(self.options.full_updates);
        Ok(())
    }

    /// Distance along a ray from `pos` (inside cell bounds) to where it leaves
    /// the cell it is in (of the cascade that holds `pos`); `inv_dir` holds
    /// 1 / direction per axis.
    #[inline]
    pub fn distance_to_cell_exit(&self, pos: [f32; 3], inv_dir: [f32; 3]) -> f32 {
        let k = if self.options.cascades == 1 { 0 } else { self.cascade_of(pos).unwrap_or(self.options.cascades - 1) };
        let side = self.cascade_side(k);
        let low = 0.5 - side / 2.0;
        let r = self.options.resolution as f32 / side;
        let mut exit = f32::INFINITY;
        for axis in 0..3 {
            let local = pos[axis] - low;
            let cell = (local * r).floor();
            let boundary = if inv_dir[axis] > 0.0 { (cell + 1.0) / r } else { cell / r };
            let t = (boundary - local) * inv_dir[axis];
            if t.is_finite() {
                exit = exit.min(t.max(0.0));
            }
        }
        exit
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn innermost_only_empties_the_outer_cascades_and_keeps_the_inner_one() {
        let grid = OccupancyGrid::new(&OccupancyOptions { resolution: 8, cascades: 3, ..Default::default() }).unwrap();
        // Every cell starts occupied.
        let (inner, outer, outside) = ([0.45, 0.55, 0.5], [0.2, 0.5, 0.5], [0.02, 0.98, 0.5]);
        assert!(grid.is_occupied(inner) && grid.is_occupied(outer) && grid.is_occupied(outside));
        let clipped = grid.innermost_only();
        assert!(clipped.is_occupied(inner));
        assert!(!clipped.is_occupied(outer) && !clipped.is_occupied(outside));
        assert_eq!(clipped.bits().iter().map(|w| w.count_ones() as usize).sum::<usize>(), 8 * 8 * 8);
        assert_eq!(grid.innermost_bounds(), ([0.375; 3], [0.625; 3]));
        // One cascade: the same grid, the whole cube.
        let single = OccupancyGrid::new(&OccupancyOptions { resolution: 8, ..Default::default() }).unwrap();
        assert_eq!(single.innermost_only().bits(), single.bits());
        assert_eq!(single.innermost_bounds(), ([0.0; 3], [1.0; 3]));
    }

    use super::*;

    fn ball(pos: [f32; 3]) -> f32 {
        let d2: f32 = pos.iter().map(|p| (p - 0.5) * (p - 0.5)).sum();
        if d2 < 0.2 * 0.2 {
            50.0
        } else {
            0.0
        }
    }

    #[test]
    fn the_grid_finds_a_ball_and_frees_the_rest() {
        let options = OccupancyOptions {
            resolution: 32,
            warmup_steps: 4,
            update_interval: 2,
            cells_per_update: 256,
            ..Default::default()
        };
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
        let options = OccupancyOptions {
            resolution: 8,
            warmup_steps: 1,
            update_interval: 1,
            cells_per_update: 4096,
            ..Default::default()
        };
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

    /// A young field's empty cells come back at the next full pass; after
    /// the full passes only the few cells drawn at random are looked at.
    #[test]
    fn the_first_updates_evaluate_every_cell() {
        let occupied_after = |full_updates: usize| {
            let options = OccupancyOptions {
                resolution: 8,
                warmup_steps: 1,
                update_interval: 1,
                cells_per_update: 4,
                full_updates,
                ..Default::default()
            };
            let mut grid = OccupancyGrid::new(&options).unwrap();
            let mut rng = Rng::new(4);
            grid.maybe_update(0, &|_| 0.0, 0.01, &mut rng, 1);
            assert_eq!(grid.occupied_fraction(), 0.0);
            grid.maybe_update(1, &|_| 10.0, 0.01, &mut rng, 1);
            grid.occupied_fraction()
        };
        assert_eq!(occupied_after(2), 1.0);
        // One full pass, then 4 random cells of 512.
        assert!(occupied_after(1) <= 4.0 / 512.0);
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

    #[test]
    fn cascades_nest_and_every_cell_maps_back_to_itself() {
        let grid = OccupancyGrid::new(&OccupancyOptions { resolution: 8, cascades: 3, ..Default::default() }).unwrap();
        assert_eq!((grid.cascade_side(0), grid.cascade_side(1), grid.cascade_side(2)), (0.25, 0.5, 1.0));
        assert_eq!(grid.cascade_of([0.5, 0.5, 0.5]), Some(0));
        assert_eq!(grid.cascade_of([0.6, 0.5, 0.45]), Some(0));
        assert_eq!(grid.cascade_of([0.5, 0.7, 0.5]), Some(1));
        assert_eq!(grid.cascade_of([0.5, 0.5, 0.05]), Some(2));
        assert_eq!(grid.cascade_of([0.5, 1.01, 0.5]), None);
        let mut rng = Rng::new(3);
        let mut reachable = 0;
        for cell in 0..grid.num_cells() {
            if grid.is_shadowed(cell) {
                continue;
            }
            reachable += 1;
            let pos = grid.point_in_cell(cell, &mut rng);
            assert_eq!(grid.cell_of(pos), Some(cell), "cell {cell} at {pos:?}");
        }
        // Cascades 1 and 2 each lose their central 4^3 cells to the next inner one.
        assert_eq!(reachable, 3 * 512 - 2 * 64);
        assert!(OccupancyGrid::new(&OccupancyOptions { resolution: 6, cascades: 2, ..Default::default() }).is_err());
    }

    #[test]
    fn cell_exit_distance_uses_the_cell_size_of_the_cascade() {
        let grid = OccupancyGrid::new(&OccupancyOptions { resolution: 4, cascades: 2, ..Default::default() }).unwrap();
        let along_x = [1.0, f32::INFINITY, f32::INFINITY];
        // Outer cascade, cells of 0.25: from 0.1 the face is at 0.25.
        assert!((grid.distance_to_cell_exit([0.1, 0.5, 0.5], along_x) - 0.15).abs() < 1e-6);
        // Inner cascade over [0.25, 0.75], cells of 0.125: from 0.3 the face is at 0.375.
        assert!((grid.distance_to_cell_exit([0.3, 0.5, 0.5], along_x) - 0.075).abs() < 1e-6);
    }

    /// An object much smaller than the box (as fox in its aabb_scale 4 box)
    /// plus a wall of background near the box's faces: the cascaded grid
    /// finds both and bounds the object with cells a quarter the size, so
    /// it marks far less empty space around it as occupied.
    #[test]
    fn cascades_bound_a_small_object_tighter_and_still_see_the_background() {
        const RADIUS: f32 = 0.06;
        const UPDATES: usize = 24;
        let scene = |pos: [f32; 3]| {
            let d2: f32 = pos.iter().map(|p| (p - 0.5) * (p - 0.5)).sum();
            let wall = pos.iter().any(|p| (p - 0.5).abs() > 0.45);
            if d2 < RADIUS * RADIUS || wall {
                50.0
            } else {
                0.0
            }
        };
        let occupied_volume_near_centre = |cascades: usize| {
            // No decay and many updates: a cell ends occupied when any of its samples hit.
            let options = OccupancyOptions {
                resolution: 32,
                warmup_steps: 1,
                update_interval: 1,
                decay: 1.0,
                cells_per_update: 32 * 32 * 32 * cascades,
                cascades,
                ..Default::default()
            };
            let mut grid = OccupancyGrid::new(&options).unwrap();
            let mut rng = Rng::new(5);
            for step in 0..UPDATES {
                grid.maybe_update(step, &scene, 0.01, &mut rng, 2);
            }
            assert!(
                grid.is_occupied([0.5, 0.5, 0.5])
                    && grid.is_occupied([0.02, 0.5, 0.5])
                    && grid.is_occupied([0.5, 0.97, 0.3])
            );
            assert!(!grid.is_occupied([0.5, 0.3, 0.5]) && !grid.is_occupied([0.2, 0.2, 0.8]));
            // Occupied volume within the innermost quarter-side cube around the centre.
            let mut volume = 0.0f64;
            let n = 128;
            for i in 0..n * n * n {
                let p = [i % n, i / n % n, i / (n * n)].map(|c| 0.375 + (c as f32 + 0.5) / n as f32 * 0.25);
                volume += grid.is_occupied(p) as u8 as f64;
            }
            volume / (n * n * n) as f64 * 0.25f64.powi(3)
        };
        let ball = 4.0 / 3.0 * std::f64::consts::PI * (RADIUS as f64).powi(3);
        let (one, three) = (occupied_volume_near_centre(1), occupied_volume_near_centre(3));
        eprintln!("occupied near the centre: 1 cascade {:.2} x the ball, 3 cascades {:.2} x", one / ball, three / ball);
        // Observed 1.89 and 1.22. With one cascade the ball (diameter 0.12)
        // touches a block of 4^3 cells of 1/32, 2.16 x its volume; cells of
        // 1/128 hug it within about one cell, (0.06 + 0.008)^3 / 0.06^3 = 1.46.
        assert!(three < 1.46 * ball && three > 0.9 * ball, "3 cascades: {three:.2e} for a ball of {ball:.2e}");
        assert!(
            one > 1.6 * ball && three < 0.75 * one,
            "1 cascade: {one:.2e}, 3 cascades {three:.2e} for a ball of {ball:.2e}"
        );
    }
}
