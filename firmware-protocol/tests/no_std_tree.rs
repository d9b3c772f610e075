//! The crate must build for targets without `std`: it is `#![no_std]` itself, and no crate in its
//! normal dependency tree may have its `std` (or `alloc`) feature enabled. Checked with
//! `cargo tree -e normal,features`, since no bare-metal target is installed here.

// Test code: panicking on unexpected values is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

#[test]
fn no_std_or_alloc_feature_in_dependency_tree() {
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
    let output = Command::new(env!("CARGO"))
        .args(["tree", "--manifest-path", manifest, "-p", "rig-protocol"])
        .args([
            "-e",
            "normal,features",
            "--prefix",
            "none",
            "--color",
            "never",
        ])
        .output()
        .expect("cargo tree runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "cargo tree failed: {stderr}");
    let tree = String::from_utf8_lossy(&output.stdout);
    // The tree must list the dependencies we know of, or the check would pass vacuously.
    for crate_name in ["rig-protocol v", "cobs v", "crc v", "heapless v"] {
        assert!(
            tree.lines().any(|l| l.starts_with(crate_name)),
            "{crate_name} missing:\n{tree}"
        );
    }
    let offending: Vec<&str> = tree
        .lines()
        .filter(|l| l.contains("feature \"std\"") || l.contains("feature \"alloc\""))
        .collect();
    assert!(
        offending.is_empty(),
        "std/alloc features enabled: {offending:?}\n{tree}"
    );
}

#[test]
fn crate_root_declares_no_std() {
    let lib = include_str!("../src/lib.rs");
    assert!(lib.lines().any(|l| l.trim() == "#![no_std]"));
    assert!(!lib.contains("extern crate std") && !lib.contains("extern crate alloc"));
}
