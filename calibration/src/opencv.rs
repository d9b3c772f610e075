//! OpenCV FileStorage import and export (XML and YAML), so calibrations move to and from
//! OpenCV-based tools such as SLStudio; and [`load_calibration_text`], which tells JSON, XML and
//! YAML apart (what the CLI's `--calib` reads).
//!
//! Import reads top-level entries: `!!opencv-matrix` / `type_id="opencv-matrix"` nodes (rows,
//! cols, dt, data) and plain numbers. Names vary between tools; the first present of each list
//! in [`NAMES`] is used:
//! - SLStudio: `Kc`, `kc`, `Kp`, `kp`, `Rp`, `Tp`, `frameWidth`/`frameHeight`,
//!   `screenResX`/`screenResY`, `cam_error`, `proj_error`, `stereo_error`;
//! - OpenCV `stereoCalibrate` style: `K1`/`D1`/`K2`/`D2`/`R`/`T` (also `M1`/`M2`,
//!   `cameraMatrix1`/`distCoeffs1`/…), `cameraMatrix`/`distCoeffs`,
//!   `camera_matrix`/`distortion_coefficients`, `image_width`/`image_height`.
//!
//! Distortion vectors of 4, 5, 8, 12 or 14 coefficients keep k1 k2 p1 p2 k3; non-zero higher
//! terms are an error (the rigd lens model cannot represent them). R may be 3×3 or a Rodrigues
//! vector. Matrices stored in single precision (`dt: f`) are re-orthonormalised when within
//! [`FLOAT_ROTATION_TOLERANCE`] of a rotation.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use nalgebra::{Matrix3, Rotation3, Vector3};
use quick_xml::Reader;
use quick_xml::events::Event;

use crate::Calibration;
use crate::file::{CalibrationFile, ReprojectionErrors};
use crate::model::{Distortion, Intrinsics, RigidTransform};
use crate::validate::{CalibrationError, ROTATION_TOLERANCE};

/// A rotation read from a file whose deviation from orthonormal is within this is projected to
/// the nearest rotation (single-precision storage loses ~1e-7); beyond it, it is an error.
pub const FLOAT_ROTATION_TOLERANCE: f64 = 1e-4;

/// Entry names looked for on import, in order of preference.
pub struct Names {
    /// Camera matrix.
    pub camera_matrix: &'static [&'static str],
    /// Camera distortion.
    pub camera_distortion: &'static [&'static str],
    /// Projector matrix.
    pub projector_matrix: &'static [&'static str],
    /// Projector distortion.
    pub projector_distortion: &'static [&'static str],
    /// Rotation (projector from camera).
    pub rotation: &'static [&'static str],
    /// Translation (projector from camera, mm).
    pub translation: &'static [&'static str],
    /// Camera image width.
    pub camera_width: &'static [&'static str],
    /// Camera image height.
    pub camera_height: &'static [&'static str],
    /// Projector image width.
    pub projector_width: &'static [&'static str],
    /// Projector image height.
    pub projector_height: &'static [&'static str],
    /// Camera RMS error.
    pub camera_error: &'static [&'static str],
    /// Projector RMS error.
    pub projector_error: &'static [&'static str],
    /// Stereo RMS error.
    pub stereo_error: &'static [&'static str],
}

/// The names the importers ([`import_xml`], [`import_yaml`]) understand.
pub const NAMES: Names = Names {
    camera_matrix: &[
        "Kc",
        "K1",
        "M1",
        "cameraMatrix1",
        "cameraMatrix",
        "camera_matrix",
    ],
    camera_distortion: &[
        "kc",
        "D1",
        "distCoeffs1",
        "distCoeffs",
        "distortion_coefficients",
    ],
    projector_matrix: &[
        "Kp",
        "K2",
        "M2",
        "cameraMatrix2",
        "projector_matrix",
        "projectorMatrix",
    ],
    projector_distortion: &[
        "kp",
        "D2",
        "distCoeffs2",
        "projector_distortion_coefficients",
        "projectorDistCoeffs",
    ],
    rotation: &["Rp", "R"],
    translation: &["Tp", "T"],
    camera_width: &["frameWidth", "image_width", "imageWidth", "camera_width"],
    camera_height: &[
        "frameHeight",
        "image_height",
        "imageHeight",
        "camera_height",
    ],
    projector_width: &["screenResX", "projector_width", "projectorWidth"],
    projector_height: &["screenResY", "projector_height", "projectorHeight"],
    camera_error: &["cam_error", "camera_error", "rms_camera_px"],
    projector_error: &["proj_error", "projector_error", "rms_projector_px"],
    stereo_error: &["stereo_error", "rms_stereo_px", "rms"],
};

/// Which names [`export_xml`] / [`export_yaml`] write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Naming {
    /// SLStudio's: `Kc kc Kp kp Rp Tp cam_error proj_error stereo_error frameWidth frameHeight
    /// screenResX screenResY` (readable by SLStudio).
    #[default]
    SlStudio,
    /// `stereoCalibrate` style: `K1 D1 K2 D2 R T image_width image_height projector_width
    /// projector_height camera_error projector_error stereo_error`.
    StereoCalibrate,
}

/// Sizes to use when the file does not say (OpenCV files often don't).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImportHint {
    /// Camera `(width, height)` in pixels; used only when the file has none.
    pub camera_size: Option<(u32, u32)>,
    /// Projector `(width, height)` in pixels; used only when the file has none.
    pub projector_size: Option<(u32, u32)>,
}

/// One top-level FileStorage entry.
#[derive(Debug, Clone, PartialEq)]
enum Entry {
    /// An `opencv-matrix`, row-major.
    Matrix {
        rows: usize,
        cols: usize,
        single_precision: bool,
        data: Vec<f64>,
    },
    /// A number (or a sequence of numbers; a single one for scalars).
    Numbers(Vec<f64>),
    /// Anything else (strings, nested maps), kept only so it is known to exist.
    Other,
}

type Entries = BTreeMap<String, Entry>;

/// Which file format a text is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextFormat {
    /// The rigd JSON calibration file.
    Json,
    /// OpenCV FileStorage XML.
    OpenCvXml,
    /// OpenCV FileStorage YAML.
    OpenCvYaml,
}

impl TextFormat {
    /// Guesses the format from the text: `{` starts JSON, `<` XML; `%YAML` or a `key:` line
    /// YAML.
    pub fn detect(text: &str) -> Option<TextFormat> {
        let trimmed = text.trim_start_matches('\u{feff}').trim_start();
        if trimmed.starts_with('{') {
            Some(TextFormat::Json)
        } else if trimmed.starts_with('<') {
            Some(TextFormat::OpenCvXml)
        } else if trimmed.starts_with("%YAML")
            || trimmed.starts_with("---")
            || trimmed
                .lines()
                .map(str::trim)
                .find(|l| !l.is_empty() && !l.starts_with('#'))
                .is_some_and(|l| l.contains(':'))
        {
            Some(TextFormat::OpenCvYaml)
        } else {
            None
        }
    }
}

/// Reads a calibration in any supported format (rigd JSON, OpenCV XML, OpenCV YAML), detected
/// from the text. `hint` gives image sizes an OpenCV file lacks (ignored for JSON, which always
/// has them).
pub fn load_calibration_text(
    text: &str,
    hint: ImportHint,
) -> Result<CalibrationFile, CalibrationError> {
    match TextFormat::detect(text) {
        Some(TextFormat::Json) => CalibrationFile::from_json(text),
        Some(TextFormat::OpenCvXml) => import_xml(text, hint),
        Some(TextFormat::OpenCvYaml) => import_yaml(text, hint),
        None => Err(CalibrationError::UnknownFormat),
    }
}

/// Imports an OpenCV FileStorage XML calibration.
pub fn import_xml(text: &str, hint: ImportHint) -> Result<CalibrationFile, CalibrationError> {
    import(&parse_xml(text)?, hint)
}

/// Imports an OpenCV FileStorage YAML calibration.
pub fn import_yaml(text: &str, hint: ImportHint) -> Result<CalibrationFile, CalibrationError> {
    import(&parse_yaml(text)?, hint)
}

fn xml_error(e: impl std::fmt::Display) -> CalibrationError {
    CalibrationError::Parse {
        format: "OpenCV XML",
        message: e.to_string(),
    }
}

fn yaml_error(e: impl std::fmt::Display) -> CalibrationError {
    CalibrationError::Parse {
        format: "OpenCV YAML",
        message: e.to_string(),
    }
}

fn parse_numbers(text: &str) -> Option<Vec<f64>> {
    text.split_whitespace()
        .map(parse_opencv_number)
        .collect::<Option<Vec<f64>>>()
        .filter(|v| !v.is_empty())
}

/// Parses a number as OpenCV writes it (`1.`, `-4.5e-02`, `.Inf`, `.Nan`).
fn parse_opencv_number(token: &str) -> Option<f64> {
    match token {
        ".Inf" | ".inf" | "+.Inf" | "+.inf" => Some(f64::INFINITY),
        "-.Inf" | "-.inf" => Some(f64::NEG_INFINITY),
        ".Nan" | ".nan" | ".NaN" => Some(f64::NAN),
        _ => token.parse::<f64>().ok(),
    }
}

/// The top-level entries of an `<opencv_storage>` document.
fn parse_xml(text: &str) -> Result<Entries, CalibrationError> {
    let mut reader = Reader::from_str(text);
    let mut entries = Entries::new();
    // Path of open elements below the document root, with the text collected in each.
    let mut depth = 0usize;
    let mut root_seen = false;
    let mut entry_name = String::new();
    let mut is_matrix = false;
    let mut child_name = String::new();
    let mut texts: BTreeMap<String, String> = BTreeMap::new();
    let mut entry_text = String::new();
    let mut nested = false;
    loop {
        match reader.read_event().map_err(xml_error)? {
            Event::Start(e) => {
                let name = e.name().as_ref().to_owned();
                depth += 1;
                match depth {
                    1 => {
                        if name != "opencv_storage" {
                            return Err(xml_error(format!(
                                "root element is <{name}>, expected <opencv_storage>"
                            )));
                        }
                        root_seen = true;
                    }
                    2 => {
                        entry_name = name;
                        is_matrix = false;
                        nested = false;
                        texts.clear();
                        entry_text.clear();
                        for attribute in e.attributes() {
                            let attribute = attribute.map_err(xml_error)?;
                            if attribute.key.as_ref() == "type_id" {
                                let value = attribute
                                    .normalized_value(quick_xml::XmlVersion::default())
                                    .map_err(xml_error)?;
                                is_matrix = value == "opencv-matrix";
                            }
                        }
                    }
                    3 => {
                        child_name = name;
                        nested = true;
                    }
                    _ => nested = true,
                }
            }
            Event::Empty(e) if depth == 1 => {
                entries.insert(e.name().as_ref().to_owned(), Entry::Other);
            }
            Event::Empty(_) => nested = true,
            Event::Text(t) => {
                let s = t.xml10_content();
                match depth {
                    2 => entry_text.push_str(&s),
                    3 => texts.entry(child_name.clone()).or_default().push_str(&s),
                    _ => {}
                }
            }
            Event::End(_) => {
                if depth == 2 {
                    let entry = if is_matrix {
                        matrix_from_parts(&entry_name, &texts, "OpenCV XML")?
                    } else if nested {
                        Entry::Other
                    } else {
                        parse_numbers(&entry_text).map_or(Entry::Other, Entry::Numbers)
                    };
                    entries.insert(std::mem::take(&mut entry_name), entry);
                }
                depth = depth.saturating_sub(1);
            }
            Event::Eof => break,
            _ => {}
        }
    }
    if !root_seen {
        return Err(xml_error("no <opencv_storage> element"));
    }
    Ok(entries)
}

fn matrix_from_parts(
    name: &str,
    parts: &BTreeMap<String, String>,
    format: &'static str,
) -> Result<Entry, CalibrationError> {
    let bad = |reason: String| CalibrationError::Parse {
        format,
        message: format!("matrix {name}: {reason}"),
    };
    let get = |key: &str| {
        parts
            .get(key)
            .map(|s| s.trim())
            .ok_or_else(|| bad(format!("no {key}")))
    };
    let rows: usize = get("rows")?
        .parse()
        .map_err(|_| bad("rows is not a count".into()))?;
    let cols: usize = get("cols")?
        .parse()
        .map_err(|_| bad("cols is not a count".into()))?;
    let dt = get("dt")?.trim_matches('"');
    let single_precision = match dt {
        "f" => true,
        "d" => false,
        other => return Err(bad(format!("element type {other:?} is not f or d"))),
    };
    let data =
        parse_numbers(get("data")?).ok_or_else(|| bad("data is not a list of numbers".into()))?;
    matrix_entry(name, rows, cols, single_precision, data, format)
}

fn matrix_entry(
    name: &str,
    rows: usize,
    cols: usize,
    single_precision: bool,
    data: Vec<f64>,
    format: &'static str,
) -> Result<Entry, CalibrationError> {
    if rows.checked_mul(cols) != Some(data.len()) {
        return Err(CalibrationError::Parse {
            format,
            message: format!("matrix {name}: {rows}×{cols} but {} values", data.len()),
        });
    }
    Ok(Entry::Matrix {
        rows,
        cols,
        single_precision,
        data,
    })
}

/// The top-level entries of an OpenCV YAML document. OpenCV writes the directive as
/// `%YAML:1.0`, which YAML parsers reject, so a leading `%YAML` line is dropped; the
/// `!!opencv-matrix` tag needs no handling (mappings keep their keys).
fn parse_yaml(text: &str) -> Result<Entries, CalibrationError> {
    use yaml_rust2::{Yaml, YamlLoader};
    let body = text.trim_start_matches('\u{feff}');
    let body = match body.trim_start().strip_prefix("%YAML") {
        Some(rest) => rest.split_once('\n').map_or("", |(_, after)| after),
        None => body,
    };
    let documents = YamlLoader::load_from_str(body).map_err(yaml_error)?;
    let Some(Yaml::Hash(map)) = documents.first() else {
        return Err(yaml_error("the document is not a mapping"));
    };
    let number = |y: &Yaml| match y {
        Yaml::Integer(i) => Some(*i as f64),
        Yaml::Real(s) => parse_opencv_number(s),
        Yaml::String(s) => parse_opencv_number(s),
        _ => None,
    };
    let mut entries = Entries::new();
    for (key, value) in map {
        let Some(name) = key.as_str().map(str::to_owned) else {
            continue;
        };
        let entry = match value {
            Yaml::Hash(node) if node.contains_key(&Yaml::String("data".into())) => {
                let field = |k: &str| node.get(&Yaml::String(k.into()));
                let bad = |reason: &str| yaml_error(format!("matrix {name}: {reason}"));
                let count = |k: &str| {
                    field(k)
                        .and_then(Yaml::as_i64)
                        .and_then(|v| usize::try_from(v).ok())
                        .ok_or_else(|| bad(&format!("{k} is missing or not a count")))
                };
                let (rows, cols) = (count("rows")?, count("cols")?);
                let single_precision = match field("dt").and_then(Yaml::as_str) {
                    Some("f") => true,
                    Some("d") => false,
                    _ => return Err(bad("dt is missing or not f or d")),
                };
                let data = match field("data") {
                    Some(Yaml::Array(values)) => values
                        .iter()
                        .map(number)
                        .collect::<Option<Vec<f64>>>()
                        .ok_or_else(|| bad("data is not a list of numbers"))?,
                    _ => return Err(bad("data is not a list")),
                };
                matrix_entry(&name, rows, cols, single_precision, data, "OpenCV YAML")?
            }
            Yaml::Array(values) => values
                .iter()
                .map(number)
                .collect::<Option<Vec<f64>>>()
                .map_or(Entry::Other, Entry::Numbers),
            other => number(other).map_or(Entry::Other, |v| Entry::Numbers(vec![v])),
        };
        entries.insert(name, entry);
    }
    Ok(entries)
}

/// The first of `names` present in `entries`, with its name.
fn find<'a>(entries: &'a Entries, names: &[&'static str]) -> Option<(&'static str, &'a Entry)> {
    names.iter().find_map(|&n| entries.get(n).map(|e| (n, e)))
}

/// A matrix entry's values (a plain number list counts as an `n×1` matrix).
fn values<'a>(
    name: &str,
    entry: &'a Entry,
) -> Result<(usize, usize, bool, &'a [f64]), CalibrationError> {
    match entry {
        Entry::Matrix {
            rows,
            cols,
            single_precision,
            data,
        } => Ok((*rows, *cols, *single_precision, data)),
        Entry::Numbers(v) => Ok((v.len(), 1, false, v)),
        Entry::Other => Err(CalibrationError::BadShape {
            field: name.into(),
            reason: "is not a matrix or a list of numbers".into(),
        }),
    }
}

fn scalar(entries: &Entries, names: &[&'static str]) -> Option<f64> {
    match find(entries, names)?.1 {
        Entry::Numbers(v) if v.len() == 1 => Some(v[0]),
        Entry::Matrix { data, .. } if data.len() == 1 => Some(data[0]),
        _ => None,
    }
}

fn size(
    entries: &Entries,
    width_names: &'static [&'static str],
    height_names: &'static [&'static str],
    given: Option<(u32, u32)>,
    device: &'static str,
) -> Result<(u32, u32), CalibrationError> {
    let as_size = |names: &'static [&'static str]| -> Result<Option<u32>, CalibrationError> {
        let Some(v) = scalar(entries, names) else {
            return Ok(None);
        };
        if v.fract() == 0.0 && v > 0.0 && v <= f64::from(u32::MAX) {
            // An integral value in (0, u32::MAX]: the cast is exact.
            Ok(Some(v as u32))
        } else {
            Err(CalibrationError::BadShape {
                field: find(entries, names).map_or(names[0], |(n, _)| n).into(),
                reason: format!("{v} is not a positive whole number of pixels"),
            })
        }
    };
    match (as_size(width_names)?, as_size(height_names)?, given) {
        (Some(w), Some(h), _) => Ok((w, h)),
        (_, _, Some(size)) => Ok(size),
        _ => Err(CalibrationError::UnknownSize {
            device,
            names: width_names.iter().chain(height_names).copied().collect(),
        }),
    }
}

fn intrinsics(
    entries: &Entries,
    matrix_names: &'static [&'static str],
    distortion_names: &'static [&'static str],
    (width, height): (u32, u32),
    what: &'static str,
) -> Result<Intrinsics, CalibrationError> {
    let (name, entry) = find(entries, matrix_names).ok_or_else(|| CalibrationError::Missing {
        what,
        names: matrix_names.to_vec(),
    })?;
    let (rows, cols, _, k) = values(name, entry)?;
    if (rows, cols) != (3, 3) {
        return Err(CalibrationError::BadShape {
            field: name.into(),
            reason: format!("a camera matrix is 3×3, found {rows}×{cols}"),
        });
    }
    let scale = k[8];
    if !(k[3] == 0.0 && k[6] == 0.0 && k[7] == 0.0 && scale.is_finite() && scale != 0.0) {
        return Err(CalibrationError::BadShape {
            field: name.into(),
            reason: "bottom row must be (0, 0, k) with k ≠ 0 and K[1][0] = 0".into(),
        });
    }
    let distortion = match find(entries, distortion_names) {
        None => Distortion::NONE,
        Some((dname, entry)) => {
            let (rows, cols, _, d) = values(dname, entry)?;
            if rows != 1 && cols != 1 {
                return Err(CalibrationError::BadShape {
                    field: dname.into(),
                    reason: format!("distortion must be a vector, found {rows}×{cols}"),
                });
            }
            if ![4, 5, 8, 12, 14].contains(&d.len()) {
                return Err(CalibrationError::BadShape {
                    field: dname.into(),
                    reason: format!(
                        "OpenCV distortion has 4, 5, 8, 12 or 14 coefficients, found {}",
                        d.len()
                    ),
                });
            }
            if let Some((index, &value)) = d.iter().enumerate().skip(5).find(|(_, v)| **v != 0.0) {
                return Err(CalibrationError::UnsupportedDistortion {
                    field: dname.into(),
                    index,
                    value,
                });
            }
            Distortion {
                k1: d[0],
                k2: d[1],
                p1: d[2],
                p2: d[3],
                k3: d.get(4).copied().unwrap_or(0.0),
            }
        }
    };
    Ok(Intrinsics {
        width,
        height,
        fx: k[0] / scale,
        fy: k[4] / scale,
        cx: k[2] / scale,
        cy: k[5] / scale,
        skew: k[1] / scale,
        distortion,
    })
}

/// Rodrigues vector → rotation matrix.
fn rodrigues(v: Vector3<f64>) -> Matrix3<f64> {
    *Rotation3::new(v).matrix()
}

/// The nearest rotation to `m` (polar decomposition by SVD), if `m` is within `tolerance` of
/// orthonormal; `None` otherwise.
fn nearest_rotation(m: Matrix3<f64>, tolerance: f64) -> Option<Matrix3<f64>> {
    let deviation = (m.transpose() * m - Matrix3::identity()).abs().max();
    if deviation > tolerance || m.determinant() <= 0.0 {
        return None;
    }
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let r = u * v_t;
    (r.determinant() > 0.0).then_some(r)
}

fn transform(entries: &Entries) -> Result<RigidTransform, CalibrationError> {
    let (rname, rentry) =
        find(entries, NAMES.rotation).ok_or_else(|| CalibrationError::Missing {
            what: "rotation (projector from camera)",
            names: NAMES.rotation.to_vec(),
        })?;
    let (rows, cols, single_precision, r) = values(rname, rentry)?;
    let rotation = match (rows, cols) {
        (3, 3) => {
            let m = Matrix3::from_row_slice(r);
            let deviation = (m.transpose() * m - Matrix3::identity()).abs().max();
            if deviation <= ROTATION_TOLERANCE {
                m
            } else if single_precision {
                nearest_rotation(m, FLOAT_ROTATION_TOLERANCE).ok_or(
                    CalibrationError::NotOrthonormal {
                        field: rname.into(),
                        deviation,
                    },
                )?
            } else {
                return Err(CalibrationError::NotOrthonormal {
                    field: rname.into(),
                    deviation,
                });
            }
        }
        (3, 1) | (1, 3) => rodrigues(Vector3::new(r[0], r[1], r[2])),
        _ => {
            return Err(CalibrationError::BadShape {
                field: rname.into(),
                reason: format!("a rotation is 3×3 or a 3-vector (Rodrigues), found {rows}×{cols}"),
            });
        }
    };
    let (tname, tentry) =
        find(entries, NAMES.translation).ok_or_else(|| CalibrationError::Missing {
            what: "translation (projector from camera)",
            names: NAMES.translation.to_vec(),
        })?;
    let (rows, cols, _, t) = values(tname, tentry)?;
    if rows * cols != 3 || (rows != 1 && cols != 1) {
        return Err(CalibrationError::BadShape {
            field: tname.into(),
            reason: format!("a translation is a 3-vector, found {rows}×{cols}"),
        });
    }
    Ok(RigidTransform {
        rotation: Rotation3::from_matrix_unchecked(rotation),
        translation_mm: Vector3::new(t[0], t[1], t[2]),
    })
}

/// Builds and validates a calibration from FileStorage entries.
fn import(entries: &Entries, hint: ImportHint) -> Result<CalibrationFile, CalibrationError> {
    let camera_size = size(
        entries,
        NAMES.camera_width,
        NAMES.camera_height,
        hint.camera_size,
        "camera",
    )?;
    let projector_size = size(
        entries,
        NAMES.projector_width,
        NAMES.projector_height,
        hint.projector_size,
        "projector",
    )?;
    let calibration = Calibration {
        camera: intrinsics(
            entries,
            NAMES.camera_matrix,
            NAMES.camera_distortion,
            camera_size,
            "camera matrix",
        )?,
        projector: intrinsics(
            entries,
            NAMES.projector_matrix,
            NAMES.projector_distortion,
            projector_size,
            "projector matrix",
        )?,
        projector_from_camera: transform(entries)?,
    };
    let errors = ReprojectionErrors {
        rms_camera_px: scalar(entries, NAMES.camera_error),
        rms_projector_px: scalar(entries, NAMES.projector_error),
        rms_stereo_px: scalar(entries, NAMES.stereo_error),
    };
    let has_errors = errors != ReprojectionErrors::default();
    let mut file = CalibrationFile::from(calibration);
    file.errors = has_errors.then_some(errors);
    file.projector_latency_ms = scalar(entries, &["projector_latency_ms"]);
    file.validate()?;
    Ok(file)
}

/// What an export writes, in order: matrices then scalars.
struct ExportEntries {
    matrices: Vec<(&'static str, usize, usize, Vec<f64>)>,
    integers: Vec<(&'static str, u32)>,
    reals: Vec<(&'static str, f64)>,
}

fn export_entries(
    file: &CalibrationFile,
    naming: Naming,
) -> Result<ExportEntries, CalibrationError> {
    file.validate()?;
    let c = &file.calibration;
    let k = |i: &Intrinsics| vec![i.fx, i.skew, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0];
    let d = |i: &Intrinsics| <[f64; 5]>::from(i.distortion).to_vec();
    let m = c.projector_from_camera.rotation.matrix();
    let r: Vec<f64> = (0..3)
        .flat_map(|i| (0..3).map(move |j| m[(i, j)]))
        .collect();
    let t = c.projector_from_camera.translation_mm;
    let n = match naming {
        Naming::SlStudio => [
            "Kc",
            "kc",
            "Kp",
            "kp",
            "Rp",
            "Tp",
            "frameWidth",
            "frameHeight",
            "screenResX",
            "screenResY",
            "cam_error",
            "proj_error",
            "stereo_error",
        ],
        Naming::StereoCalibrate => [
            "K1",
            "D1",
            "K2",
            "D2",
            "R",
            "T",
            "image_width",
            "image_height",
            "projector_width",
            "projector_height",
            "camera_error",
            "projector_error",
            "stereo_error",
        ],
    };
    let mut reals = Vec::new();
    if let Some(e) = &file.errors {
        for (name, value) in [
            (n[10], e.rms_camera_px),
            (n[11], e.rms_projector_px),
            (n[12], e.rms_stereo_px),
        ] {
            if let Some(v) = value {
                reals.push((name, v));
            }
        }
    }
    if let Some(latency) = file.projector_latency_ms {
        reals.push(("projector_latency_ms", latency));
    }
    Ok(ExportEntries {
        matrices: vec![
            (n[0], 3, 3, k(&c.camera)),
            (n[1], 5, 1, d(&c.camera)),
            (n[2], 3, 3, k(&c.projector)),
            (n[3], 5, 1, d(&c.projector)),
            (n[4], 3, 3, r),
            (n[5], 3, 1, vec![t.x, t.y, t.z]),
        ],
        integers: vec![
            (n[6], c.camera.width),
            (n[7], c.camera.height),
            (n[8], c.projector.width),
            (n[9], c.projector.height),
        ],
        reals,
    })
}

/// A number as OpenCV reads it and as it reads back bit-exactly (Rust's shortest round-trip
/// form, always with a decimal point or exponent so it stays a real).
fn number_text(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains(['.', 'e', 'E']) || !v.is_finite() {
        s
    } else {
        format!("{s}.")
    }
}

/// Writes an OpenCV FileStorage XML file (double precision). Text metadata (id, comment,
/// created) and the response curve have no OpenCV counterpart and are not written.
pub fn export_xml(file: &CalibrationFile, naming: Naming) -> Result<String, CalibrationError> {
    let e = export_entries(file, naming)?;
    let mut out = String::from("<?xml version=\"1.0\"?>\n<opencv_storage>\n");
    for (name, rows, cols, data) in &e.matrices {
        let data: Vec<String> = data.iter().map(|&v| number_text(v)).collect();
        // Writing to a String cannot fail.
        let _ = write!(
            out,
            "<{name} type_id=\"opencv-matrix\">\n  <rows>{rows}</rows>\n  <cols>{cols}</cols>\n  <dt>d</dt>\n  <data>\n    {}</data></{name}>\n",
            data.join(" ")
        );
    }
    for (name, v) in &e.integers {
        let _ = writeln!(out, "<{name}>{v}</{name}>");
    }
    for (name, v) in &e.reals {
        let _ = writeln!(out, "<{name}>{}</{name}>", number_text(*v));
    }
    out.push_str("</opencv_storage>\n");
    Ok(out)
}

/// Writes an OpenCV FileStorage YAML file (`%YAML:1.0`, double precision). Text metadata and
/// the response curve are not written (see [`export_xml`]).
pub fn export_yaml(file: &CalibrationFile, naming: Naming) -> Result<String, CalibrationError> {
    let e = export_entries(file, naming)?;
    let mut out = String::from("%YAML:1.0\n---\n");
    for (name, rows, cols, data) in &e.matrices {
        let data: Vec<String> = data.iter().map(|&v| number_text(v)).collect();
        let _ = write!(
            out,
            "{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {} ]\n",
            data.join(", ")
        );
    }
    for (name, v) in &e.integers {
        let _ = writeln!(out, "{name}: {v}");
    }
    for (name, v) in &e.reals {
        let _ = writeln!(out, "{name}: {}", number_text(*v));
    }
    Ok(out)
}
