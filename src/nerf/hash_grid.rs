//! Multiresolution hash encoding (Müller et al. 2022, "Instant Neural
//! Graphics Primitives"): `L` grids of geometrically growing resolution over
//! the unit cube, each vertex holding `F = 2` trainable features. Coarse
//! levels whose `(N + 1)^3` vertices fit in the table are indexed densely;
//! finer ones share a table of `2^T` entries through instant-ngp's spatial
//! hash (coordinates times the primes 1, 2654435761, 805459861, xor-ed,
//! modulo `2^T`). A point's encoding is the trilinear interpolation of the
//! eight surrounding vertices on every level, concatenated. The encoding is
//! linear in the table, so its backward pass scatters the output gradient
//! into the same eight vertices with the same weights; the gradient with
//! respect to the point (for pose refinement) differentiates the weights.

use crate::error::{Error, Result};
use crate::synthetic::rng::Rng;

/// Features per level; instant-ngp's default, and what keeps the interpolation one pair of loads.
pub const FEATURES_PER_LEVEL: usize = 2;
/// instant-ngp's hash primes, one per axis.
const PRIMES: [u32; 3] = [1, 2_654_435_761, 805_459_861];
/// Table entries start uniform in +-this (instant-ngp: 1e-4), so the
/// initial field is near constant and every level starts to learn at once.
const INIT_RANGE: f32 = 1e-4;

#[derive(Debug, Clone, PartialEq)]
pub struct HashGridOptions {
    /// Number of levels `L`.
    pub levels: usize,
    /// `T`: each level holds at most `2^T` vertices.
    pub log2_table_size: u32,
    /// Resolution of the coarsest level, `N_min` (cells per unit-cube side).
    pub base_resolution: u32,
    /// Resolution of the finest level, `N_max`.
    pub finest_resolution: u32,
}

impl Default for HashGridOptions {
    /// 16 levels x 2 features, at most 2^17 entries per level, resolutions
    /// 16..1024 (levels 0-4 dense): 3,295,214 parameters, 13.2 MB of f32;
    /// with Adam's two moments 39.5 MB.
    /// instant-ngp uses 2^19 entries and N_max 2048 on the GPU; 2^17 keeps
    /// a browser tab within the 64 MB budget (see `nerf::field`).
    fn default() -> Self {
        Self { levels: 16, log2_table_size: 17, base_resolution: 16, finest_resolution: 1024 }
    }
}

impl HashGridOptions {
    pub fn check(&self) -> Result<()> {
        let ok = (1..=32).contains(&self.levels)
            && (4..=24).contains(&self.log2_table_size)
            && self.base_resolution >= 2
            && self.finest_resolution >= self.base_resolution
            && self.finest_resolution <= 1 << 16;
        if ok {
            crate::limits::at_most(
                "hash grid",
                "table parameters",
                self.table_params(),
                crate::limits::MAX_FIELD_PARAMS,
            )
        } else {
            Err(Error::InvalidInput {
                detail: format!("hash grid options {self:?}: need 1-32 levels, 2^4..2^24 entries, 2 <= base resolution <= finest resolution <= 65536"),
            })
        }
    }

    /// Each level's resolution and table entries, in u64 so that wasm32 and
    /// native agree: `(N + 1)^3` of N = 2047 is 2^33, which wraps a 32-bit usize.
    fn level_sizes(&self) -> impl Iterator<Item = (u32, u64, bool)> + '_ {
        let scale = self.level_scale();
        let hashed_size = 1u64 << self.log2_table_size.min(63);
        (0..self.levels).map(move |l| {
            // The nudge keeps N_min b^(L-1) = N_max from rounding down to N_max - 1.
            let resolution = ((self.base_resolution as f64 * scale.powi(l as i32) + 1e-6).floor() as u32)
                .clamp(self.base_resolution, self.finest_resolution);
            let vertices = (resolution as u64 + 1).pow(3);
            let dense = vertices <= hashed_size;
            (resolution, if dense { vertices } else { hashed_size }, dense)
        })
    }

    /// f32s of the table these options make, before any is allocated.
    pub fn table_params(&self) -> u64 {
        self.level_sizes()
            .fold(0u64, |sum, (_, size, _)| sum.saturating_add(size))
            .saturating_mul(FEATURES_PER_LEVEL as u64)
    }

    /// Per-level growth factor `b = exp((ln N_max - ln N_min) / (L - 1))`.
    pub fn level_scale(&self) -> f64 {
        if self.levels <= 1 {
            return 1.0;
        }
        (((self.finest_resolution as f64).ln() - (self.base_resolution as f64).ln()) / (self.levels - 1) as f64).exp()
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Level {
    resolution: u32,
    /// First entry of this level in the table.
    offset: usize,
    /// Entries of this level: `(N + 1)^3` when dense, else `2^T`.
    size: usize,
    dense: bool,
}

/// The encoding's parameters and layout. `table` is `[entry][feature]`.
#[derive(Debug, Clone)]
pub struct HashGrid {
    pub options: HashGridOptions,
    levels: Vec<Level>,
    pub table: Vec<f32>,
}

/// The gradient of a hash table (`[entry][feature]`, as the table) that
/// knows which entries it holds anything in. A late training step touches a
/// few per cent of a 2^17-entry level, so zeroing and summing only those
/// entries replaces passes over the whole table, in the same order of
/// additions entry by entry.
#[derive(Debug, Clone)]
pub struct TableGrads {
    values: Vec<f32>,
    /// The entries added to since the last zeroing, each once, in the order first touched.
    touched: Vec<u32>,
    /// One bit an entry: whether it is in `touched`.
    marks: Vec<u64>,
    /// Whether entries may hold values without being in `touched`
    /// (after [`TableGrads::values_mut`] or a dense sum).
    all: bool,
}

impl TableGrads {
    /// Zeros for a table of `len` floats.
    pub fn new(len: usize) -> Self {
        let entries = len.div_ceil(FEATURES_PER_LEVEL);
        Self { values: vec![0.0; len], touched: Vec::new(), marks: vec![0; entries.div_ceil(64)], all: false }
    }

    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The values to write as a whole; every entry counts as touched until the next zeroing.
    pub fn values_mut(&mut self) -> &mut [f32] {
        self.all = true;
        &mut self.values
    }

    /// Entries that may hold a value (all of them after a dense write).
    pub fn touched_entries(&self) -> usize {
        if self.all {
            self.values.len() / FEATURES_PER_LEVEL
        } else {
            self.touched.len()
        }
    }

    /// The entries that hold values, in the order first touched; `None`
    /// after a dense write, when any entry may.
    pub fn touched(&self) -> Option<&[u32]> {
        (!self.all).then_some(self.touched.as_slice())
    }

    /// Adds `features[k * F..(k + 1) * F]` to entry `entries[k]` for each
    /// k, in order (another gradient sent as its touched entries). Checks
    /// every entry and the lengths first: on an error nothing is added.
    pub fn add_listed(&mut self, entries: &[u32], features: &[f32]) -> std::result::Result<(), String> {
        let count = self.values.len() / FEATURES_PER_LEVEL;
        if entries.len().checked_mul(FEATURES_PER_LEVEL) != Some(features.len()) {
            return Err(format!("{} features for {} listed entries", features.len(), entries.len()));
        }
        if let Some(bad) = entries.iter().find(|&&e| e as usize >= count) {
            return Err(format!("entry {bad} of a table of {count}"));
        }
        for (&entry, d) in entries.iter().zip(features.chunks_exact(FEATURES_PER_LEVEL)) {
            self.add(entry as usize, d.try_into().expect("chunks of F"));
        }
        Ok(())
    }

    /// Adds `d` to entry `entry`'s features.
    #[inline(always)]
    pub fn add(&mut self, entry: usize, d: [f32; FEATURES_PER_LEVEL]) {
        let (word, bit) = (entry / 64, 1u64 << (entry % 64));
        if self.marks[word] & bit == 0 {
            self.marks[word] |= bit;
            self.touched.push(entry as u32);
        }
        let at = entry * FEATURES_PER_LEVEL;
        for (value, d) in self.values[at..at + FEATURES_PER_LEVEL].iter_mut().zip(d) {
            *value += d;
        }
    }

    /// Back to zeros: only the touched entries, unless there are many.
    pub fn zero(&mut self) {
        if self.all || self.touched.len() * DENSE_SHARE > self.values.len() / FEATURES_PER_LEVEL {
            self.values.fill(0.0);
            self.marks.fill(0);
        } else {
            for &entry in &self.touched {
                let at = entry as usize * FEATURES_PER_LEVEL;
                self.values[at..at + FEATURES_PER_LEVEL].fill(0.0);
                self.marks[entry as usize / 64] = 0;
            }
        }
        self.touched.clear();
        self.all = false;
    }

    /// `self += others[0]`, then `others[1]`, and so on. Entry by entry the
    /// additions are those of a dense sum in that order, less the ones that
    /// add an untouched zero; many touched entries take the dense sum,
    /// spread over the pool in runs of the table.
    pub fn add_all(&mut self, others: &[&TableGrads]) {
        let entries = self.values.len() / FEATURES_PER_LEVEL;
        let touched: usize = others.iter().map(|o| o.touched_entries()).sum();
        if touched * DENSE_SHARE > entries {
            const VALUES_PER_TASK: usize = 1 << 16;
            crate::parallel::for_each_chunk_mut(&mut self.values, VALUES_PER_TASK, |start, run| {
                let end = start + run.len();
                for other in others {
                    for (x, y) in run.iter_mut().zip(&other.values[start..end]) {
                        *x += y;
                    }
                }
            });
            self.all = true;
            return;
        }
        for other in others {
            for &entry in &other.touched {
                let at = entry as usize * FEATURES_PER_LEVEL;
                let d: [f32; FEATURES_PER_LEVEL] = other.values[at..at + FEATURES_PER_LEVEL].try_into().unwrap();
                self.add(entry as usize, d);
            }
        }
    }
}

/// [`TableGrads`] takes whole passes once more than one entry in this many is touched.
const DENSE_SHARE: usize = 8;

impl PartialEq for TableGrads {
    /// Equal values; which entries were touched is bookkeeping.
    fn eq(&self, other: &Self) -> bool {
        self.values == other.values
    }
}

/// The eight interpolation corners of one level: table indices and weights.
#[derive(Debug, Clone, Copy)]
struct Corners {
    index: [usize; 8],
    weight: [f32; 8],
    /// The point's place in its cell on each axis.
    frac: [f32; 3],
}

impl HashGrid {
    pub fn new(options: &HashGridOptions, seed: u64) -> Result<Self> {
        options.check()?;
        // check() bounded the total by MAX_FIELD_PARAMS, so every size fits a usize.
        let mut levels = Vec::with_capacity(options.levels);
        let mut offset = 0;
        for (resolution, size, dense) in options.level_sizes() {
            let size = size as usize;
            levels.push(Level { resolution, offset, size, dense });
            offset += size;
        }
        let mut rng = Rng::new(seed);
        let table = (0..offset * FEATURES_PER_LEVEL)
            .map(|_| rng.uniform(-INIT_RANGE as f64, INIT_RANGE as f64) as f32)
            .collect();
        Ok(Self { options: options.clone(), levels, table })
    }

    /// Length of the encoding: `L * F`.
    pub fn output_dim(&self) -> usize {
        self.levels.len() * FEATURES_PER_LEVEL
    }

    pub fn num_params(&self) -> usize {
        self.table.len()
    }

    /// Resolution of each level, coarsest first.
    pub fn resolutions(&self) -> Vec<u32> {
        self.levels.iter().map(|level| level.resolution).collect()
    }

    /// Whether each level is indexed densely (no hash collisions).
    pub fn dense_levels(&self) -> Vec<bool> {
        self.levels.iter().map(|level| level.dense).collect()
    }

    #[inline]
    fn corners(level: &Level, pos: [f32; 3]) -> Corners {
        let res = level.resolution;
        let mut cell = [0u32; 3];
        let mut frac = [0f32; 3];
        for axis in 0..3 {
            let p = pos[axis].clamp(0.0, 1.0) * res as f32;
            // p >= 0 (or NaN, which casts to 0 as floor's NaN would): the
            // cast truncates, which is floor here, without a libm call.
            let c = (p as u32).min(res - 1);
            cell[axis] = c;
            frac[axis] = p - c as f32;
        }
        let side = res as usize + 1;
        let mut out = Corners { index: [0; 8], weight: [0.0; 8], frac };
        for corner in 0..8 {
            let mut weight = 1.0;
            let mut v = [0u32; 3];
            for axis in 0..3 {
                let up = (corner >> axis) & 1 == 1;
                v[axis] = cell[axis] + up as u32;
                weight *= if up { frac[axis] } else { 1.0 - frac[axis] };
            }
            let local = if level.dense {
                v[0] as usize + side * (v[1] as usize + side * v[2] as usize)
            } else {
                ((v[0].wrapping_mul(PRIMES[0]) ^ v[1].wrapping_mul(PRIMES[1]) ^ v[2].wrapping_mul(PRIMES[2])) as usize)
                    & (level.size - 1)
            };
            out.index[corner] = level.offset + local;
            out.weight[corner] = weight;
        }
        out
    }

    /// Encodes a point of the unit cube (clamped into it) into `out`
    /// (`output_dim` values, level-major).
    pub fn encode(&self, pos: [f32; 3], out: &mut [f32]) {
        for (l, level) in self.levels.iter().enumerate() {
            let corners = Self::corners(level, pos);
            let mut feature = [0f32; FEATURES_PER_LEVEL];
            for k in 0..8 {
                let entry = corners.index[k] * FEATURES_PER_LEVEL;
                for (f, value) in feature.iter_mut().zip(&self.table[entry..entry + FEATURES_PER_LEVEL]) {
                    *f += corners.weight[k] * value;
                }
            }
            out[l * FEATURES_PER_LEVEL..(l + 1) * FEATURES_PER_LEVEL].copy_from_slice(&feature);
        }
    }

    /// Adds d loss / d table to `grad_table` for one encoded point, given
    /// d loss / d encoding.
    pub fn backward(&self, pos: [f32; 3], d_encoding: &[f32], grad_table: &mut TableGrads) {
        self.scatter::<false>(pos, d_encoding, grad_table);
    }

    /// [`HashGrid::backward`], and d loss / d point: what moving the point
    /// would do through the interpolation weights (zero on an axis where the
    /// point lies outside the cube and was clamped).
    pub fn backward_with_point(&self, pos: [f32; 3], d_encoding: &[f32], grad_table: &mut TableGrads) -> [f32; 3] {
        self.scatter::<true>(pos, d_encoding, grad_table)
    }

    fn scatter<const POINT: bool>(&self, pos: [f32; 3], d_encoding: &[f32], grad_table: &mut TableGrads) -> [f32; 3] {
        let mut d_point = [0f32; 3];
        // A clamped axis has no gradient.
        let inside = pos.map(|p| (0.0..=1.0).contains(&p));
        for (l, level) in self.levels.iter().enumerate() {
            let d = &d_encoding[l * FEATURES_PER_LEVEL..(l + 1) * FEATURES_PER_LEVEL];
            if d.iter().all(|g| *g == 0.0) {
                continue;
            }
            let corners = Self::corners(level, pos);
            let res = level.resolution as f32;
            for k in 0..8 {
                grad_table.add(corners.index[k], std::array::from_fn(|f| corners.weight[k] * d[f]));
                let entry = corners.index[k] * FEATURES_PER_LEVEL;
                if POINT {
                    // d weight / d pos[a] = res * (+-1) * the other two axes' factors.
                    let along: f32 = (0..FEATURES_PER_LEVEL).map(|f| d[f] * self.table[entry + f]).sum();
                    let factor = |axis: usize| {
                        if (k >> axis) & 1 == 1 {
                            corners.frac[axis]
                        } else {
                            1.0 - corners.frac[axis]
                        }
                    };
                    for (a, slot) in d_point.iter_mut().enumerate() {
                        if !inside[a] {
                            continue;
                        }
                        let sign = if (k >> a) & 1 == 1 { 1.0 } else { -1.0 };
                        let others = factor((a + 1) % 3) * factor((a + 2) % 3);
                        *slot += res * sign * others * along;
                    }
                }
            }
        }
        d_point
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> HashGrid {
        let options = HashGridOptions { levels: 6, log2_table_size: 10, base_resolution: 2, finest_resolution: 64 };
        let mut grid = HashGrid::new(&options, 5).unwrap();
        // Larger, varied entries than the init, so interpolation errors show.
        let mut rng = Rng::new(9);
        for v in &mut grid.table {
            *v = rng.uniform(-1.0, 1.0) as f32;
        }
        grid
    }

    /// The encoding is linear in the table, so a central difference is exact
    /// up to f32 rounding of sums of 8 products of order 1: ~1e-6 absolute,
    /// divided by the step 1e-2 -> ~1e-4. A wrong weight or index is off by
    /// the weight itself (>= 1e-3 at the points checked).
    const FD_STEP: f32 = 1e-2;
    const FD_ABS_TOL: f64 = 5e-4;

    #[test]
    fn levels_grow_geometrically_and_coarse_levels_are_dense() {
        let options = HashGridOptions::default();
        let b = options.level_scale();
        // b = exp((ln 1024 - ln 16) / 15) = 64^(1/15).
        assert!((b - 64f64.powf(1.0 / 15.0)).abs() < 1e-12);
        let grid = HashGrid::new(&options, 1).unwrap();
        let res = grid.resolutions();
        assert_eq!((res[0], *res.last().unwrap()), (16, 1024));
        assert!(res.windows(2).all(|w| w[1] > w[0]));
        let dense = grid.dense_levels();
        // (N + 1)^3 <= 2^17 exactly for N <= 49.
        for (r, d) in res.iter().zip(&dense) {
            assert_eq!(*d, (*r as usize + 1).pow(3) <= 1 << 17, "resolution {r}");
        }
        assert!(dense[0] && !dense[15]);
    }

    #[test]
    fn encoding_interpolates_vertices_exactly() {
        let grid = small();
        let mut at_vertex = vec![0.0; grid.output_dim()];
        // On the coarsest level (resolution 2, dense, 3 vertices a side) the
        // point (0.5, 0, 1) is the vertex (1, 0, 2), entry 1 + 3 * (0 + 3 * 2).
        grid.encode([0.5, 0.0, 1.0], &mut at_vertex);
        assert_eq!(grid.levels[0].resolution, 2);
        assert_eq!(&at_vertex[0..2], &grid.table[19 * 2..19 * 2 + 2]);
        // Continuity: points either side of a cell face encode to nearly the same thing.
        let mut left = vec![0.0; grid.output_dim()];
        let mut right = vec![0.0; grid.output_dim()];
        grid.encode([0.5 - 1e-5, 0.3, 0.6], &mut left);
        grid.encode([0.5 + 1e-5, 0.3, 0.6], &mut right);
        let jump = left.iter().zip(&right).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(jump < 1e-2, "the encoding jumps by {jump} across a cell face");
        // And it does vary inside a cell.
        grid.encode([0.52, 0.3, 0.6], &mut right);
        assert!(left.iter().zip(&right).any(|(a, b)| (a - b).abs() > 1e-3));
    }

    #[test]
    fn table_gradient_matches_finite_differences() {
        let mut grid = small();
        let points = [[0.13f32, 0.71, 0.42], [0.9, 0.05, 0.33], [0.5, 0.5, 0.999]];
        let mut rng = Rng::new(11);
        let upstream: Vec<f32> = (0..grid.output_dim()).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let loss = |grid: &HashGrid| -> f64 {
            let mut out = vec![0.0; grid.output_dim()];
            let mut total = 0.0f64;
            for p in points {
                grid.encode(p, &mut out);
                total += out.iter().zip(&upstream).map(|(o, u)| *o as f64 * *u as f64).sum::<f64>();
            }
            total
        };
        let mut grads = TableGrads::new(grid.num_params());
        for p in points {
            grid.backward(p, &upstream, &mut grads);
        }
        let grad = grads.values();
        let touched: Vec<usize> = (0..grad.len()).filter(|&i| grad[i] != 0.0).collect();
        // 3 points x 6 levels x 8 corners x 2 features, less any shared corners.
        assert!(touched.len() > 200, "only {} table entries got a gradient", touched.len());
        let mut checked = 0;
        for &i in touched.iter().step_by(7).chain([0usize, 1, grad.len() - 1].iter()) {
            let original = grid.table[i];
            grid.table[i] = original + FD_STEP;
            let plus = loss(&grid);
            grid.table[i] = original - FD_STEP;
            let minus = loss(&grid);
            grid.table[i] = original;
            let numeric = (plus - minus) / (2.0 * FD_STEP as f64);
            assert!(
                (grad[i] as f64 - numeric).abs() < FD_ABS_TOL,
                "entry {i}: analytic {} vs finite difference {numeric}",
                grad[i]
            );
            checked += 1;
        }
        assert!(checked > 30);
    }

    /// The encoding is piecewise trilinear in the point: inside a cell of
    /// every level a central difference of 1e-5 is exact up to f32 rounding
    /// (~1e-6 / 2e-5 = 0.05 on a gradient of order 10-100); a wrong sign or
    /// factor is off by a whole term of that size.
    #[test]
    fn point_gradient_matches_finite_differences() {
        let grid = small();
        let mut rng = Rng::new(12);
        let upstream: Vec<f32> = (0..grid.output_dim()).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let loss = |p: [f64; 3]| -> f64 {
            let mut out = vec![0.0; grid.output_dim()];
            grid.encode(p.map(|v| v as f32), &mut out);
            out.iter().zip(&upstream).map(|(o, u)| *o as f64 * *u as f64).sum()
        };
        let mut checked = 0;
        for _ in 0..20 {
            let p = [0; 3].map(|_| rng.uniform(0.02, 0.98));
            let mut grad = TableGrads::new(grid.num_params());
            let analytic = grid.backward_with_point(p.map(|v| v as f32), &upstream, &mut grad);
            let mut table_only = TableGrads::new(grid.num_params());
            grid.backward(p.map(|v| v as f32), &upstream, &mut table_only);
            assert_eq!(grad, table_only, "the table gradient must not change");
            for a in 0..3 {
                let h = 1e-5;
                let (mut plus, mut minus) = (p, p);
                plus[a] += h;
                minus[a] -= h;
                // A step across a cell face of any level breaks the difference: skip those.
                let crosses = grid
                    .resolutions()
                    .iter()
                    .any(|&r| (plus[a] as f32 * r as f32).floor() != (minus[a] as f32 * r as f32).floor());
                if crosses {
                    continue;
                }
                let numeric = (loss(plus) - loss(minus)) / (2.0 * h);
                let tol = 0.02 * numeric.abs() + 0.2;
                assert!((analytic[a] as f64 - numeric).abs() < tol, "axis {a} at {p:?}: {} vs {numeric}", analytic[a]);
                checked += 1;
            }
        }
        assert!(checked >= 30, "only {checked} axes checked");
        // Outside the cube the clamp holds the encoding still on that axis.
        let mut grad = TableGrads::new(grid.num_params());
        let outside = grid.backward_with_point([1.2, 0.4, 0.6], &upstream, &mut grad);
        assert_eq!(outside[0], 0.0);
        assert!(outside[1] != 0.0 && outside[2] != 0.0);
    }

    /// Touched-entry sums and zeroing give the values of dense ones, on
    /// the sparse path (few entries) and the dense one (many), and after a
    /// dense write through `values_mut`.
    #[test]
    fn table_grads_sum_and_zero_as_dense_buffers_do() {
        const LEN: usize = 2 * 4096;
        let mut rng = Rng::new(21);
        let mut buffers: Vec<TableGrads> = (0..4).map(|_| TableGrads::new(LEN)).collect();
        for (round, adds) in [(0, 40usize), (1, 3000), (2, 25), (3, 60)] {
            let mut dense = vec![vec![0f32; LEN]; 4];
            for (b, buffer) in buffers.iter_mut().enumerate() {
                if round == 3 && b == 2 {
                    // A dense write: every entry counts as touched.
                    for (i, v) in buffer.values_mut().iter_mut().enumerate() {
                        *v = (i % 7) as f32 * 0.25;
                        dense[b][i] = *v;
                    }
                }
                for _ in 0..adds {
                    let entry = rng.below((LEN / 2) as u64) as usize;
                    let d = [rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32];
                    buffer.add(entry, d);
                    dense[b][2 * entry] += d[0];
                    dense[b][2 * entry + 1] += d[1];
                }
                assert_eq!(buffer.values(), &dense[b][..], "round {round}, buffer {b}");
            }
            let (first, rest) = buffers.split_at_mut(1);
            first[0].add_all(&rest.iter().collect::<Vec<_>>());
            let mut sum = dense[0].clone();
            for other in &dense[1..] {
                for (x, y) in sum.iter_mut().zip(other) {
                    *x += y;
                }
            }
            assert_eq!(first[0].values(), &sum[..], "round {round}: the sum");
            for buffer in buffers.iter_mut() {
                buffer.zero();
                assert!(buffer.values().iter().all(|v| *v == 0.0), "round {round}: zeroed");
                assert_eq!(buffer.touched_entries(), 0);
            }
        }
    }

    #[test]
    fn listed_entries_add_as_the_buffer_they_came_from() {
        // Few entries touched of many: the sum takes its sparse path.
        const LEN: usize = 2 * 20_000;
        let mut rng = Rng::new(5);
        let mut sent = TableGrads::new(LEN);
        let mut own = TableGrads::new(LEN);
        for _ in 0..300 {
            let d = [rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32];
            sent.add(rng.below(1000) as usize, d);
            own.add(rng.below(1000) as usize, [d[1], d[0]]);
        }
        let entries = sent.touched().expect("only adds").to_vec();
        assert!(entries.len() < 300, "some entries were added to twice");
        let features: Vec<f32> =
            entries.iter().flat_map(|&e| sent.values()[2 * e as usize..2 * e as usize + 2].to_vec()).collect();
        let mut summed = own.clone();
        summed.add_all(&[&sent]);
        let mut listed = own.clone();
        listed.add_listed(&entries, &features).unwrap();
        assert_eq!(listed.values(), summed.values());
        assert_eq!(listed.touched_entries(), summed.touched_entries());
        // Hostile lists change nothing.
        let before = listed.values().to_vec();
        assert!(listed.add_listed(&[3, 20_000], &[1.0; 4]).is_err(), "an entry past the table");
        assert!(listed.add_listed(&[3], &[1.0; 3]).is_err(), "a feature short");
        assert_eq!(listed.values(), &before[..]);
        listed.values_mut();
        assert!(listed.touched().is_none(), "after a dense write any entry may hold a value");
    }

    #[test]
    fn hashed_levels_use_the_instant_ngp_hash() {
        let grid = small();
        let level = *grid.levels.iter().find(|l| !l.dense).unwrap();
        // The vertex (3, 5, 7) is the low corner of the cell a point just above it falls in.
        let r = level.resolution as f32;
        let corners = HashGrid::corners(&level, [3.0 / r + 1e-4, 5.0 / r + 1e-4, 7.0 / r + 1e-4]);
        let expected =
            ((3u32 ^ 5u32.wrapping_mul(2_654_435_761) ^ 7u32.wrapping_mul(805_459_861)) as usize) & (level.size - 1);
        assert_eq!(corners.index[0], level.offset + expected);
        assert!(corners.weight[0] > 0.99);
    }
}
