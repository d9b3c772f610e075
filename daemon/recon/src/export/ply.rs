//! Binary little-endian PLY: every vertex with position (float x y z, mm, camera frame x right
//! / y down / z forward), normal (float nx ny nz) and colour (uchar red green blue); for a mesh
//! also the faces (`list uchar int vertex_indices`, counter-clockwise seen from the camera).
//! MeshLab, CloudCompare and Blender read it as is.

use crate::Mesh;
use std::io::{self, Write};

/// What to write from a [`Mesh`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyContent {
    /// Vertices only: a point cloud with normals and colours.
    Points,
    /// Vertices and triangles.
    Mesh,
}

/// Writes `mesh` as binary little-endian PLY.
pub fn write_ply(mesh: &Mesh, content: PlyContent, out: impl Write) -> io::Result<()> {
    let mut out = io::BufWriter::with_capacity(1 << 16, out);
    let faces = match content {
        PlyContent::Points => 0,
        PlyContent::Mesh => mesh.triangles.len(),
    };
    let mut header = String::new();
    header.push_str("ply\nformat binary_little_endian 1.0\n");
    header.push_str(
        "comment rigd reconstruction: millimetres, camera frame x right, y down, z forward\n",
    );
    header.push_str(&format!("element vertex {}\n", mesh.positions_mm.len()));
    for p in ["x", "y", "z", "nx", "ny", "nz"] {
        header.push_str(&format!("property float {p}\n"));
    }
    for p in ["red", "green", "blue"] {
        header.push_str(&format!("property uchar {p}\n"));
    }
    if content == PlyContent::Mesh {
        header.push_str(&format!("element face {faces}\n"));
        header.push_str("property list uchar int vertex_indices\n");
    }
    header.push_str("end_header\n");
    out.write_all(header.as_bytes())?;

    let mut record = [0u8; 27];
    for ((p, n), c) in mesh
        .positions_mm
        .iter()
        .zip(&mesh.normals)
        .zip(&mesh.colors)
    {
        for (k, v) in p.iter().chain(n).enumerate() {
            record[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        record[24..27].copy_from_slice(c);
        out.write_all(&record)?;
    }
    if content == PlyContent::Mesh {
        let mut face = [0u8; 13];
        face[0] = 3;
        for t in &mesh.triangles {
            for (k, v) in t.iter().enumerate() {
                // Vertex indices are below u32::MAX / 2 in practice (a camera image has far
                // fewer pixels); PLY's `int` is signed 32-bit.
                let signed = i32::try_from(*v).map_err(|_| {
                    io::Error::new(io::ErrorKind::InvalidInput, "vertex index exceeds PLY int")
                })?;
                face[1 + 4 * k..5 + 4 * k].copy_from_slice(&signed.to_le_bytes());
            }
            out.write_all(&face)?;
        }
    }
    out.flush()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::export::tests_support::sample_mesh;

    /// A parsed PLY file: the header's elements and the decoded body.
    #[derive(Debug)]
    pub(crate) struct ParsedPly {
        pub vertex_properties: Vec<(String, String)>,
        pub vertices: Vec<([f32; 6], [u8; 3])>,
        pub faces: Option<Vec<Vec<i32>>>,
    }

    /// A minimal reader for the PLY files this module writes (binary little endian; float and
    /// uchar vertex properties in any order; `list uchar int` faces). Fails on anything else.
    pub(crate) fn parse_ply(bytes: &[u8]) -> Result<ParsedPly, String> {
        let end = b"end_header\n";
        let header_len = bytes
            .windows(end.len())
            .position(|w| w == end)
            .ok_or("no end_header")?
            + end.len();
        let header = std::str::from_utf8(&bytes[..header_len]).map_err(|e| e.to_string())?;
        let mut lines = header.lines();
        if lines.next() != Some("ply") {
            return Err("missing magic".into());
        }
        let mut vertex_count = 0usize;
        let mut face_count = None;
        let mut props = Vec::new();
        let mut current = "";
        for line in lines {
            let words: Vec<&str> = line.split_whitespace().collect();
            match words.as_slice() {
                ["format", "binary_little_endian", "1.0"] => {}
                ["format", ..] => return Err(format!("unsupported {line}")),
                ["comment", ..] | ["end_header"] => {}
                ["element", "vertex", n] => {
                    vertex_count = n.parse().map_err(|_| "bad count")?;
                    current = "vertex";
                }
                ["element", "face", n] => {
                    face_count = Some(n.parse::<usize>().map_err(|_| "bad count")?);
                    current = "face";
                }
                ["property", "list", "uchar", "int", "vertex_indices"] if current == "face" => {}
                ["property", ty, name] if current == "vertex" => {
                    props.push((ty.to_string(), name.to_string()))
                }
                _ => return Err(format!("unexpected header line {line:?}")),
            }
        }
        let mut body = &bytes[header_len..];
        let mut take = |n: usize| -> Result<&[u8], String> {
            if body.len() < n {
                return Err("truncated body".into());
            }
            let (head, rest) = body.split_at(n);
            body = rest;
            Ok(head)
        };
        let mut vertices = Vec::with_capacity(vertex_count);
        for _ in 0..vertex_count {
            let mut floats = [0f32; 6];
            let mut colour = [0u8; 3];
            for (ty, name) in &props {
                let slot = ["x", "y", "z", "nx", "ny", "nz"]
                    .iter()
                    .position(|n| n == name);
                let cslot = ["red", "green", "blue"].iter().position(|n| n == name);
                match (ty.as_str(), slot, cslot) {
                    ("float", Some(k), _) => {
                        let b = take(4)?;
                        floats[k] = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                    }
                    ("uchar", _, Some(k)) => colour[k] = take(1)?[0],
                    _ => return Err(format!("unsupported property {ty} {name}")),
                }
            }
            vertices.push((floats, colour));
        }
        let faces = match face_count {
            None => None,
            Some(m) => {
                let mut faces = Vec::with_capacity(m);
                for _ in 0..m {
                    let k = take(1)?[0] as usize;
                    let mut f = Vec::with_capacity(k);
                    for _ in 0..k {
                        let b = take(4)?;
                        f.push(i32::from_le_bytes([b[0], b[1], b[2], b[3]]));
                    }
                    faces.push(f);
                }
                Some(faces)
            }
        };
        if !body.is_empty() {
            return Err(format!("{} trailing bytes", body.len()));
        }
        Ok(ParsedPly {
            vertex_properties: props,
            vertices,
            faces,
        })
    }

    #[test]
    fn mesh_ply_parses_back_exactly() {
        let mesh = sample_mesh();
        let mut bytes = Vec::new();
        write_ply(&mesh, PlyContent::Mesh, &mut bytes).unwrap();
        let ply = parse_ply(&bytes).unwrap();
        let names: Vec<&str> = ply
            .vertex_properties
            .iter()
            .map(|(_, n)| n.as_str())
            .collect();
        assert_eq!(
            names,
            ["x", "y", "z", "nx", "ny", "nz", "red", "green", "blue"]
        );
        assert_eq!(ply.vertices.len(), mesh.positions_mm.len());
        for (k, (floats, colour)) in ply.vertices.iter().enumerate() {
            assert_eq!(floats[..3], mesh.positions_mm[k]);
            assert_eq!(floats[3..], mesh.normals[k]);
            assert_eq!(*colour, mesh.colors[k]);
        }
        let faces = ply.faces.unwrap();
        assert_eq!(faces.len(), mesh.triangles.len());
        for (f, t) in faces.iter().zip(&mesh.triangles) {
            assert_eq!(f, &t.map(|v| v as i32).to_vec());
        }
    }

    #[test]
    fn points_ply_has_no_faces() {
        let mesh = sample_mesh();
        let mut bytes = Vec::new();
        write_ply(&mesh, PlyContent::Points, &mut bytes).unwrap();
        let ply = parse_ply(&bytes).unwrap();
        assert!(ply.faces.is_none());
        assert_eq!(ply.vertices.len(), mesh.positions_mm.len());
        // A truncated file is detected by the reader (so the test reader itself can fail).
        assert!(parse_ply(&bytes[..bytes.len() - 1]).is_err());
    }
}
