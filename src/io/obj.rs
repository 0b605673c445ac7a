//! Wavefront OBJ of an indexed mesh, as text: `v x y z r g b` (colours in
//! [0, 1], the extension MeshLab, Blender 3.x+, CloudCompare and trimesh
//! read), `vn` normals where the mesh has them, and 1-based `f` faces
//! (`f a//a b//b c//c` with normals).

use std::fmt::Write as _;

use crate::geometry::Mesh;

pub fn write_obj(mesh: &Mesh) -> String {
    let n = mesh.positions.len();
    let (with_normals, with_colours) = (mesh.normals.len() == n, mesh.colours.len() == n);
    let mut out = String::with_capacity(n * 60 + mesh.triangles.len() * 30);
    out.push_str("# written by Instant3D\n");
    for i in 0..n {
        let [x, y, z] = mesh.positions[i];
        let _ = write!(out, "v {x} {y} {z}");
        if with_colours {
            let [r, g, b] = mesh.colours[i].map(|c| c as f32 / 255.0);
            let _ = write!(out, " {r:.4} {g:.4} {b:.4}");
        }
        out.push('\n');
    }
    if with_normals {
        for [x, y, z] in &mesh.normals {
            let _ = writeln!(out, "vn {x:.5} {y:.5} {z:.5}");
        }
    }
    for tri in &mesh.triangles {
        let [a, b, c] = tri.map(|v| v + 1);
        let _ =
            if with_normals { writeln!(out, "f {a}//{a} {b}//{b} {c}//{c}") } else { writeln!(out, "f {a} {b} {c}") };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vertices_carry_colours_and_faces_are_one_based() {
        let mesh = Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.5, 0.0]],
            normals: vec![],
            colours: vec![[255, 0, 0], [0, 255, 0], [0, 0, 51]],
            triangles: vec![[0, 1, 2]],
        };
        let text = write_obj(&mesh);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[1], "v 0 0 0 1.0000 0.0000 0.0000");
        assert_eq!(lines[3], "v 0 1.5 0 0.0000 0.0000 0.2000");
        assert_eq!(lines[4], "f 1 2 3");
        let mut with_normals = mesh.clone();
        with_normals.compute_normals();
        assert!(write_obj(&with_normals).contains("vn 0.00000 0.00000 1.00000\n"));
        assert!(write_obj(&with_normals).ends_with("f 1//1 2//2 3//3\n"));
    }
}
