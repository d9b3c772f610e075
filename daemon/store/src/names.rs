//! Names of the files inside a capture folder: relative paths of one to four components joined by
//! `/`, each 1–128 characters of `[A-Za-z0-9._-]` with no leading dot. This rules out path
//! traversal (`..`), absolute paths, NUL and other control bytes, hidden files and empty
//! components. `capture.json` at the top level is reserved for the store's own manifest. Also the
//! content type guessed from a name's extension.

use std::fmt;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::StoreError;

/// The manifest the store writes into every capture folder.
pub const MANIFEST_NAME: &str = "capture.json";

const MAX_COMPONENTS: usize = 4;
const MAX_COMPONENT_LEN: usize = 128;
const MAX_NAME_LEN: usize = 255;

/// A validated file name inside a capture, e.g. `depth.tiff` or `truth/depth.tiff`.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct FileName(String);

fn check_file_name(name: &str) -> Result<(), &'static str> {
    if name.is_empty() {
        return Err("empty");
    }
    if name.len() > MAX_NAME_LEN {
        return Err("longer than 255 bytes");
    }
    if name.starts_with('/') {
        return Err("absolute paths are not allowed");
    }
    let components: Vec<&str> = name.split('/').collect();
    if components.len() > MAX_COMPONENTS {
        return Err("more than 4 path components");
    }
    for component in components {
        if component.is_empty() {
            return Err("empty path component");
        }
        if component.len() > MAX_COMPONENT_LEN {
            return Err("path component longer than 128 bytes");
        }
        if component.starts_with('.') {
            return Err("components may not start with '.' (no hidden files, no '..')");
        }
        if !component
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
        {
            return Err("only A-Z, a-z, 0-9, '.', '_', '-' and '/' between components are allowed");
        }
    }
    Ok(())
}

impl FileName {
    /// Validates `name` (the manifest name `capture.json` is accepted here; staging refuses it).
    pub fn new(name: impl Into<String>) -> Result<Self, StoreError> {
        let name = name.into();
        match check_file_name(&name) {
            Ok(()) => Ok(Self(name)),
            Err(reason) => Err(StoreError::InvalidFileName { name, reason }),
        }
    }

    /// The name as written, with `/` separators.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The path relative to the capture folder.
    pub fn to_relative_path(&self) -> PathBuf {
        self.0.split('/').collect()
    }

    /// The parent folders of this name, outermost first (`a/b/c.png` → `a`, `a/b`).
    pub(crate) fn parent_dirs(&self) -> Vec<&str> {
        self.0
            .match_indices('/')
            .map(|(i, _)| &self.0[..i])
            .collect()
    }

    /// A content type from the extension, `application/octet-stream` when unknown.
    pub fn guess_content_type(&self) -> &'static str {
        let ext = self
            .0
            .rsplit_once('.')
            .map(|(_, ext)| ext.to_ascii_lowercase())
            .unwrap_or_default();
        match ext.as_str() {
            "png" => "image/png",
            "tif" | "tiff" => "image/tiff",
            "jpg" | "jpeg" => "image/jpeg",
            "json" => "application/json",
            "txt" | "log" => "text/plain",
            "csv" => "text/csv",
            "ply" => "application/ply",
            "obj" => "model/obj",
            "mtl" => "model/mtl",
            "wrl" => "model/vrml",
            "gltf" => "model/gltf+json",
            "glb" => "model/gltf-binary",
            "bin" => "application/octet-stream",
            "xml" => "application/xml",
            "yml" | "yaml" => "application/yaml",
            _ => "application/octet-stream",
        }
    }
}

impl fmt::Display for FileName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for FileName {
    type Error = StoreError;
    fn try_from(s: String) -> Result<Self, StoreError> {
        Self::new(s)
    }
}

impl From<FileName> for String {
    fn from(n: FileName) -> String {
        n.0
    }
}

/// Checks a content type is a plausible `type/subtype` (printable ASCII, no spaces or controls).
pub(crate) fn check_content_type(content_type: &str) -> Result<(), StoreError> {
    let ok = content_type.len() <= 127
        && content_type
            .split_once('/')
            .is_some_and(|(a, b)| !a.is_empty() && !b.is_empty())
        && content_type
            .bytes()
            .all(|b| b.is_ascii_graphic() && b != b'"' && b != b'\\');
    if ok {
        Ok(())
    } else {
        Err(StoreError::InvalidContentType(content_type.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn good_names_are_accepted() {
        for good in [
            "depth.tiff",
            "frames/000.png",
            "truth/depth.tiff",
            "a/b/c/d.bin",
            "mesh_v2-final.ply",
            "README",
            MANIFEST_NAME,
        ] {
            assert!(FileName::new(good).is_ok(), "{good:?}");
        }
    }

    #[test]
    fn traversal_absolute_nul_and_hidden_names_are_rejected() {
        for bad in [
            "",
            "../etc/passwd",
            "frames/../../x",
            "..",
            ".",
            "/etc/passwd",
            "/abs.png",
            "a\0b",
            "a\\b",
            ".hidden",
            "frames/.hidden",
            "a//b",
            "a/",
            "a/b/c/d/e",
            "sp ace.png",
            "ü.png",
            "new\nline",
            &"x".repeat(129),
            &format!(
                "{}/{}/{}",
                "a".repeat(100),
                "b".repeat(100),
                "c".repeat(100)
            ),
        ] {
            assert!(
                matches!(FileName::new(bad), Err(StoreError::InvalidFileName { .. })),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn parents_and_paths() {
        let n = FileName::new("a/b/c.png").unwrap();
        assert_eq!(n.parent_dirs(), vec!["a", "a/b"]);
        assert_eq!(
            n.to_relative_path(),
            PathBuf::from("a").join("b").join("c.png")
        );
        assert!(FileName::new("c.png").unwrap().parent_dirs().is_empty());
    }

    #[test]
    fn content_types() {
        assert_eq!(
            FileName::new("x.PNG").unwrap().guess_content_type(),
            "image/png"
        );
        assert_eq!(
            FileName::new("depth.tiff").unwrap().guess_content_type(),
            "image/tiff"
        );
        assert_eq!(
            FileName::new("noext").unwrap().guess_content_type(),
            "application/octet-stream"
        );
        assert!(check_content_type("image/png").is_ok());
        assert!(check_content_type("image png").is_err());
        assert!(check_content_type("nope").is_err());
    }
}
