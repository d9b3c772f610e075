//! VRML 2.0 (VRML97), the report's format: one `Shape` with an `IndexedFaceSet` carrying
//! per-vertex colours and normals. Coordinates in mm, camera frame (x right, y down,
//! z forward); faces counter-clockwise seen from the camera (`ccw TRUE`).

use crate::Mesh;
use crate::export::{push_fixed, push_u64};
use std::io::{self, Write};

/// Writes `mesh` as a VRML 2.0 world.
pub fn write_vrml(mesh: &Mesh, out: impl Write) -> io::Result<()> {
    let mut out = io::BufWriter::with_capacity(1 << 16, out);
    writeln!(out, "#VRML V2.0 utf8")?;
    writeln!(
        out,
        "# rigd reconstruction: millimetres, camera frame x right, y down, z forward"
    )?;
    writeln!(out, "Shape {{")?;
    writeln!(out, "  appearance Appearance {{ material Material {{ }} }}")?;
    writeln!(out, "  geometry IndexedFaceSet {{")?;
    writeln!(out, "    solid FALSE")?;
    writeln!(out, "    ccw TRUE")?;
    writeln!(out, "    colorPerVertex TRUE")?;
    writeln!(out, "    normalPerVertex TRUE")?;
    let mut line = Vec::with_capacity(64);
    let mut list = |out: &mut io::BufWriter<_>,
                    open: &str,
                    rows: &mut dyn Iterator<Item = ([f32; 3], u32)>|
     -> io::Result<()> {
        writeln!(out, "{open}")?;
        for (row, decimals) in rows {
            line.clear();
            line.extend_from_slice(b"     ");
            for c in row {
                line.push(b' ');
                push_fixed(&mut line, c, decimals);
            }
            line.extend_from_slice(b",\n");
            out.write_all(&line)?;
        }
        writeln!(out, "    ] }}")
    };
    list(
        &mut out,
        "    coord Coordinate { point [",
        &mut mesh.positions_mm.iter().map(|p| (*p, 3)),
    )?;
    list(
        &mut out,
        "    color Color { color [",
        &mut mesh
            .colors
            .iter()
            .map(|c| (c.map(|v| f32::from(v) / 255.0), 3)),
    )?;
    list(
        &mut out,
        "    normal Normal { vector [",
        &mut mesh.normals.iter().map(|n| (*n, 4)),
    )?;
    writeln!(out, "    coordIndex [")?;
    for t in &mesh.triangles {
        line.clear();
        line.extend_from_slice(b"     ");
        for &v in t {
            line.push(b' ');
            push_u64(&mut line, u64::from(v));
            line.push(b',');
        }
        line.extend_from_slice(b" -1,\n");
        out.write_all(&line)?;
    }
    writeln!(out, "    ]")?;
    writeln!(out, "  }}")?;
    writeln!(out, "}}")?;
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::tests_support::sample_mesh;

    /// Extracts the numbers between `open` and the next `]`.
    fn numbers_after(text: &str, open: &str) -> Vec<f64> {
        let start = text.find(open).unwrap() + open.len();
        let end = start + text[start..].find(']').unwrap();
        text[start..end]
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().unwrap())
            .collect()
    }

    #[test]
    fn vrml_lists_match_the_mesh() {
        let mesh = sample_mesh();
        let mut bytes = Vec::new();
        write_vrml(&mesh, &mut bytes).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        assert!(text.starts_with("#VRML V2.0 utf8\n"));
        let n = mesh.positions_mm.len();
        let points = numbers_after(&text, "point [");
        assert_eq!(points.len(), 3 * n);
        assert!((points[2] - f64::from(mesh.positions_mm[0][2])).abs() < 5e-4);
        assert_eq!(numbers_after(&text, "color [").len(), 3 * n);
        assert_eq!(numbers_after(&text, "vector [").len(), 3 * n);
        let index = numbers_after(&text, "coordIndex [");
        assert_eq!(index.len(), 4 * mesh.triangles.len());
        for face in index.chunks(4) {
            assert_eq!(face[3], -1.0);
            assert!(face[..3].iter().all(|&i| i >= 0.0 && (i as usize) < n));
        }
        // Braces balance.
        assert_eq!(text.matches('{').count(), text.matches('}').count());
    }
}
