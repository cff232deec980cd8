//! The output folder: `model.glb`, the maps as PNGs, `preview.png` and `report.json`, written
//! together or not at all (staged in a hidden sibling folder, then renamed into place).

use std::path::{Path, PathBuf};

use matany_formats::export::{ExportOptions, write_glb};
use matany_render::{Encoding, Image};

use crate::error::PipelineError;
use crate::paint::Painted;

/// One channel of `img` as a grey image.
fn channel(img: &Image, c: usize) -> Image {
    let mut out = img.clone();
    for p in &mut out.pixels {
        *p = [p[c], p[c], p[c], 1.0];
    }
    out
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PipelineError + '_ {
    move |source| PipelineError::Io { path: path.to_path_buf(), source }
}

/// Whether `dir` can be an output folder: absent, empty, or an earlier matany output (has
/// `report.json`). Anything else is the user's argument at fault (exit 2), and is best
/// known before painting.
pub fn check_output_dir(dir: &Path) -> Result<(), PipelineError> {
    let refused = || PipelineError::Invalid(format!("{}: exists and is not a matany output folder; choose another -o", dir.display()));
    if dir.exists() {
        if !dir.is_dir() {
            return Err(refused());
        }
        let empty = std::fs::read_dir(dir).map_err(|e| output_fault(dir, dir, e))?.next().is_none();
        if !empty && !dir.join("report.json").is_file() {
            return Err(refused());
        }
    }
    Ok(())
}

/// A failed write into the staging folder, named by the user's `-o` rather than the hidden
/// folder it happened in: the OS error kept (its kind and text), said once.
fn named_by_output(e: PipelineError, dir: &Path) -> PipelineError {
    let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(&e);
    while let Some(c) = cause {
        if let Some(os) = c.downcast_ref::<std::io::Error>() {
            return PipelineError::Io { path: dir.to_path_buf(), source: std::io::Error::new(os.kind(), os.to_string()) };
        }
        cause = c.source();
    }
    e
}

/// A claim on an output folder for one run: `.NAME.lock` beside it, made with
/// create-new so that of two runs into the same `-o` the second is refused (exit 2) instead
/// of silently replacing the first's output. Released when dropped; a lock left by a run
/// that no longer exists (killed, crashed) is taken over.
#[derive(Debug)]
pub struct OutputLock {
    path: PathBuf,
}

impl OutputLock {
    /// Claims `dir` for this process.
    pub fn claim(dir: &Path) -> Result<OutputLock, PipelineError> {
        let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("out");
        let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        std::fs::create_dir_all(&parent).map_err(|e| output_fault(dir, &parent, e))?;
        let path = parent.join(format!(".{name}.lock"));
        for _ in 0..2 {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut f) => {
                    use std::io::Write as _;
                    f.write_all(std::process::id().to_string().as_bytes()).map_err(io(&path))?;
                    return Ok(OutputLock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = std::fs::read_to_string(&path).ok().and_then(|t| t.trim().parse::<u32>().ok());
                    match holder {
                        Some(pid) if process_exists(pid) => {
                            return Err(PipelineError::Invalid(format!(
                                "{}: another matany run (process {pid}) is writing this output folder; wait for it or choose another -o (if no run is, remove {})",
                                dir.display(),
                                path.display()
                            )));
                        }
                        // Made a moment ago and its process id not yet written: a run
                        // that is starting.
                        None if std::fs::metadata(&path).and_then(|m| m.modified()).is_ok_and(|t| t.elapsed().is_ok_and(|e| e.as_secs() < 10)) => {
                            return Err(PipelineError::Invalid(format!(
                                "{}: another matany run is starting to write this output folder; choose another -o",
                                dir.display()
                            )));
                        }
                        // The run that made it is gone: the claim is stale.
                        _ => {
                            let _ = std::fs::remove_file(&path);
                        }
                    }
                }
                Err(e) => return Err(output_fault(dir, &parent, e)),
            }
        }
        Err(PipelineError::Invalid(format!("{}: could not claim the output folder (remove {})", dir.display(), path.display())))
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Whether process `pid` is running (Linux: `/proc/PID`). Where that cannot be known, a
/// lock is taken as held: refusing wrongly costs the user a rerun, replacing wrongly a run.
fn process_exists(pid: u32) -> bool {
    if Path::new("/proc/self").exists() { Path::new(&format!("/proc/{pid}")).exists() } else { true }
}

/// An error making the output folder: a folder the user may not write to is their argument
/// at fault (exit 2), anything else (a full disk, a read-only file system) a fault while
/// running; either way named by the user's `-o`.
fn output_fault(dir: &Path, at: &Path, e: std::io::Error) -> PipelineError {
    if e.kind() == std::io::ErrorKind::PermissionDenied {
        PipelineError::Invalid(format!("{}: cannot write into {} (permission denied); choose another -o", dir.display(), at.display()))
    } else {
        PipelineError::Io { path: dir.to_path_buf(), source: e }
    }
}

/// Writes the output folder `dir`: every file lands in a staging folder first and the folder
/// is renamed into place at the end, so an interrupted run leaves nothing half-written. An
/// existing `dir` is replaced only if it is empty or an earlier matany output (has
/// `report.json`); `export` says how model.glb is laid out. Returns the final paths.
pub fn write_outputs(
    painted: &Painted,
    dir: &Path,
    preview: &Image,
    report: &serde_json::Value,
    export: &ExportOptions,
) -> Result<Vec<PathBuf>, PipelineError> {
    check_output_dir(dir)?;
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("out").to_string();
    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    std::fs::create_dir_all(&parent).map_err(|e| output_fault(dir, &parent, e))?;
    let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(io(&staging))?;
    }
    std::fs::create_dir(&staging).map_err(|e| output_fault(dir, &parent, e))?;
    let result = (|| -> Result<Vec<String>, PipelineError> {
        let mut files = vec!["model.glb".to_string()];
        write_glb(&painted.mesh, &staging.join("model.glb"), export)?;
        // Albedo is already sRGB-encoded; the other maps are linear: none goes through a curve.
        // Each is encoded straight from the painted image, and the single channels are made
        // one at a time: at 4096² each is a 256 MB float image.
        use std::borrow::Cow;
        let map = |file: &str| -> Cow<'_, Image> {
            match file {
                "roughness.png" => Cow::Owned(channel(&painted.rm, 1)),
                "metallic.png" => Cow::Owned(channel(&painted.rm, 2)),
                "bump.png" => Cow::Borrowed(&painted.bump),
                "rm.png" => Cow::Borrowed(&painted.rm),
                _ => Cow::Borrowed(&painted.albedo),
            }
        };
        for file in ["albedo.png", "roughness.png", "metallic.png", "bump.png", "rm.png"] {
            map(file).save_opaque(&staging.join(file), false)?;
            files.push(file.to_string());
        }
        preview.save(&staging.join("preview.png"), Encoding::Srgb8)?;
        files.push("preview.png".to_string());
        let text = serde_json::to_string_pretty(report).map_err(|e| PipelineError::Invalid(e.to_string()))?;
        std::fs::write(staging.join("report.json"), text).map_err(io(&staging))?;
        files.push("report.json".into());
        Ok(files)
    })();
    let files = match result {
        Ok(f) => f,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(named_by_output(e, dir));
        }
    };
    if dir.exists() {
        let old = parent.join(format!(".{name}.old-{}", std::process::id()));
        std::fs::rename(dir, &old).map_err(io(dir))?;
        std::fs::rename(&staging, dir).map_err(io(dir))?;
        let _ = std::fs::remove_dir_all(&old);
    } else {
        std::fs::rename(&staging, dir).map_err(io(dir))?;
    }
    Ok(files.into_iter().map(|f| dir.join(f)).collect())
}
