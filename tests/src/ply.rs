//! A small reader for binary little-endian PLY point clouds (the real-data reference clouds):
//! the `vertex` element's scalar properties, as `f64` columns by name.
//!
//! Supports `format binary_little_endian 1.0` with scalar properties of the standard types
//! (`char uchar short ushort int uint float double` and their `int8`… aliases). A `vertex`
//! element must come first; list properties and other formats are refused with an error.

use std::fmt;

/// Why a PLY file could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyError(pub String);

impl fmt::Display for PlyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PLY: {}", self.0)
    }
}

impl std::error::Error for PlyError {}

/// The scalar type of one property.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Reads a little-endian value; `bytes` has exactly [`ScalarType::size`] bytes.
    fn read(self, bytes: &[u8]) -> f64 {
        let mut b = [0u8; 8];
        b[..bytes.len()].copy_from_slice(bytes);
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Self::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Self::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F64 => f64::from_le_bytes(b),
        }
    }
}

/// The vertices of a PLY file: one `f64` column per scalar property.
#[derive(Debug, Clone, PartialEq)]
pub struct Vertices {
    /// Property names in file order.
    pub names: Vec<String>,
    /// `columns[i][v]` is property `names[i]` of vertex `v`.
    pub columns: Vec<Vec<f64>>,
}

impl Vertices {
    /// Number of vertices.
    pub fn len(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// True when there are no vertices.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The column of a property, by name.
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| self.columns[i].as_slice())
    }
}

/// Parses the vertex element of a binary little-endian PLY file.
pub fn read_vertices(bytes: &[u8]) -> Result<Vertices, PlyError> {
    const END: &[u8] = b"end_header\n";
    let header_end = bytes
        .windows(END.len())
        .position(|w| w == END)
        .ok_or_else(|| PlyError("no end_header line".into()))?
        + END.len();
    let header = std::str::from_utf8(&bytes[..header_end])
        .map_err(|_| PlyError("header is not UTF-8".into()))?;
    let mut lines = header.lines();
    if lines.next() != Some("ply") {
        return Err(PlyError("missing the `ply` magic line".into()));
    }
    let mut count: Option<usize> = None;
    let mut props: Vec<(String, ScalarType)> = Vec::new();
    let mut in_vertex = false;
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "binary_little_endian", "1.0"] => {}
            ["format", other, ..] => {
                return Err(PlyError(format!("unsupported format {other}")));
            }
            ["element", "vertex", n] => {
                if count.is_some() {
                    return Err(PlyError("two vertex elements".into()));
                }
                count = Some(
                    n.parse()
                        .map_err(|_| PlyError(format!("bad vertex count {n}")))?,
                );
                in_vertex = true;
            }
            ["element", name, ..] => {
                if count.is_none() {
                    return Err(PlyError(format!("element {name} before vertex")));
                }
                in_vertex = false;
            }
            ["property", "list", ..] if in_vertex => {
                return Err(PlyError(
                    "list properties in vertex are not supported".into(),
                ));
            }
            ["property", ty, name] if in_vertex => {
                let ty = ScalarType::parse(ty)
                    .ok_or_else(|| PlyError(format!("unknown property type {ty}")))?;
                props.push(((*name).to_owned(), ty));
            }
            _ => {}
        }
    }
    let count = count.ok_or_else(|| PlyError("no vertex element".into()))?;
    let stride: usize = props.iter().map(|(_, t)| t.size()).sum();
    let body = &bytes[header_end..];
    let needed = count
        .checked_mul(stride)
        .ok_or_else(|| PlyError("vertex count overflows".into()))?;
    if body.len() < needed {
        return Err(PlyError(format!(
            "{count} vertices of {stride} bytes need {needed} bytes, file has {}",
            body.len()
        )));
    }
    let mut columns: Vec<Vec<f64>> = props.iter().map(|_| Vec::with_capacity(count)).collect();
    for vertex in body[..needed].chunks_exact(stride.max(1)) {
        let mut offset = 0;
        for ((_, ty), column) in props.iter().zip(columns.iter_mut()) {
            column.push(ty.read(&vertex[offset..offset + ty.size()]));
            offset += ty.size();
        }
    }
    Ok(Vertices {
        names: props.into_iter().map(|(n, _)| n).collect(),
        columns,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(header: &str, body: &[u8]) -> Vec<u8> {
        let mut b = header.as_bytes().to_vec();
        b.extend_from_slice(body);
        b
    }

    #[test]
    fn reads_float_ushort_uchar_vertices() {
        let header = "ply\nformat binary_little_endian 1.0\ncomment x\nelement vertex 2\n\
                      property float x\nproperty ushort u\nproperty uchar gray\nend_header\n";
        let mut body = Vec::new();
        for (x, u, g) in [(1.5f32, 7u16, 200u8), (-2.25, 65535, 0)] {
            body.extend_from_slice(&x.to_le_bytes());
            body.extend_from_slice(&u.to_le_bytes());
            body.push(g);
        }
        let v = read_vertices(&file(header, &body)).unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v.column("x").unwrap(), [1.5, -2.25]);
        assert_eq!(v.column("u").unwrap(), [7.0, 65535.0]);
        assert_eq!(v.column("gray").unwrap(), [200.0, 0.0]);
        assert!(v.column("y").is_none());
    }

    #[test]
    fn refuses_truncated_ascii_and_headerless_files() {
        let header = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nend_header\n";
        assert!(read_vertices(&file(header, &[0; 8])).is_err());
        let ascii = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n";
        assert!(read_vertices(&file(ascii, b"1.0\n")).is_err());
        assert!(read_vertices(b"ply\nformat binary_little_endian 1.0\n").is_err());
        assert!(read_vertices(b"").is_err());
    }
}
