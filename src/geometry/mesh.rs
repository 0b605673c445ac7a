//! The indexed triangle mesh every surface in the crate is: the iso-surfaces
//! `mesh` extracts, and what `io` writes as PLY, OBJ and GLB. It lives here,
//! below both, so the exporters and the extractor need not name each other.

/// An indexed triangle mesh. `normals` and `colours` are per vertex and
/// either empty or as long as `positions`; triangles wind counter-clockwise
/// seen from outside (the normal points out of the solid).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub colours: Vec<[u8; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    pub fn num_vertices(&self) -> usize {
        self.positions.len()
    }

    pub fn num_triangles(&self) -> usize {
        self.triangles.len()
    }

    /// Axis-aligned bounds `(min, max)`; `None` for a mesh without vertices.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.positions.first()?;
        Some(self.positions.iter().fold((first, first), |(lo, hi), p| {
            ([0, 1, 2].map(|k| lo[k].min(p[k])), [0, 1, 2].map(|k| hi[k].max(p[k])))
        }))
    }

    /// Area-weighted vertex normals from the triangles (unit length; zero
    /// for a vertex no triangle with area touches).
    pub fn compute_normals(&mut self) {
        let mut normals = vec![[0f32; 3]; self.positions.len()];
        for tri in &self.triangles {
            let n = triangle_cross(&self.positions, tri);
            for &v in tri {
                for k in 0..3 {
                    normals[v as usize][k] += n[k];
                }
            }
        }
        for n in &mut normals {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 {
                *n = n.map(|c| c / len);
            }
        }
        self.normals = normals;
    }

    /// Moves every vertex by `f` (normals are left alone, so `f` should be a
    /// translation and uniform scale, e.g. unit cube -> world).
    pub fn map_positions(&mut self, f: impl Fn([f32; 3]) -> [f32; 3]) {
        for p in &mut self.positions {
            *p = f(*p);
        }
    }

    /// Keeps only the vertices some triangle uses, renumbering them in order.
    pub fn drop_unused_vertices(&mut self) {
        let mut remap = vec![u32::MAX; self.positions.len()];
        let mut next = 0u32;
        for tri in &mut self.triangles {
            for v in tri.iter_mut() {
                if remap[*v as usize] == u32::MAX {
                    remap[*v as usize] = next;
                    next += 1;
                }
                *v = remap[*v as usize];
            }
        }
        let keep = |items: &mut Vec<[f32; 3]>| {
            if items.len() == remap.len() {
                let mut out = vec![[0f32; 3]; next as usize];
                for (i, r) in remap.iter().enumerate() {
                    if *r != u32::MAX {
                        out[*r as usize] = items[i];
                    }
                }
                *items = out;
            }
        };
        keep(&mut self.positions);
        keep(&mut self.normals);
        if self.colours.len() == remap.len() {
            let mut out = vec![[0u8; 3]; next as usize];
            for (i, r) in remap.iter().enumerate() {
                if *r != u32::MAX {
                    out[*r as usize] = self.colours[i];
                }
            }
            self.colours = out;
        }
    }
}

/// `(b - a) x (c - a)` of a triangle: twice its area along its normal.
pub(crate) fn triangle_cross(positions: &[[f32; 3]], tri: &[u32; 3]) -> [f32; 3] {
    let [a, b, c] = tri.map(|v| positions[v as usize]);
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]]
}
