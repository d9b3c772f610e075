//! glTF 2.0 binary (GLB) for the browser and Blender: one mesh with `POSITION`, `NORMAL`,
//! `TEXCOORD_0` and `u32` indices, an unlit material (`KHR_materials_unlit`, the texture
//! already contains the lighting) whose base colour texture is the embedded PNG.
//!
//! Axis convention: the vertex data are camera-frame millimetres (x right, y down,
//! z forward), exactly as in the other exports. glTF viewers expect metres with y up and the
//! model facing +z, so the mesh's node carries a rotation of 180° about x (quaternion
//! `[1, 0, 0, 0]`: y → −y, z → −z) and a scale of 0.001. A viewer therefore shows the face
//! upright, facing the default camera, at true size; a tool that reads the raw accessors gets
//! millimetres in the camera frame.

use crate::Mesh;
use serde_json::json;
use std::borrow::Cow;
use std::io::{self, Write};

const GLB_MAGIC: u32 = 0x4654_6C67; // "glTF"
const GLB_VERSION: u32 = 2;
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const LINEAR: u32 = 9729;
const CLAMP_TO_EDGE: u32 = 33071;

fn padded(len: usize) -> usize {
    len.div_ceil(4) * 4
}

fn min_max(positions: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

/// Arrays of 4-byte values (`f32` or `u32` components) as little-endian bytes: on a
/// little-endian machine their memory is the file's bytes, borrowed as they are (no copy;
/// the daemon writes ~20 MB of them per capture on its trigger-to-stored path).
#[cfg(target_endian = "little")]
fn le_bytes<T: bytemuck::Pod>(values: &[T]) -> Cow<'_, [u8]> {
    Cow::Borrowed(bytemuck::cast_slice(values))
}

/// Arrays of 4-byte values (`f32` or `u32` components) as little-endian bytes.
#[cfg(not(target_endian = "little"))]
fn le_bytes<T: bytemuck::Pod>(values: &[T]) -> Cow<'_, [u8]> {
    let words: &[u32] = bytemuck::cast_slice(values);
    Cow::Owned(words.iter().flat_map(|w| w.to_le_bytes()).collect())
}

/// A GLB file as consecutive pieces of bytes, most of them borrowed from the mesh: write
/// them in order ([`write_glb`]), or hand them to a writer that can hash and write at the
/// same time.
#[derive(Debug, Clone)]
pub struct GlbPieces<'a> {
    pieces: Vec<Cow<'a, [u8]>>,
}

impl GlbPieces<'_> {
    /// The pieces, in file order.
    pub fn pieces(&self) -> Vec<&[u8]> {
        self.pieces.iter().map(|p| p.as_ref()).collect()
    }

    /// The file's length (bytes).
    pub fn len(&self) -> usize {
        self.pieces.iter().map(|p| p.len()).sum()
    }

    /// Never true: a GLB has a header.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Writes `mesh` as GLB with `texture_png` (PNG bytes, e.g. from
/// [`crate::export::texture_png`]) embedded as its base colour texture ([`glb_pieces`]).
pub fn write_glb(mesh: &Mesh, texture_png: &[u8], mut out: impl Write) -> io::Result<()> {
    for piece in glb_pieces(mesh, texture_png)?.pieces() {
        out.write_all(piece)?;
    }
    out.flush()
}

/// The GLB of `mesh` with `texture_png` (PNG bytes, e.g. from
/// [`crate::export::texture_png`]) embedded as its base colour texture, as pieces. A mesh
/// without triangles gives a valid file with an empty scene node.
pub fn glb_pieces<'a>(mesh: &'a Mesh, texture_png: &'a [u8]) -> io::Result<GlbPieces<'a>> {
    let n = mesh.positions_mm.len();
    let has_geometry = n > 0 && !mesh.triangles.is_empty();
    let positions_len = 12 * n;
    let normals_len = 12 * n;
    let texcoords_len = 8 * n;
    let indices_len = 12 * mesh.triangles.len();
    let image_offset = positions_len + normals_len + texcoords_len + indices_len;
    let bin_len = padded(image_offset + texture_png.len());

    let mut doc = json!({
        "asset": {
            "version": "2.0",
            "generator": concat!("rigd ", env!("CARGO_PKG_VERSION")),
            "copyright": "",
        },
        "extensionsUsed": ["KHR_materials_unlit"],
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{
            "name": "reconstruction",
            // 180° about x: camera frame (y down, z forward) to glTF (y up, facing +z).
            "rotation": [1.0, 0.0, 0.0, 0.0],
            // Vertex data are millimetres; glTF units are metres.
            "scale": [0.001, 0.001, 0.001],
        }],
        "buffers": [{"byteLength": bin_len}],
    });
    if has_geometry {
        let (lo, hi) = min_max(&mesh.positions_mm);
        let mut offset = 0usize;
        let mut view = |len: usize, target: Option<u32>| {
            let mut v = json!({"buffer": 0, "byteOffset": offset, "byteLength": len});
            if let Some(t) = target {
                v["target"] = json!(t);
            }
            offset += len;
            v
        };
        let views = vec![
            view(positions_len, Some(ARRAY_BUFFER)),
            view(normals_len, Some(ARRAY_BUFFER)),
            view(texcoords_len, Some(ARRAY_BUFFER)),
            view(indices_len, Some(ELEMENT_ARRAY_BUFFER)),
            view(texture_png.len(), None),
        ];
        doc["bufferViews"] = json!(views);
        doc["accessors"] = json!([
            {"bufferView": 0, "componentType": FLOAT, "count": n, "type": "VEC3",
             "min": lo, "max": hi},
            {"bufferView": 1, "componentType": FLOAT, "count": n, "type": "VEC3"},
            {"bufferView": 2, "componentType": FLOAT, "count": n, "type": "VEC2"},
            {"bufferView": 3, "componentType": UNSIGNED_INT,
             "count": 3 * mesh.triangles.len(), "type": "SCALAR"},
        ]);
        doc["images"] = json!([{"bufferView": 4, "mimeType": "image/png"}]);
        doc["samplers"] = json!([{"magFilter": LINEAR, "minFilter": LINEAR,
                                  "wrapS": CLAMP_TO_EDGE, "wrapT": CLAMP_TO_EDGE}]);
        doc["textures"] = json!([{"sampler": 0, "source": 0}]);
        doc["materials"] = json!([{
            "name": "texture",
            "pbrMetallicRoughness": {
                "baseColorTexture": {"index": 0},
                "metallicFactor": 0.0,
                "roughnessFactor": 1.0,
            },
            "doubleSided": true,
            "extensions": {"KHR_materials_unlit": {}},
        }]);
        doc["meshes"] = json!([{
            "name": "reconstruction",
            "primitives": [{
                "attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2},
                "indices": 3,
                "material": 0,
                "mode": 4,
            }],
        }]);
        doc["nodes"][0]["mesh"] = json!(0);
    }
    let json_bytes = serde_json::to_vec(&doc).map_err(io::Error::other)?;
    let json_len = padded(json_bytes.len());
    let total = 12 + 8 + json_len + 8 + bin_len;
    let total = u32::try_from(total)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "GLB larger than 4 GiB"))?;

    let mut head = Vec::with_capacity(28 + json_len);
    for word in [GLB_MAGIC, GLB_VERSION, total] {
        head.extend_from_slice(&word.to_le_bytes());
    }
    // Both lengths fit in u32: their sum does.
    head.extend_from_slice(&(json_len as u32).to_le_bytes());
    head.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    head.extend_from_slice(&json_bytes);
    head.extend_from_slice(&b"   "[..json_len - json_bytes.len()]);
    head.extend_from_slice(&(bin_len as u32).to_le_bytes());
    head.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    let mut pieces = vec![Cow::Owned(head)];
    if has_geometry {
        pieces.push(le_bytes(&mesh.positions_mm));
        pieces.push(le_bytes(&mesh.normals));
        pieces.push(le_bytes(&mesh.texcoords));
        pieces.push(le_bytes(&mesh.triangles));
    } else {
        // Keep the buffer length consistent with what was declared.
        pieces.push(Cow::Owned(vec![0u8; image_offset]));
    }
    pieces.push(Cow::Borrowed(texture_png));
    pieces.push(Cow::Borrowed(
        &[0u8; 3][..bin_len - image_offset - texture_png.len()],
    ));
    Ok(GlbPieces { pieces })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::tests_support::sample_mesh;

    fn u32_at(b: &[u8], at: usize) -> u32 {
        u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
    }

    /// Splits a GLB into (JSON value, BIN chunk), checking header and chunk lengths.
    fn parse_glb(b: &[u8]) -> (serde_json::Value, Vec<u8>) {
        assert_eq!(u32_at(b, 0), GLB_MAGIC);
        assert_eq!(u32_at(b, 4), 2);
        assert_eq!(u32_at(b, 8) as usize, b.len());
        let json_len = u32_at(b, 12) as usize;
        assert_eq!(json_len % 4, 0);
        assert_eq!(u32_at(b, 16), CHUNK_JSON);
        let json: serde_json::Value = serde_json::from_slice(&b[20..20 + json_len]).unwrap();
        let bin_at = 20 + json_len;
        let bin_len = u32_at(b, bin_at) as usize;
        assert_eq!(bin_len % 4, 0);
        assert_eq!(u32_at(b, bin_at + 4), CHUNK_BIN);
        assert_eq!(bin_at + 8 + bin_len, b.len());
        (json, b[bin_at + 8..].to_vec())
    }

    #[test]
    fn glb_structure_accessors_and_embedded_texture() {
        let mesh = sample_mesh();
        let png = crate::export::texture_png(&rig_fringe::GrayF32::new(7, 5)).unwrap();
        let mut bytes = Vec::new();
        write_glb(&mesh, &png, &mut bytes).unwrap();
        let (doc, bin) = parse_glb(&bytes);
        assert_eq!(doc["asset"]["version"], "2.0");
        assert_eq!(
            doc["buffers"][0]["byteLength"].as_u64().unwrap() as usize,
            bin.len()
        );
        let n = mesh.positions_mm.len() as u64;
        let acc = doc["accessors"].as_array().unwrap();
        assert_eq!(acc.len(), 4);
        assert_eq!(acc[0]["count"], n);
        assert_eq!(acc[1]["count"], n);
        assert_eq!(acc[2]["count"], n);
        assert_eq!(acc[3]["count"], 3 * mesh.triangles.len() as u64);
        // min/max of POSITION are the bounds of the vertex data (mm).
        let (lo, hi) = min_max(&mesh.positions_mm);
        for k in 0..3 {
            assert_eq!(acc[0]["min"][k].as_f64().unwrap() as f32, lo[k]);
            assert_eq!(acc[0]["max"][k].as_f64().unwrap() as f32, hi[k]);
        }
        assert!(lo[2] > 500.0 && hi[2] < 800.0);
        // Buffer views tile the BIN chunk in order and lie inside it.
        let views = doc["bufferViews"].as_array().unwrap();
        let mut expected_offset = 0u64;
        for v in views {
            assert_eq!(v["byteOffset"].as_u64().unwrap(), expected_offset);
            expected_offset += v["byteLength"].as_u64().unwrap();
        }
        assert!(expected_offset as usize <= bin.len());
        // The index data read back as the mesh's triangles.
        let idx_off = views[3]["byteOffset"].as_u64().unwrap() as usize;
        for (k, v) in mesh.triangles.iter().flatten().enumerate() {
            assert_eq!(u32_at(&bin, idx_off + 4 * k), *v);
        }
        // Positions, normals and texture coordinates read back as the mesh's.
        let f32_at = |at: usize| f32::from_bits(u32_at(&bin, at));
        for (view, values) in [
            (
                0,
                mesh.positions_mm
                    .iter()
                    .flatten()
                    .copied()
                    .collect::<Vec<f32>>(),
            ),
            (1, mesh.normals.iter().flatten().copied().collect()),
            (2, mesh.texcoords.iter().flatten().copied().collect()),
        ] {
            let off = views[view]["byteOffset"].as_u64().unwrap() as usize;
            for (k, v) in values.iter().enumerate() {
                assert_eq!(f32_at(off + 4 * k), *v);
            }
        }
        // The embedded image is the PNG, byte for byte.
        let img = &views[doc["images"][0]["bufferView"].as_u64().unwrap() as usize];
        let img_off = img["byteOffset"].as_u64().unwrap() as usize;
        assert_eq!(&bin[img_off..img_off + png.len()], &png[..]);
        assert_eq!(doc["nodes"][0]["mesh"], 0);
        assert_eq!(doc["nodes"][0]["rotation"], json!([1.0, 0.0, 0.0, 0.0]));
    }

    #[test]
    fn the_pieces_are_the_file() {
        let mesh = sample_mesh();
        let png = crate::export::texture_png(&rig_fringe::GrayF32::new(7, 5)).unwrap();
        let mut bytes = Vec::new();
        write_glb(&mesh, &png, &mut bytes).unwrap();
        let pieces = glb_pieces(&mesh, &png).unwrap();
        assert_eq!(pieces.pieces().concat(), bytes);
        assert_eq!(pieces.len(), u32_at(&bytes, 8) as usize);
    }

    #[test]
    fn empty_mesh_gives_valid_glb_without_accessors() {
        let mut bytes = Vec::new();
        write_glb(&Mesh::default(), &[1, 2, 3, 4, 5], &mut bytes).unwrap();
        let (doc, bin) = parse_glb(&bytes);
        assert!(doc.get("accessors").is_none());
        assert!(doc["nodes"][0].get("mesh").is_none());
        assert_eq!(bin.len(), 8);
    }
}
