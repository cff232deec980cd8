//! The ply loader on arbitrary bytes: an error is fine, a panic, hang or crash is not.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // Loaders read files (relative URIs resolve against the file's folder): one per process.
    thread_local! {
        static PATH: std::path::PathBuf = {
            let dir = std::env::temp_dir().join(format!("matany-fuzz-ply-{}", std::process::id()));
            let _ = std::fs::create_dir_all(&dir);
            dir.join("input.ply")
        };
    }
    PATH.with(|p| {
        if std::fs::write(p, data).is_ok() {
            let _ = matany_formats::load(p, &matany_formats::LoadOptions::default());
        }
    });
});
