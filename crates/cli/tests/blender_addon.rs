//! The Blender add-on end to end: `matany blender-addon` writes the zip, Debian's Blender
//! installs it headless and paints through this build's `matany`
//! (integrations/blender/tests/test_addon.py holds the checks). Skipped when Blender is not
//! installed, unless MATANY_REQUIRE_BLENDER is set (CI sets it).
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::path::Path;
use std::process::Command;

#[test]
fn the_blender_add_on_installs_from_its_zip_and_paints_the_original_objects() {
    let d = tempfile::tempdir().unwrap();
    let zip = d.path().join("matany-blender.zip");
    let o = Command::new(env!("CARGO_BIN_EXE_matany")).args(["blender-addon", "-o"]).arg(&zip).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    if Command::new("blender").arg("--version").output().is_err() {
        assert!(std::env::var_os("MATANY_REQUIRE_BLENDER").is_none(), "Blender required but not runnable");
        eprintln!("skipping the Blender add-on test: `blender` is not installed");
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../integrations/blender/tests/test_addon.py");
    // Blender keeps installed add-ons in its user folder: a fresh one per run.
    let config = d.path().join("blender-config");
    let mut cmd = Command::new("blender");
    cmd.env("BLENDER_USER_CONFIG", &config).env("BLENDER_USER_SCRIPTS", config.join("scripts"));
    cmd.args(["-b", "--factory-startup", "--python-exit-code", "1", "--python"]).arg(&script).arg("--");
    cmd.arg(&zip).arg(env!("CARGO_BIN_EXE_matany")).arg(d.path().join("work"));
    if let Some(asset) = matany_testdata::asset(env!("CARGO_MANIFEST_DIR"), "WaterBottle/WaterBottle.gltf", "matany blender add-on: a textured asset") {
        cmd.arg(asset);
    }
    let o = cmd.output().unwrap();
    let log = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "the add-on test failed in Blender:\n{log}");
    for step in ["cancel: ok", "barrel: ok", "bad input reported"] {
        assert!(log.contains(step), "{step} missing:\n{log}");
    }
}
