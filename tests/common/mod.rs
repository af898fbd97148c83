//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// `../shared/data` next to the repository (or `$HOUGHLO_SHARED_DATA`). Tests that need it
/// call this: when it is absent they print why and skip, unless `HOUGHLO_REQUIRE_DATA=1`
/// (set by `.ci/run`), where a missing folder fails the test.
pub fn shared_data() -> Option<PathBuf> {
    let dir = std::env::var_os("HOUGHLO_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    if dir.is_dir() {
        return Some(dir);
    }
    if std::env::var("HOUGHLO_REQUIRE_DATA").is_ok_and(|v| v == "1") {
        panic!(
            "{} is missing and HOUGHLO_REQUIRE_DATA=1: this test needs the shared data",
            dir.display()
        );
    }
    eprintln!("SKIP: {} not found (shared data absent)", dir.display());
    None
}

/// Path of the built `houghlo` binary, for tests that run it as a process (it is built with
/// the `cli` feature only).
#[cfg(feature = "cli")]
pub fn houghlo_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_houghlo"))
}
