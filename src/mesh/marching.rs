//! Iso-surface extraction on a regular grid: each grid cube is split into
//! the six tetrahedra of its Kuhn (Freudenthal) decomposition, all sharing
//! the cube's main diagonal, and each tetrahedron is cut by the plane of
//! its linearly interpolated density (marching tetrahedra). Unlike classic
//! marching cubes this needs no 256-case table and has no ambiguous cases:
//! the decomposition is the same in every cube, so neighbouring cubes cut
//! their shared faces identically and the surface is closed wherever the
//! level set does not leave the grid. Every tetrahedron edge joins a grid
//! point `p` to `p + d` for one of seven 0/1 offsets `d`, so a vertex is
//! named by (grid point, offset) and shared by all the triangles that meet
//! there: the mesh comes out indexed.
//!
//! Work is split into slabs of z layers, processed in parallel natively.
//! Each slab keeps two layers of vertex indices and three of densities, so
//! memory does not grow with the grid (a 256^3 grid is never stored).
//! Neighbouring slabs both create the vertices of the layer they share, in
//! the same order, so the merge maps one onto the other without a hash.

use super::Mesh;
use crate::error::{Error, Result};

/// The grid and the level: `resolution` samples per axis from `min` to
/// `max` (both included); the solid is where density >= `iso_level`.
#[derive(Debug, Clone, PartialEq)]
pub struct GridOptions {
    pub resolution: usize,
    pub min: [f32; 3],
    pub max: [f32; 3],
    pub iso_level: f32,
    /// Threads natively (a pool of this size; 0 = the caller's pool, all cores unless it chose fewer); one under wasm32.
    pub threads: usize,
}

impl Default for GridOptions {
    fn default() -> Self {
        Self { resolution: 256, min: [0.0; 3], max: [1.0; 3], iso_level: 0.0, threads: 0 }
    }
}

/// More samples per axis than this would overflow u32 vertex names' room.
const MAX_RESOLUTION: usize = 1024;
/// z layers of cubes per slab: small enough that threads share the work
/// evenly when the surface sits in a few layers, large enough that the
/// layer a slab shares with the next is a small overhead.
const LAYERS_PER_SLAB: usize = 8;

impl GridOptions {
    pub fn check(&self) -> Result<()> {
        let box_ok = (0..3).all(|k| self.min[k].is_finite() && self.max[k].is_finite() && self.max[k] > self.min[k]);
        if (2..=MAX_RESOLUTION).contains(&self.resolution) && box_ok && self.iso_level.is_finite() {
            Ok(())
        } else {
            Err(Error::InvalidInput { detail: format!("grid options {self:?}: need 2-{MAX_RESOLUTION} samples per axis, a box with max > min on every axis and a finite iso level") })
        }
    }

    fn spacing(&self) -> [f32; 3] {
        [0, 1, 2].map(|k| (self.max[k] - self.min[k]) / (self.resolution - 1) as f32)
    }
}

/// The six tetrahedra of a cube, as corner bitmasks (x = 1, y = 2, z = 4):
/// one per order in which the path from corner 0 to corner 7 adds the axes.
const KUHN_TETRAHEDRA: [[u8; 4]; 6] =
    [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]];
const EDGE_KINDS: usize = 7;
const NO_VERTEX: u32 = u32::MAX;

fn offset_of(bits: u8) -> [usize; 3] {
    [(bits & 1) as usize, (bits >> 1 & 1) as usize, (bits >> 2 & 1) as usize]
}

struct SlabOutput {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    /// Vertices of the slab's last origin layer (shared with the next slab).
    top_layer_vertices: usize,
}

/// Extracts the surface `density = iso_level` of `density` over the grid,
/// triangles wound so their normal points from high density to low.
pub fn extract_isosurface(density: &(dyn Fn([f32; 3]) -> f32 + Sync), options: &GridOptions) -> Result<Mesh> {
    options.check()?;
    let n = options.resolution;
    let cube_layers = n - 1;
    let slabs: Vec<(usize, usize)> =
        (0..cube_layers).step_by(LAYERS_PER_SLAB).map(|z0| (z0, (z0 + LAYERS_PER_SLAB).min(cube_layers))).collect();
    // One task per slab on a pool of `options.threads` (0: the caller's), in slab order.
    let outputs: Vec<SlabOutput> = crate::parallel::with_threads(options.threads, || {
        crate::parallel::map(&slabs, |&(z0, z1)| extract_slab(density, options, z0, z1))
    });
    Ok(merge_slabs(outputs))
}

fn merge_slabs(outputs: Vec<SlabOutput>) -> Mesh {
    let last = outputs.len() - 1;
    // Vertices a slab contributes: all but its top layer, which the next slab owns.
    let body: Vec<usize> = outputs
        .iter()
        .enumerate()
        .map(|(i, o)| if i == last { o.positions.len() } else { o.positions.len() - o.top_layer_vertices })
        .collect();
    let mut offsets = vec![0usize; outputs.len() + 1];
    for i in 0..outputs.len() {
        offsets[i + 1] = offsets[i] + body[i];
    }
    let mut mesh = Mesh {
        positions: Vec::with_capacity(offsets[outputs.len()]),
        triangles: Vec::with_capacity(outputs.iter().map(|o| o.triangles.len()).sum()),
        ..Default::default()
    };
    for (i, out) in outputs.into_iter().enumerate() {
        let (own, offset, next_offset) = (body[i] as u32, offsets[i] as u32, offsets[i + 1] as u32);
        mesh.positions.extend_from_slice(&out.positions[..body[i]]);
        mesh.triangles.extend(
            out.triangles.iter().map(|tri| tri.map(|v| if v < own { offset + v } else { next_offset + (v - own) })),
        );
    }
    mesh
}

/// Cubes with z in `z0..z1`, creating vertices on origin layers `z0..=z1`.
fn extract_slab(density: &(dyn Fn([f32; 3]) -> f32 + Sync), options: &GridOptions, z0: usize, z1: usize) -> SlabOutput {
    let n = options.resolution;
    let spacing = options.spacing();
    let point = |x: usize, y: usize, z: usize| {
        [
            options.min[0] + x as f32 * spacing[0],
            options.min[1] + y as f32 * spacing[1],
            options.min[2] + z as f32 * spacing[2],
        ]
    };
    let sample_layer = |z: usize, layer: &mut Vec<f32>| {
        layer.clear();
        if z < n {
            for y in 0..n {
                for x in 0..n {
                    layer.push(density(point(x, y, z)));
                }
            }
        }
    };
    let iso = options.iso_level;
    let mut out = SlabOutput { positions: Vec::new(), triangles: Vec::new(), top_layer_vertices: 0 };
    // densities of layers z, z + 1, z + 2 and vertex indices of origin layers z, z + 1.
    let mut dens = [Vec::with_capacity(n * n), Vec::with_capacity(n * n), Vec::with_capacity(n * n)];
    sample_layer(z0, &mut dens[0]);
    sample_layer(z0 + 1, &mut dens[1]);
    sample_layer(z0 + 2, &mut dens[2]);
    let mut index = [vec![NO_VERTEX; n * n * EDGE_KINDS], vec![NO_VERTEX; n * n * EDGE_KINDS]];
    // Vertices of origin layer z from the densities of layers z (dens[lo]) and z + 1 (dens[hi]).
    let make_vertices = |z: usize, lo: &[f32], hi: &[f32], index: &mut [u32], positions: &mut Vec<[f32; 3]>| -> usize {
        let before = positions.len();
        index.fill(NO_VERTEX);
        for y in 0..n {
            for x in 0..n {
                let a = lo[y * n + x];
                for kind in 0..EDGE_KINDS {
                    let [dx, dy, dz] = offset_of(kind as u8 + 1);
                    let (xe, ye, ze) = (x + dx, y + dy, z + dz);
                    if xe >= n || ye >= n || ze >= n {
                        continue;
                    }
                    let b = if dz == 0 { lo[ye * n + xe] } else { hi[ye * n + xe] };
                    if (a >= iso) == (b >= iso) {
                        continue;
                    }
                    let t = ((iso - a) / (b - a)).clamp(0.0, 1.0);
                    let (pa, pb) = (point(x, y, z), point(xe, ye, ze));
                    index[(y * n + x) * EDGE_KINDS + kind] = positions.len() as u32;
                    positions.push([0, 1, 2].map(|k| pa[k] + t * (pb[k] - pa[k])));
                }
            }
        }
        positions.len() - before
    };
    make_vertices(z0, &dens[0], &dens[1], &mut index[0], &mut out.positions);
    for z in z0..z1 {
        let added = {
            let (lo, hi) = (&dens[1], &dens[2]);
            make_vertices(z + 1, lo, hi, &mut index[1], &mut out.positions)
        };
        if z + 1 == z1 {
            out.top_layer_vertices = added;
        }
        cut_cube_layer(n, iso, &dens[0], &dens[1], &index[0], &index[1], &out.positions, &mut out.triangles);
        // Roll the layers down by one.
        dens.rotate_left(1);
        sample_layer(z + 3, &mut dens[2]);
        index.swap(0, 1);
    }
    out
}

/// Triangles of every cube of one layer (corners on density layers `lo`
/// and `hi`, vertices on origin layers with indices `index_lo`, `index_hi`).
#[allow(clippy::too_many_arguments)]
fn cut_cube_layer(
    n: usize,
    iso: f32,
    lo: &[f32],
    hi: &[f32],
    index_lo: &[u32],
    index_hi: &[u32],
    positions: &[[f32; 3]],
    triangles: &mut Vec<[u32; 3]>,
) {
    for y in 0..n - 1 {
        for x in 0..n - 1 {
            let mut corner = [0f32; 8];
            let mut inside = 0u8;
            for bits in 0..8u8 {
                let [dx, dy, dz] = offset_of(bits);
                let layer = if dz == 0 { lo } else { hi };
                corner[bits as usize] = layer[(y + dy) * n + x + dx];
                inside |= ((corner[bits as usize] >= iso) as u8) << bits;
            }
            if inside == 0 || inside == 0xff {
                continue;
            }
            // The vertex on the edge from corner `from` to corner `to` (from a subset of to).
            let vertex = |from: u8, to: u8| -> u32 {
                let [dx, dy, dz] = offset_of(from);
                let index = if dz == 0 { index_lo } else { index_hi };
                index[((y + dy) * n + x + dx) * EDGE_KINDS + (from ^ to) as usize - 1]
            };
            for tet in &KUHN_TETRAHEDRA {
                let (mut ins, mut outs) = ([0u8; 4], [0u8; 4]);
                let (mut n_in, mut n_out) = (0, 0);
                for &c in tet {
                    if inside >> c & 1 == 1 {
                        ins[n_in] = c;
                        n_in += 1;
                    } else {
                        outs[n_out] = c;
                        n_out += 1;
                    }
                }
                if n_in == 0 || n_out == 0 {
                    continue;
                }
                let (ins, outs) = (&ins[..n_in], &outs[..n_out]);
                // Tetrahedron corners are ordered along the path, so min/max give the edge's direction.
                let edge = |a: u8, b: u8| vertex(a.min(b), a.max(b));
                let outward = {
                    let mean = |cs: &[u8]| {
                        let s = cs.iter().fold([0f32; 3], |acc, &c| {
                            let o = offset_of(c);
                            [acc[0] + o[0] as f32, acc[1] + o[1] as f32, acc[2] + o[2] as f32]
                        });
                        s.map(|v| v / cs.len() as f32)
                    };
                    let (mi, mo) = (mean(ins), mean(outs));
                    [mo[0] - mi[0], mo[1] - mi[1], mo[2] - mi[2]]
                };
                let mut emit = |tri: [u32; 3]| {
                    if tri.contains(&NO_VERTEX) || tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                        return;
                    }
                    let c = super::triangle_cross(positions, &tri);
                    let facing = c[0] * outward[0] + c[1] * outward[1] + c[2] * outward[2];
                    triangles.push(if facing < 0.0 { [tri[0], tri[2], tri[1]] } else { tri });
                };
                match (ins.len(), outs.len()) {
                    (1, 3) => emit([edge(ins[0], outs[0]), edge(ins[0], outs[1]), edge(ins[0], outs[2])]),
                    (3, 1) => emit([edge(outs[0], ins[0]), edge(outs[0], ins[1]), edge(outs[0], ins[2])]),
                    _ => {
                        // Two in (a, b), two out (c, d): the cut is the quad ac, ad, bd, bc.
                        let (ac, ad, bd, bc) = (
                            edge(ins[0], outs[0]),
                            edge(ins[0], outs[1]),
                            edge(ins[1], outs[1]),
                            edge(ins[1], outs[0]),
                        );
                        emit([ac, ad, bd]);
                        emit([ac, bd, bc]);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::clean::{decimate, remove_small_components, MeshStats};
    use std::f64::consts::PI;

    /// Inscribed flat triangles on a sphere of radius R at spacing h lose
    /// area and volume of order (h / R)^2; at 48 samples over the cube and
    /// R = 0.3 that is about 0.3%, so 1.5% leaves room; vertices placed at
    /// edge midpoints instead of by interpolation move the surface by up to
    /// h / 2 (~7% of the volume) and fail it.
    const SURFACE_REL_TOL: f64 = 0.015;
    const RES: usize = 48;

    fn sphere(p: [f32; 3], centre: [f32; 3], radius: f32) -> f32 {
        radius - ((p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2) + (p[2] - centre[2]).powi(2)).sqrt()
    }

    fn grid(resolution: usize, threads: usize) -> GridOptions {
        GridOptions { resolution, threads, ..Default::default() }
    }

    fn assert_close(what: &str, got: f64, truth: f64, rel: f64) {
        assert!((got - truth).abs() <= rel * truth.abs(), "{what}: {got} vs truth {truth} (tolerance {rel})");
    }

    fn assert_closed_manifold(stats: &MeshStats, euler: i64) {
        assert_eq!(stats.boundary_edges, 0, "{stats:?}");
        assert_eq!(stats.non_manifold_edges, 0, "{stats:?}");
        assert_eq!(stats.components, 1, "{stats:?}");
        // Closed: E = 3F/2; V - E + F is 2 for a sphere, 0 for a torus.
        let euler_got = stats.vertices as i64 - (3 * stats.triangles / 2) as i64 + stats.triangles as i64;
        assert_eq!(euler_got, euler, "{stats:?}");
    }

    #[test]
    fn sphere_is_closed_with_the_true_area_and_volume() {
        let r = 0.3f32;
        let mesh = extract_isosurface(&|p| sphere(p, [0.5, 0.5, 0.5], r), &grid(RES, 2)).unwrap();
        let stats = MeshStats::of(&mesh);
        assert_closed_manifold(&stats, 2);
        let r = r as f64;
        assert_close("area", stats.area, 4.0 * PI * r * r, SURFACE_REL_TOL);
        // Positive volume: triangles face out of the solid.
        assert_close("volume", stats.volume, 4.0 / 3.0 * PI * r * r * r, SURFACE_REL_TOL);
        for p in &mesh.positions {
            let d = sphere(*p, [0.5; 3], 0.3).abs();
            assert!(d < 0.5 / (RES - 1) as f32, "vertex {p:?} is {d} off the sphere");
        }
    }

    #[test]
    fn noisy_torus_is_closed_with_genus_one_and_its_volume() {
        let (major, minor) = (0.25f32, 0.1f32);
        // A deterministic ripple of 2% of the tube radius: the level set is
        // still a torus, and the surface must stay closed and orientable.
        let density = |p: [f32; 3]| {
            let (x, y, z) = (p[0] - 0.5, p[1] - 0.5, p[2] - 0.5);
            let ring = (x * x + y * y).sqrt() - major;
            let ripple = 0.002 * ((p[0] * 97.0).sin() * (p[1] * 89.0).cos() * (p[2] * 83.0).sin());
            minor - (ring * ring + z * z).sqrt() + ripple
        };
        let mesh = extract_isosurface(&density, &grid(64, 3)).unwrap();
        let stats = MeshStats::of(&mesh);
        assert_closed_manifold(&stats, 0);
        let (major, minor) = (major as f64, minor as f64);
        assert_close("area", stats.area, 4.0 * PI * PI * major * minor, 0.03);
        assert_close("volume", stats.volume, 2.0 * PI * PI * major * minor * minor, 0.03);
    }

    #[test]
    fn threads_and_slabs_do_not_change_the_mesh() {
        let density = |p: [f32; 3]| sphere(p, [0.45, 0.5, 0.55], 0.33);
        let one = extract_isosurface(&density, &grid(37, 1)).unwrap();
        let four = extract_isosurface(&density, &grid(37, 4)).unwrap();
        assert_eq!(one, four);
        assert!(one.triangles.len() > 1000);
    }

    #[test]
    fn floaters_are_removed_and_the_surface_stays() {
        let density = |p: [f32; 3]| {
            sphere(p, [0.4, 0.5, 0.5], 0.25).max(sphere(p, [0.85, 0.85, 0.85], 0.04)).max(sphere(
                p,
                [0.1, 0.9, 0.1],
                0.03,
            ))
        };
        let mut mesh = extract_isosurface(&density, &grid(RES, 2)).unwrap();
        assert_eq!(MeshStats::of(&mesh).components, 3);
        let removed = remove_small_components(&mut mesh, 0.05);
        assert_eq!(removed, 2);
        let stats = MeshStats::of(&mesh);
        assert_closed_manifold(&stats, 2);
        assert_close("volume", stats.volume, 4.0 / 3.0 * PI * 0.25f64.powi(3), 0.02);
    }

    #[test]
    fn decimation_meets_the_budget_and_keeps_the_shape() {
        let mut mesh = extract_isosurface(&|p| sphere(p, [0.5; 3], 0.3), &grid(RES, 2)).unwrap();
        mesh.compute_normals();
        let full = MeshStats::of(&mesh);
        let small = decimate(&mesh, 2000).unwrap();
        let stats = MeshStats::of(&small);
        assert!(
            stats.triangles <= 2000 && stats.triangles >= 1000,
            "{} faces from {}",
            stats.triangles,
            full.triangles
        );
        assert_eq!(small.normals.len(), small.positions.len());
        assert_close("area", stats.area, full.area, 0.05);
        for p in &small.positions {
            assert!(sphere(*p, [0.5; 3], 0.3).abs() < 0.02, "vertex {p:?} left the sphere");
        }
        assert!(decimate(&mesh, 2).is_err());
    }

    #[test]
    fn bad_grids_are_refused() {
        assert!(extract_isosurface(&|_| 0.0, &GridOptions { resolution: 1, ..Default::default() }).is_err());
        assert!(
            extract_isosurface(&|_| 0.0, &GridOptions { min: [1.0; 3], max: [0.0; 3], ..Default::default() }).is_err()
        );
        // No crossing: an empty mesh, not an error.
        assert_eq!(extract_isosurface(&|_| -1.0, &grid(8, 1)).unwrap().num_triangles(), 0);
    }
}
