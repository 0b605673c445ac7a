//! Mesh clean-up and measurement: connected components (by shared
//! vertices) with the small ones removed, decimation to a face budget by
//! vertex clustering, and the figures tests compare with analytic truth
//! (area, enclosed volume, edges used by one or by more than two faces).
//!
//! Decimation clusters vertices on a uniform grid whose cell size is found
//! by bisection so the face count lands at or under the target. Each
//! cluster's vertex sits at the mean of its members, which keeps the
//! surface within one cell of the original; it can pinch thin parts
//! (quadric edge collapse would not), a fair trade for a few linear passes.

use std::collections::{HashMap, HashSet};

use super::{triangle_cross, Mesh};
use crate::error::{Error, Result};

/// What tests and reports say about a mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeshStats {
    pub vertices: usize,
    pub triangles: usize,
    pub area: f64,
    /// Signed volume enclosed (divergence theorem); positive for outward normals.
    pub volume: f64,
    /// Edges used by exactly one triangle: zero for a closed surface.
    pub boundary_edges: usize,
    /// Edges used by more than two triangles.
    pub non_manifold_edges: usize,
    pub components: usize,
}

impl MeshStats {
    pub fn of(mesh: &Mesh) -> Self {
        let (mut area, mut volume) = (0f64, 0f64);
        let mut edges: HashMap<(u32, u32), u32> = HashMap::with_capacity(mesh.triangles.len() * 3 / 2);
        for tri in &mesh.triangles {
            let c = triangle_cross(&mesh.positions, tri);
            area += 0.5 * ((c[0] as f64).powi(2) + (c[1] as f64).powi(2) + (c[2] as f64).powi(2)).sqrt();
            let [a, b, d] = tri.map(|v| mesh.positions[v as usize].map(|x| x as f64));
            volume += (a[0] * (b[1] * d[2] - b[2] * d[1]) - a[1] * (b[0] * d[2] - b[2] * d[0])
                + a[2] * (b[0] * d[1] - b[1] * d[0]))
                / 6.0;
            for k in 0..3 {
                let (u, v) = (tri[k], tri[(k + 1) % 3]);
                *edges.entry((u.min(v), u.max(v))).or_insert(0) += 1;
            }
        }
        let boundary_edges = edges.values().filter(|c| **c == 1).count();
        let non_manifold_edges = edges.values().filter(|c| **c > 2).count();
        let components = component_labels(mesh).1.len();
        Self {
            vertices: mesh.positions.len(),
            triangles: mesh.triangles.len(),
            area,
            volume,
            boundary_edges,
            non_manifold_edges,
            components,
        }
    }
}

fn find(parent: &mut [u32], mut v: u32) -> u32 {
    while parent[v as usize] != v {
        parent[v as usize] = parent[parent[v as usize] as usize];
        v = parent[v as usize];
    }
    v
}

/// Component label of every triangle, and the triangle count of each label.
fn component_labels(mesh: &Mesh) -> (Vec<u32>, Vec<usize>) {
    let mut parent: Vec<u32> = (0..mesh.positions.len() as u32).collect();
    for tri in &mesh.triangles {
        let r0 = find(&mut parent, tri[0]);
        for &v in &tri[1..] {
            let r = find(&mut parent, v);
            if r != r0 {
                parent[r as usize] = r0;
            }
        }
    }
    let mut label_of_root: HashMap<u32, u32> = HashMap::new();
    let mut sizes = Vec::new();
    let labels = mesh
        .triangles
        .iter()
        .map(|tri| {
            let root = find(&mut parent, tri[0]);
            let label = *label_of_root.entry(root).or_insert_with(|| {
                sizes.push(0);
                (sizes.len() - 1) as u32
            });
            sizes[label as usize] += 1;
            label
        })
        .collect();
    (labels, sizes)
}

/// Removes connected components with fewer triangles than
/// `min_fraction` of the largest one's (floaters, specks of noise) and
/// drops the vertices nothing uses any more. Returns how many components
/// were removed.
pub fn remove_small_components(mesh: &mut Mesh, min_fraction: f64) -> usize {
    let (labels, sizes) = component_labels(mesh);
    let Some(&largest) = sizes.iter().max() else { return 0 };
    let keep: Vec<bool> = sizes.iter().map(|&s| s as f64 >= min_fraction * largest as f64).collect();
    let mut i = 0;
    mesh.triangles.retain(|_| {
        i += 1;
        keep[labels[i - 1] as usize]
    });
    mesh.drop_unused_vertices();
    keep.iter().filter(|k| !**k).count()
}

/// Bisection steps on the cell size; each halves the bracket, so 16 pin it
/// to 1.5e-5 of the box: a 1% change of a cell at 1000 cells across.
const DECIMATE_BISECTIONS: usize = 16;

/// Clusters vertices on a grid so the mesh has at most `target_faces`
/// triangles (as close under it as the bisection finds). Normals and
/// colours are averaged per cluster. A mesh already under the target is
/// left as it is.
pub fn decimate(mesh: &Mesh, target_faces: usize) -> Result<Mesh> {
    if target_faces < 4 {
        return Err(Error::InvalidInput {
            detail: format!("a decimation target of {target_faces} faces is too small; ask for at least 4"),
        });
    }
    if mesh.triangles.len() <= target_faces {
        return Ok(mesh.clone());
    }
    let Some((lo, hi)) = mesh.bounds() else { return Ok(mesh.clone()) };
    let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0f32, f32::max).max(f32::MIN_POSITIVE) as f64;
    let (mut fine, mut coarse) = (0.0f64, extent);
    let mut best = cluster(mesh, lo, coarse);
    for _ in 0..DECIMATE_BISECTIONS {
        let mid = 0.5 * (fine + coarse);
        let candidate = cluster(mesh, lo, mid);
        if candidate.triangles.len() <= target_faces {
            coarse = mid;
            best = candidate;
        } else {
            fine = mid;
        }
    }
    Ok(best)
}

fn cluster(mesh: &Mesh, origin: [f32; 3], cell: f64) -> Mesh {
    let mut cluster_of: HashMap<[i32; 3], u32> = HashMap::new();
    let mut members: Vec<u32> = Vec::new();
    let mut sums: Vec<[f64; 3]> = Vec::new();
    let vertex_cluster: Vec<u32> = mesh
        .positions
        .iter()
        .map(|p| {
            let key = [0, 1, 2].map(|k| ((p[k] - origin[k]) as f64 / cell).floor() as i32);
            let id = *cluster_of.entry(key).or_insert_with(|| {
                members.push(0);
                sums.push([0.0; 3]);
                (members.len() - 1) as u32
            });
            members[id as usize] += 1;
            for k in 0..3 {
                sums[id as usize][k] += p[k] as f64;
            }
            id
        })
        .collect();
    let mut out = Mesh {
        positions: sums.iter().zip(&members).map(|(s, &m)| s.map(|v| (v / m as f64) as f32)).collect(),
        ..Default::default()
    };
    let average = |values: &[[f32; 3]]| -> Vec<[f32; 3]> {
        let mut acc = vec![[0f32; 3]; members.len()];
        for (v, &c) in values.iter().zip(&vertex_cluster) {
            for k in 0..3 {
                acc[c as usize][k] += v[k];
            }
        }
        acc
    };
    if mesh.normals.len() == mesh.positions.len() {
        out.normals = average(&mesh.normals)
            .into_iter()
            .map(|n| {
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if len > 0.0 {
                    n.map(|c| c / len)
                } else {
                    n
                }
            })
            .collect();
    }
    if mesh.colours.len() == mesh.positions.len() {
        let as_f32: Vec<[f32; 3]> = mesh.colours.iter().map(|c| c.map(|v| v as f32)).collect();
        out.colours = average(&as_f32)
            .into_iter()
            .zip(&members)
            .map(|(s, &m)| s.map(|v| (v / m as f32).round().clamp(0.0, 255.0) as u8))
            .collect();
    }
    let mut seen: HashSet<[u32; 3]> = HashSet::new();
    for tri in &mesh.triangles {
        let t = tri.map(|v| vertex_cluster[v as usize]);
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            continue;
        }
        // The same three clusters in either winding are one face.
        let mut key = t;
        key.sort_unstable();
        if seen.insert(key) {
            out.triangles.push(t);
        }
    }
    out.drop_unused_vertices();
    out
}
