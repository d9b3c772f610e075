//! Keeps the reference C in PROTOCOL.md's appendix honest: the code block is extracted, compiled
//! with the system C compiler (`cc`, which Rust's Linux linker needs anyway), and run against
//! every golden vector: decode, check the CRC, re-encode and compare bytes.

// Test code: panicking on unexpected values is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::Command;

const HARNESS: &str = r#"
#include <stdio.h>
#include <string.h>
int main(int argc, char **argv) {
    int fails = 0;
    for (int a = 1; a < argc; a++) {
        FILE *f = fopen(argv[a], "r");
        if (!f) { printf("FAIL cannot open %s\n", argv[a]); fails++; continue; }
        char line[1024]; uint8_t wire[128]; size_t n = 0;
        while (fgets(line, sizeof line, f)) {
            if (line[0] == '#') continue;
            char *p = line; unsigned v; int k;
            while (n < sizeof wire && sscanf(p, "%2x%n", &v, &k) == 1) {
                wire[n++] = (uint8_t)v; p += k; while (*p == ' ') p++;
            }
        }
        fclose(f);
        uint8_t buf[128]; memcpy(buf, wire + 1, n - 2);
        long len = cobs_decode(buf, n - 2);
        int ok = len >= 4;
        if (ok) {
            uint16_t crc = crc16(buf, (size_t)len - 2);
            ok = buf[len - 2] == (crc & 0xff) && buf[len - 1] == (crc >> 8);
        }
        uint8_t enc[140];
        size_t el = ok ? cobs_encode(buf, (size_t)len, enc) : 0;
        ok = ok && wire[0] == 0 && wire[n - 1] == 0 && el == n - 2 && memcmp(enc, wire + 1, el) == 0;
        printf("%s %s\n", ok ? "ok" : "FAIL", argv[a]);
        fails += !ok;
    }
    if (crc16((const uint8_t *)"123456789", 9) != 0x29B1) { printf("FAIL check value\n"); fails++; }
    return fails;
}
"#;

#[test]
fn protocol_md_reference_c_matches_golden_vectors() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let spec = std::fs::read_to_string(root.join("PROTOCOL.md")).unwrap();
    let start = spec.find("```c\n").expect("PROTOCOL.md has a C block") + 5;
    let end = start + spec[start..].find("```").unwrap();
    let dir = tempfile_dir();
    let source = dir.join("reference.c");
    std::fs::write(&source, format!("{}{HARNESS}", &spec[start..end])).unwrap();
    let binary = dir.join("reference");
    let compiled = Command::new("cc")
        .args(["-std=c99", "-Wall", "-Wextra", "-Werror", "-o"])
        .arg(&binary)
        .arg(&source)
        .output()
        .expect("a C compiler (cc) is installed");
    assert!(
        compiled.status.success(),
        "{}",
        String::from_utf8_lossy(&compiled.stderr)
    );
    let mut golden: Vec<PathBuf> = std::fs::read_dir(root.join("golden"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "hex"))
        .collect();
    golden.sort();
    assert!(golden.len() >= 10);
    let run = Command::new(&binary).args(&golden).output().unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}");
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("ok ")).count(),
        golden.len(),
        "{stdout}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A fresh directory under the target's temporary directory (no extra dev-dependency).
fn tempfile_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("c-reference-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
