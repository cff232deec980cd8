//! Where the tests find the real data that lives beside the checkout (`../shared/assets`,
//! `../shared/fixtures/official`), and what they do without it: on a fresh clone a test
//! that needs it skips with a message; with `MATANY_REQUIRE_SHARED=1` (as CI runs) a missing
//! folder fails the test instead, so a wrong path cannot quietly drop the parity and
//! real-asset coverage. With `MATANY_SHARED_LOG=FILE`, every test that found its data adds a
//! line to FILE, which CI counts.
#![allow(clippy::print_stderr)]

use std::io::Write;
use std::path::{Path, PathBuf};

/// The shared folder `rel` (e.g. "assets", "fixtures/official") beside the workspace, or the
/// directory the environment variable `var` names; None (after a message) when it is missing
/// and not required. `test` names the caller in the log.
///
/// # Panics
/// When the folder is missing and `MATANY_REQUIRE_SHARED` is set: the whole point.
pub fn shared(manifest_dir: &str, rel: &str, var: &str, test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os(var).map(PathBuf::from).unwrap_or_else(|| workspace(manifest_dir).join("../shared").join(rel));
    if dir.is_dir() {
        log(test, &dir);
        return Some(dir);
    }
    if std::env::var_os("MATANY_REQUIRE_SHARED").is_some_and(|v| v != "0") {
        panic!("{test}: {} not found and MATANY_REQUIRE_SHARED is set (put ../shared beside the checkout or set {var})", dir.display());
    }
    eprintln!("skipping {test}: {} not found (set {var})", dir.display());
    None
}

/// `../shared/assets/REL_FILE`, as [`shared`] treats its folder.
pub fn asset(manifest_dir: &str, rel_file: &str, test: &str) -> Option<PathBuf> {
    let dir = shared(manifest_dir, "assets", "MATANY_ASSETS", test)?;
    let p = dir.join(rel_file);
    if p.is_file() {
        return Some(p);
    }
    if std::env::var_os("MATANY_REQUIRE_SHARED").is_some_and(|v| v != "0") {
        panic!("{test}: {} not found and MATANY_REQUIRE_SHARED is set", p.display());
    }
    eprintln!("skipping {test}: {} not found", p.display());
    None
}

/// The workspace root from a crate's manifest directory (crates/NAME).
fn workspace(manifest_dir: &str) -> PathBuf {
    let p = Path::new(manifest_dir).join("../..");
    p.canonicalize().unwrap_or(p)
}

fn log(test: &str, dir: &Path) {
    let Some(file) = std::env::var_os("MATANY_SHARED_LOG") else { return };
    if let Ok(mut f) = std::fs::OpenOptions::new().create(true).append(true).open(file) {
        let _ = writeln!(f, "{test}\t{}", dir.display());
    }
}
