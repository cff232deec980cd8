//! Environment maps: Radiance .hdr, or OpenEXR when the first byte is odd.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&first, rest)) = data.split_first() else { return };
    let ext = if first % 2 == 0 { "hdr" } else { "exr" };
    let path = std::env::temp_dir().join(format!("matany-fuzz-hdr-{}.{ext}", std::process::id()));
    if std::fs::write(&path, rest).is_ok() {
        let _ = matany_render::env::EquirectMap::open(&path, 1 << 22);
    }
});
