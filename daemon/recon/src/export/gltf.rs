//! glTF 2.0 binary (GLB) for the browser and Blender: one mesh with `POSITION`, `NORMAL`,
//! `TEXCOORD_0` and `u32` indices, an unlit material (`KHR_materials_unlit`, the texture
//! already contains the lighting) whose base colour texture is the embedded PNG.
//!
//! The vertex attributes are quantised (`KHR_mesh_quantization`, listed in
//! `extensionsRequired`): 16 bytes per vertex instead of 32, so a face's file is ~35 % smaller
//! and cheaper to hash and write on the daemon's trigger-to-stored path.
//! - `POSITION`: `u16` normalised per axis over the mesh's bounding box with **one** step for
//!   the three axes (the box's largest extent / 65535, so the dequantising scale is uniform
//!   and the normals need no correction); the largest error is half a step,
//!   extent / 131070 mm: 0.0046 mm on a 600 mm box ([`position_error_bound_mm`]).
//! - `NORMAL`: `i8` normalised (each component to 1/127; ≤ 0.4° off after renormalising).
//! - `TEXCOORD_0`: `u16` normalised (1/65535 of the texture: 0.02 px on 1280 px).
//!
//! Axis convention: dequantised, the vertex data are camera-frame millimetres (x right, y
//! down, z forward), exactly as in the other exports: the mesh hangs from a child node
//! (`"dequantise"`) whose translation (the box's corner, mm) and uniform scale (its largest
//! extent, mm) turn the normalised positions into millimetres. glTF viewers expect metres with
//! y up and the model facing +z, so the parent node (`"reconstruction"`) carries a rotation of
//! 180° about x (quaternion `[1, 0, 0, 0]`: y → −y, z → −z) and a scale of 0.001. A viewer
//! therefore shows the face upright, facing the default camera, at true size; a tool that
//! applies the child node's transform only gets millimetres in the camera frame.

use crate::Mesh;
use rayon::prelude::*;
use serde_json::json;
use std::borrow::Cow;
use std::io::{self, Write};

const GLB_MAGIC: u32 = 0x4654_6C67; // "glTF"
const GLB_VERSION: u32 = 2;
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"
const BYTE: u32 = 5120;
const UNSIGNED_SHORT: u32 = 5123;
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

/// Largest `u16` code.
const U16_TOP: f64 = 65535.0;

/// How positions are quantised: `position_mm = origin_mm + extent_mm · q / 65535` for each
/// axis's `u16` code `q`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionQuantization {
    /// The bounding box's minimum corner (mm): code 0 on every axis.
    pub origin_mm: [f32; 3],
    /// The bounding box's largest extent (mm; 1 for a box without extent): code 65535.
    pub extent_mm: f32,
}

impl PositionQuantization {
    /// The quantisation of `positions` (finite, mm) over their bounding box.
    pub fn of(positions_mm: &[[f32; 3]]) -> Self {
        let (lo, hi) = min_max(positions_mm);
        Self::of_box(lo, hi, positions_mm.is_empty())
    }

    /// Over the box `lo..hi` (empty: a unit box at the origin).
    fn of_box(lo: [f32; 3], hi: [f32; 3], empty: bool) -> Self {
        let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f32, f32::max);
        Self {
            origin_mm: if empty { [0.0; 3] } else { lo },
            extent_mm: if extent > 0.0 && extent.is_finite() {
                extent
            } else {
                1.0
            },
        }
    }

    /// The codes of `position_mm` (the nearest).
    pub fn quantize(&self, position_mm: [f32; 3]) -> [u16; 3] {
        let scale = U16_TOP / f64::from(self.extent_mm);
        // Rounded by adding ½ and truncating (no call to `round` per component: these run
        // over every vertex on the trigger-to-stored path); `as` saturates and maps NaN to 0,
        // so codes stay in 0..=65535 and a position below the box gives 0.
        std::array::from_fn(|k| {
            ((f64::from(position_mm[k]) - f64::from(self.origin_mm[k])) * scale + 0.5) as u16
        })
    }

    /// The position (mm) codes `q` stand for, as a glTF viewer computes it.
    pub fn dequantize(&self, q: [u16; 3]) -> [f64; 3] {
        std::array::from_fn(|k| {
            f64::from(self.origin_mm[k]) + f64::from(self.extent_mm) * f64::from(q[k]) / U16_TOP
        })
    }
}

/// The largest distance (mm) along any axis between a position and its quantised value in a
/// mesh whose bounding box's largest extent is `extent_mm`: half a step, `extent_mm / 131070`.
pub fn position_error_bound_mm(extent_mm: f32) -> f64 {
    f64::from(extent_mm) / (2.0 * U16_TOP)
}

/// A unit vector's `i8` normalised codes (`127 · v` rounded half away from zero by adding
/// ±½ and truncating; NaN → 0).
fn quantize_normal(n: [f32; 3]) -> [i8; 3] {
    n.map(|v| {
        let scaled = v.clamp(-1.0, 1.0) * 127.0;
        (scaled + 0.5f32.copysign(scaled)) as i8
    })
}

/// A texture coordinate's `u16` normalised codes (`65535 · t` rounded, `t` clamped to
/// `[0, 1]`).
fn quantize_texcoord(t: [f32; 2]) -> [u16; 2] {
    t.map(|v| (f64::from(v.clamp(0.0, 1.0)) * U16_TOP + 0.5) as u16)
}

/// Vertices per parallel work item of the quantisation.
const QUANTIZE_CHUNK: usize = 1 << 14;

/// `values` encoded by `encode` into `S` bytes each (little-endian), in parallel.
fn encode_vertices<T: Sync, const S: usize>(
    values: &[T],
    encode: impl Fn(&T) -> [u8; S] + Sync,
) -> Vec<u8> {
    let mut bytes = vec![0u8; S * values.len()];
    bytes
        .par_chunks_mut(S * QUANTIZE_CHUNK)
        .zip(values.par_chunks(QUANTIZE_CHUNK))
        .for_each(|(out, values)| {
            for (out, v) in out.chunks_exact_mut(S).zip(values) {
                out.copy_from_slice(&encode(v));
            }
        });
    bytes
}

/// Positions as `u16 × 3` codes plus 2 bytes of padding (vertex attributes are 4-byte
/// aligned).
fn position_bytes(positions_mm: &[[f32; 3]], q: &PositionQuantization) -> Vec<u8> {
    encode_vertices(positions_mm, |p| {
        let [x, y, z] = q.quantize(*p).map(u16::to_le_bytes);
        [x[0], x[1], y[0], y[1], z[0], z[1], 0, 0]
    })
}

/// Normals as `i8 × 3` codes plus 1 byte of padding.
fn normal_bytes(normals: &[[f32; 3]]) -> Vec<u8> {
    encode_vertices(normals, |n| {
        let [x, y, z] = quantize_normal(*n).map(|c| c.to_le_bytes()[0]);
        [x, y, z, 0]
    })
}

/// Texture coordinates as `u16 × 2` codes.
fn texcoord_bytes(texcoords: &[[f32; 2]]) -> Vec<u8> {
    encode_vertices(texcoords, |t| {
        let [u, v] = quantize_texcoord(*t).map(u16::to_le_bytes);
        [u[0], u[1], v[0], v[1]]
    })
}

/// Arrays of 4-byte values (`u32` components) as little-endian bytes: on a little-endian
/// machine their memory is the file's bytes, borrowed as they are (no copy; the daemon
/// writes ~9 MB of indices per capture on its trigger-to-stored path).
#[cfg(target_endian = "little")]
fn le_bytes<T: bytemuck::Pod>(values: &[T]) -> Cow<'_, [u8]> {
    Cow::Borrowed(bytemuck::cast_slice(values))
}

/// Arrays of 4-byte values (`u32` components) as little-endian bytes.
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
    let positions_len = 8 * n;
    let normals_len = 4 * n;
    let texcoords_len = 4 * n;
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
    let mut vertex_bytes = None;
    if has_geometry {
        let (lo, hi) = min_max(&mesh.positions_mm);
        let quantization = PositionQuantization::of_box(lo, hi, false);
        // Codes are monotonic in the position: the box's corners give their range.
        let (code_lo, code_hi) = (quantization.quantize(lo), quantization.quantize(hi));
        let mut offset = 0usize;
        let mut view = |len: usize, stride: Option<usize>, target: Option<u32>| {
            let mut v = json!({"buffer": 0, "byteOffset": offset, "byteLength": len});
            if let Some(s) = stride {
                v["byteStride"] = json!(s);
            }
            if let Some(t) = target {
                v["target"] = json!(t);
            }
            offset += len;
            v
        };
        let views = vec![
            view(positions_len, Some(8), Some(ARRAY_BUFFER)),
            view(normals_len, Some(4), Some(ARRAY_BUFFER)),
            view(texcoords_len, Some(4), Some(ARRAY_BUFFER)),
            view(indices_len, None, Some(ELEMENT_ARRAY_BUFFER)),
            view(texture_png.len(), None, None),
        ];
        doc["extensionsUsed"] = json!(["KHR_materials_unlit", "KHR_mesh_quantization"]);
        doc["extensionsRequired"] = json!(["KHR_mesh_quantization"]);
        doc["bufferViews"] = json!(views);
        doc["accessors"] = json!([
            {"bufferView": 0, "componentType": UNSIGNED_SHORT, "normalized": true,
             "count": n, "type": "VEC3", "min": code_lo, "max": code_hi},
            {"bufferView": 1, "componentType": BYTE, "normalized": true,
             "count": n, "type": "VEC3"},
            {"bufferView": 2, "componentType": UNSIGNED_SHORT, "normalized": true,
             "count": n, "type": "VEC2"},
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
        doc["nodes"][0]["children"] = json!([1]);
        let extent = quantization.extent_mm;
        let dequantise = json!({
            "name": "dequantise",
            // Normalised codes (0..=1) to camera-frame millimetres.
            "translation": quantization.origin_mm,
            "scale": [extent, extent, extent],
            "mesh": 0,
        });
        if let Some(nodes) = doc["nodes"].as_array_mut() {
            nodes.push(dequantise);
        }
        let ((positions, normals), texcoords) = rayon::join(
            || {
                rayon::join(
                    || position_bytes(&mesh.positions_mm, &quantization),
                    || normal_bytes(&mesh.normals),
                )
            },
            || texcoord_bytes(&mesh.texcoords),
        );
        vertex_bytes = Some([positions, normals, texcoords]);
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
    if let Some(vertices) = vertex_bytes {
        pieces.extend(vertices.map(Cow::Owned));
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
        assert_eq!(doc["extensionsRequired"], json!(["KHR_mesh_quantization"]));
        let used = doc["extensionsUsed"].as_array().unwrap();
        assert!(used.contains(&json!("KHR_mesh_quantization")));
        assert!(used.contains(&json!("KHR_materials_unlit")));
        let acc = doc["accessors"].as_array().unwrap();
        assert_eq!(acc.len(), 4);
        assert_eq!(acc[0]["count"], n);
        assert_eq!(acc[1]["count"], n);
        assert_eq!(acc[2]["count"], n);
        assert_eq!(acc[3]["count"], 3 * mesh.triangles.len() as u64);
        for (a, component) in [(0, UNSIGNED_SHORT), (1, BYTE), (2, UNSIGNED_SHORT)] {
            assert_eq!(acc[a]["componentType"], component);
            assert_eq!(acc[a]["normalized"], true);
        }
        // Buffer views tile the BIN chunk in order and lie inside it; vertex attributes
        // have 4-byte aligned strides.
        let views = doc["bufferViews"].as_array().unwrap();
        let mut expected_offset = 0u64;
        for v in views {
            assert_eq!(v["byteOffset"].as_u64().unwrap(), expected_offset);
            expected_offset += v["byteLength"].as_u64().unwrap();
        }
        assert!(expected_offset as usize <= bin.len());
        assert_eq!(views[0]["byteStride"], 8);
        assert_eq!(views[1]["byteStride"], 4);
        assert_eq!(views[2]["byteStride"], 4);
        // The index data read back as the mesh's triangles.
        let idx_off = views[3]["byteOffset"].as_u64().unwrap() as usize;
        for (k, v) in mesh.triangles.iter().flatten().enumerate() {
            assert_eq!(u32_at(&bin, idx_off + 4 * k), *v);
        }
        // The node chain: the viewer's frame, then the dequantisation holding the mesh.
        let nodes = doc["nodes"].as_array().unwrap();
        assert_eq!(nodes[0]["rotation"], json!([1.0, 0.0, 0.0, 0.0]));
        assert_eq!(nodes[0]["children"], json!([1]));
        assert!(nodes[0].get("mesh").is_none());
        assert_eq!(nodes[1]["mesh"], 0);
        let f = |v: &serde_json::Value| v.as_f64().unwrap();
        let origin: Vec<f64> = (0..3).map(|k| f(&nodes[1]["translation"][k])).collect();
        let scale = f(&nodes[1]["scale"][0]);
        assert_eq!(nodes[1]["scale"][1], nodes[1]["scale"][0]);
        assert_eq!(nodes[1]["scale"][2], nodes[1]["scale"][0]);
        // Positions dequantised as a viewer does (code / 65535, then the node's transform)
        // lie within half a step of the mesh's, ≤ 0.01 mm.
        let u16_at = |at: usize| u16::from_le_bytes([bin[at], bin[at + 1]]);
        let pos_off = views[0]["byteOffset"].as_u64().unwrap() as usize;
        // Half a step, plus the f32 rounding of the node's numbers in the JSON (half an
        // ulp at ≤ 1024 mm: 3e-5 mm).
        let bound_mm = position_error_bound_mm(scale as f32) + 1e-4;
        assert!(bound_mm < 0.01);
        let mut code_lo = [u16::MAX; 3];
        let mut code_hi = [0u16; 3];
        for (i, p) in mesh.positions_mm.iter().enumerate() {
            for k in 0..3 {
                let code = u16_at(pos_off + 8 * i + 2 * k);
                code_lo[k] = code_lo[k].min(code);
                code_hi[k] = code_hi[k].max(code);
                let mm = origin[k] + scale * f64::from(code) / 65535.0;
                let err = (mm - f64::from(p[k])).abs();
                assert!(err <= bound_mm, "vertex {i} axis {k}: {err} mm");
            }
        }
        // min/max of POSITION are the bounds of its codes.
        assert_eq!(acc[0]["min"], json!(code_lo));
        assert_eq!(acc[0]["max"], json!(code_hi));
        assert!(code_hi.contains(&65535));
        // Normals within 0.5° of the mesh's once renormalised (as renderers do).
        let nrm_off = views[1]["byteOffset"].as_u64().unwrap() as usize;
        for (i, want) in mesh.normals.iter().enumerate() {
            let got: Vec<f64> = (0..3)
                .map(|k| (f64::from(bin[nrm_off + 4 * i + k] as i8) / 127.0).max(-1.0))
                .collect();
            let len = got.iter().map(|v| v * v).sum::<f64>().sqrt();
            let cos: f64 = (0..3).map(|k| got[k] * f64::from(want[k])).sum::<f64>() / len;
            assert!(
                cos.min(1.0).acos() <= 0.5f64.to_radians(),
                "normal {i}: {} deg",
                cos.acos().to_degrees()
            );
        }
        // Texture coordinates within 1/131070 (+ f32 rounding) of the mesh's.
        let uv_off = views[2]["byteOffset"].as_u64().unwrap() as usize;
        for (i, t) in mesh.texcoords.iter().enumerate() {
            for (k, &want) in t.iter().enumerate() {
                let got = f64::from(u16_at(uv_off + 4 * i + 2 * k)) / 65535.0;
                assert!((got - f64::from(want)).abs() <= 0.5 / 65535.0 + 1e-7);
            }
        }
        // The embedded image is the PNG, byte for byte.
        let img = &views[doc["images"][0]["bufferView"].as_u64().unwrap() as usize];
        let img_off = img["byteOffset"].as_u64().unwrap() as usize;
        assert_eq!(&bin[img_off..img_off + png.len()], &png[..]);
    }

    #[test]
    fn positions_on_a_face_sized_box_quantise_to_within_a_hundredth_of_a_millimetre() {
        // A 600 mm box 400 mm away, sampled irregularly (a golden-ratio sequence per axis),
        // its corners included so the box is the full 600 mm.
        let mut positions: Vec<[f32; 3]> = (0..20_000u32)
            .map(|i| {
                let u = |a: f64| ((f64::from(i) * a).fract() * 600.0) as f32;
                [
                    u(0.618_034) - 300.0,
                    u(0.754_878) - 250.0,
                    u(0.569_840) + 400.0,
                ]
            })
            .collect();
        positions.push([-300.0, -250.0, 400.0]);
        positions.push([300.0, 350.0, 1000.0]);
        let q = PositionQuantization::of(&positions);
        assert_eq!(q.origin_mm, [-300.0, -250.0, 400.0]);
        assert_eq!(q.extent_mm, 600.0);
        let bound_mm = position_error_bound_mm(q.extent_mm);
        assert!((bound_mm - 0.004_578).abs() < 1e-6);
        let mut worst = 0.0f64;
        for p in &positions {
            let back = q.dequantize(q.quantize(*p));
            for k in 0..3 {
                worst = worst.max((back[k] - f64::from(p[k])).abs());
            }
        }
        assert!(worst <= bound_mm + 1e-9, "worst {worst} mm");
        assert!(worst <= 0.01, "worst {worst} mm");
        // A flat (zero-extent) mesh still quantises exactly.
        let flat = PositionQuantization::of(&[[1.0, 2.0, 3.0]; 4]);
        assert_eq!(
            flat.dequantize(flat.quantize([1.0, 2.0, 3.0])),
            [1.0, 2.0, 3.0]
        );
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
