//! Wavefront OBJ + MTL: `v` positions (mm, camera frame x right / y down / z forward), `vt`
//! texture coordinates (camera pixel centres normalised to `[0, 1]`, v flipped to OBJ's
//! bottom-left origin), `vn` normals, `f a/a/a b/b/b c/c/c` triangles (counter-clockwise seen
//! from the camera), and a material whose `map_Kd` is the texture PNG.

use crate::Mesh;
use crate::export::{push_fixed, push_u64};
use std::io::{self, Write};

/// Writes `mesh` as OBJ text referring to material library `mtl_file_name` (material
/// `texture`).
pub fn write_obj(mesh: &Mesh, mtl_file_name: &str, out: impl Write) -> io::Result<()> {
    let mut out = io::BufWriter::with_capacity(1 << 16, out);
    writeln!(
        out,
        "# rigd reconstruction: millimetres, camera frame x right, y down, z forward"
    )?;
    writeln!(
        out,
        "# {} vertices, {} triangles",
        mesh.positions_mm.len(),
        mesh.triangles.len()
    )?;
    writeln!(out, "mtllib {mtl_file_name}")?;
    let mut line = Vec::with_capacity(64);
    for p in &mesh.positions_mm {
        line.clear();
        line.extend_from_slice(b"v");
        for &c in p {
            line.push(b' ');
            push_fixed(&mut line, c, 3);
        }
        line.push(b'\n');
        out.write_all(&line)?;
    }
    for t in &mesh.texcoords {
        line.clear();
        line.extend_from_slice(b"vt ");
        push_fixed(&mut line, t[0], 6);
        line.push(b' ');
        push_fixed(&mut line, 1.0 - t[1], 6);
        line.push(b'\n');
        out.write_all(&line)?;
    }
    for n in &mesh.normals {
        line.clear();
        line.extend_from_slice(b"vn");
        for &c in n {
            line.push(b' ');
            push_fixed(&mut line, c, 4);
        }
        line.push(b'\n');
        out.write_all(&line)?;
    }
    writeln!(out, "usemtl texture")?;
    for t in &mesh.triangles {
        line.clear();
        line.push(b'f');
        for v in t.map(|v| u64::from(v) + 1) {
            line.push(b' ');
            for k in 0..3 {
                if k > 0 {
                    line.push(b'/');
                }
                push_u64(&mut line, v);
            }
        }
        line.push(b'\n');
        out.write_all(&line)?;
    }
    out.flush()
}

/// Writes the MTL file: one material `texture`, unlit-looking (diffuse white, no specular),
/// with `map_Kd` the texture PNG.
pub fn write_mtl(texture_file_name: &str, mut out: impl Write) -> io::Result<()> {
    writeln!(out, "# rigd reconstruction material")?;
    writeln!(out, "newmtl texture")?;
    writeln!(out, "Ka 1.000 1.000 1.000")?;
    writeln!(out, "Kd 1.000 1.000 1.000")?;
    writeln!(out, "Ks 0.000 0.000 0.000")?;
    writeln!(out, "d 1.0")?;
    writeln!(out, "illum 1")?;
    writeln!(out, "map_Kd {texture_file_name}")?;
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::tests_support::sample_mesh;

    #[test]
    fn obj_has_one_line_per_element_and_valid_faces() {
        let mesh = sample_mesh();
        let mut bytes = Vec::new();
        write_obj(&mesh, "mesh.mtl", &mut bytes).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        let count = |prefix: &str| text.lines().filter(|l| l.starts_with(prefix)).count();
        let n = mesh.positions_mm.len();
        assert_eq!(count("v "), n);
        assert_eq!(count("vt "), n);
        assert_eq!(count("vn "), n);
        assert_eq!(count("f "), mesh.triangles.len());
        assert_eq!(count("mtllib mesh.mtl"), 1);
        assert_eq!(count("usemtl texture"), 1);
        // Every face index refers to an existing vertex, and the values read back.
        for line in text.lines().filter(|l| l.starts_with("f ")) {
            for corner in line.split_whitespace().skip(1) {
                let idx: Vec<usize> = corner.split('/').map(|s| s.parse().unwrap()).collect();
                assert_eq!(idx.len(), 3);
                assert!(idx.iter().all(|&i| (1..=n).contains(&i)), "{line}");
            }
        }
        let first_v: Vec<f32> = text
            .lines()
            .find(|l| l.starts_with("v "))
            .unwrap()
            .split_whitespace()
            .skip(1)
            .map(|s| s.parse().unwrap())
            .collect();
        for k in 0..3 {
            assert!(
                (first_v[k] - mesh.positions_mm[0][k]).abs() <= 0.0005,
                "{first_v:?}"
            );
        }
        let first_vt: Vec<f32> = text
            .lines()
            .find(|l| l.starts_with("vt "))
            .unwrap()
            .split_whitespace()
            .skip(1)
            .map(|s| s.parse().unwrap())
            .collect();
        assert!((first_vt[1] - (1.0 - mesh.texcoords[0][1])).abs() < 1e-6);
    }

    #[test]
    fn mtl_names_the_texture() {
        let mut bytes = Vec::new();
        write_mtl("texture.png", &mut bytes).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        assert!(text.lines().any(|l| l == "newmtl texture"));
        assert!(text.lines().any(|l| l == "map_Kd texture.png"));
    }
}
