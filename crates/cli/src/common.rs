//! What every subcommand shares: resource-limit flags, warnings, exit codes.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};

use matany_mesh::{Limits, MeshError};

/// Resource limits on untrusted input, as flags.
#[derive(clap::Args, Clone, Debug)]
pub struct LimitArgs {
    /// Refuse input files larger than this many MiB.
    #[arg(long, value_name = "MIB", default_value_t = Limits::default().max_file_bytes >> 20)]
    pub max_file_mib: u64,
    /// Refuse meshes with more triangles than this.
    #[arg(long, value_name = "N", default_value_t = Limits::default().max_triangles)]
    pub max_triangles: u64,
    /// Refuse textures with more pixels than this (checked before decoding).
    #[arg(long, value_name = "N", default_value_t = Limits::default().max_texture_pixels)]
    pub max_texture_pixels: u64,
    /// Most memory a run may plan for, in GiB (default: half of this machine's, or of its
    /// container's limit): decoding and `paint`'s estimate are checked against it first.
    #[arg(long, value_name = "GIB", default_value_t = Limits::default().max_memory_bytes as f64 / (1u64 << 30) as f64)]
    pub max_memory: f64,
}

impl LimitArgs {
    pub fn limits(&self) -> Limits {
        Limits {
            max_file_bytes: self.max_file_mib.saturating_mul(1 << 20),
            max_triangles: self.max_triangles,
            max_vertices: Limits::default().max_vertices.max(self.max_triangles.saturating_mul(3)),
            max_texture_pixels: self.max_texture_pixels,
            // Whole MiB: a fraction of a GiB is allowed, a negative or NaN one is none.
            max_memory_bytes: ((self.max_memory.max(0.0) * 1024.0) as u64).saturating_mul(1 << 20),
            ..Limits::default()
        }
    }
}

/// An error that ends the command with exit code 2 (bad input) rather than 1.
#[derive(Debug)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// A library error as the CLI's: bad input (exit 2) keeps only its message, anything else
/// (exit 1) keeps the typed error.
fn classified<E: std::error::Error + Send + Sync + 'static>(bad: bool, e: E) -> anyhow::Error {
    if bad { anyhow::Error::new(BadInput(e.to_string())) } else { anyhow::Error::new(e) }
}

/// Converts a mesh error, keeping the bad-input classification.
pub fn mesh_error(e: MeshError) -> anyhow::Error {
    classified(e.is_bad_input(), e)
}

/// Converts a renderer error, keeping the bad-input classification.
pub fn render_error(e: matany_render::RenderError) -> anyhow::Error {
    classified(e.is_bad_input(), e)
}

/// Converts a pipeline error: a mesh, setting or model folder the user gave exits 2; a model
/// or write failing while it runs exits 1.
pub fn pipeline_error(e: matany_pipeline::PipelineError) -> anyhow::Error {
    classified(e.is_bad_input(), e)
}

/// Converts a model error: an unreadable or malformed weights or config file exits 2, a
/// tensor failure 1.
pub fn model_error(e: matany_models::ModelsError) -> anyhow::Error {
    classified(e.is_bad_input(), e)
}

/// Converts a dataset, training or evaluation error: a missing or malformed shard or asset
/// exits 2, a failure while running 1.
pub fn dataset_error(e: matany_train::dataset::DatasetError) -> anyhow::Error {
    classified(e.is_bad_input(), e)
}

/// Converts a real-asset evaluation error, keeping the bad-input classification.
pub fn fidelity_error(e: matany_eval::fidelity::FidelityError) -> anyhow::Error {
    classified(e.is_bad_input(), e)
}

/// Whether `e` ends the command with exit code 2.
pub fn is_bad_input(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.downcast_ref::<BadInput>().is_some())
}

/// Prints warnings to stderr.
#[allow(clippy::print_stderr)]
pub fn warn_all(warnings: &[String]) {
    for w in warnings {
        eprintln!("warning: {w}");
    }
}

/// What [`load_mesh`] does to a mesh after reading it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Prepare {
    /// Open pieces wound inside out turned outward (closed ones the loader turns), and the
    /// mesh normalized to the unit box: what `render`, `preview` and `convert` show.
    Turned,
    /// Only normalized: `paint`'s pipeline turns open pieces itself and reports them, and
    /// `eval` paints as `paint` does.
    Normalized,
}

/// Reads `path` within `limits`, prints its load warnings, and prepares it as `how` says.
/// The one way every command reads a mesh (`info` reports the file as it is instead).
pub fn load_mesh(path: &std::path::Path, limits: &LimitArgs, how: Prepare) -> anyhow::Result<matany_mesh::Mesh> {
    let loaded = matany_formats::load(path, &matany_formats::LoadOptions { limits: limits.limits() }).map_err(mesh_error)?;
    warn_all(&loaded.warnings);
    let mut mesh = loaded.mesh;
    if how == Prepare::Turned
        && let Some((turned, pieces)) = matany_pipeline::orient::turn_open_pieces_outward(&mesh)
    {
        warn_all(&[format!("{}: {pieces} open piece(s) wound inside out (every normal pointing in) were turned outward", path.display())]);
        mesh = turned;
    }
    mesh.normalize();
    Ok(mesh)
}

/// Writes `text` to standard output; a reader that has gone (a closed pipe: `| head`) is
/// not an error.
pub fn print_out(text: &str) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut stdout = std::io::stdout().lock();
    match stdout.write_all(text.as_bytes()).and_then(|()| stdout.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => Ok(r?),
    }
}

/// The error and its causes, each said once: a cause whose text its wrapper already
/// carries (an I/O error inside "path: error") is not repeated.
pub fn message(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

/// The signal that asked this process to stop (0: none yet).
static STOPPED_BY: AtomicI32 = AtomicI32::new(0);

/// A run ended early because a signal asked it to; nothing was written.
#[derive(Debug, thiserror::Error)]
#[error("cancelled ({}); nothing was written", signal_name(*.0))]
pub struct Interrupted(pub i32);

fn signal_name(signal: i32) -> &'static str {
    match signal {
        SIGTERM => "SIGTERM",
        SIGHUP => "SIGHUP",
        _ => "Ctrl-C",
    }
}

/// The error of a run that stopped because it was asked to (by a signal, or Ctrl-C when the
/// flag was set some other way).
pub fn interrupted() -> anyhow::Error {
    anyhow::Error::new(Interrupted(interrupted_signal()))
}

fn interrupted_signal() -> i32 {
    match STOPPED_BY.load(Ordering::Relaxed) {
        0 => SIGINT,
        s => s,
    }
}

/// A flag that SIGINT (Ctrl-C), SIGTERM (a job scheduler, `kill`, a container stopping) and
/// SIGHUP (a closed terminal) set, for the run to stop at its next check and write nothing;
/// the same signal a second time ends the process at once with 128 + its number. The
/// signals are taken on a thread of their own, where stopping needs no signal-safe code.
pub fn stop_on_signals() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    if let Ok(mut signals) = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP]) {
        let flag = stop.clone();
        std::thread::spawn(move || {
            for signal in signals.forever() {
                if flag.swap(true, Ordering::Relaxed) {
                    std::process::exit(128 + signal);
                }
                STOPPED_BY.store(signal, Ordering::Relaxed);
            }
        });
    }
    stop
}

/// The exit code and message of a failed run: 2 for bad input, 128 + the signal's number
/// when a signal stopped it (130 Ctrl-C, 143 SIGTERM), 1 for anything else.
pub fn outcome(e: &anyhow::Error) -> (u8, String) {
    let signalled = e.chain().find_map(|c| c.downcast_ref::<Interrupted>().map(|i| i.0));
    // The pipeline's own "cancelled" is the same stop, seen from inside.
    let cancelled = e.chain().any(|c| matches!(c.downcast_ref::<matany_pipeline::PipelineError>(), Some(matany_pipeline::PipelineError::Cancelled)));
    match signalled.or_else(|| cancelled.then(interrupted_signal)) {
        // Any context (a batch's "the rest run next time") comes with it.
        Some(signal) => ((128 + signal) as u8, if signalled.is_some() { message(e) } else { Interrupted(signal).to_string() }),
        None => (if is_bad_input(e) { 2 } else { 1 }, message(e)),
    }
}

/// Ends the process: 0 on success, else [`outcome`]'s code with its message.
#[allow(clippy::print_stderr)]
pub fn exit(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let (code, message) = outcome(&e);
            eprintln!("error: {message}");
            ExitCode::from(code)
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use matany_models::ModelsError;
    use matany_pipeline::PipelineError;

    #[test]
    fn an_os_error_is_said_once() {
        let io = std::io::Error::from_raw_os_error(28);
        let e = pipeline_error(PipelineError::Io { path: "out/model.glb".into(), source: io });
        let text = message(&e);
        assert_eq!(text.matches("os error 28").count(), 1, "{text}");
        assert!(text.starts_with("out/model.glb: "), "{text}");
        let e = anyhow::Error::new(std::io::Error::other("disk gone")).context("writing out/");
        assert_eq!(message(&e), "writing out/: disk gone");
    }

    /// Files and settings the user gave exit 2; tensor failures, model outputs the pipeline
    /// cannot use and failed writes exit 1 — through every layer that wraps them.
    #[test]
    fn only_bad_input_exits_2() {
        let config = || ModelsError::Config { path: "unet/config.json".into(), message: "norm_num_groups is 0".into() };
        let tensor = || candle_core::Error::Msg("shape mismatch in matmul".into());
        assert!(is_bad_input(&model_error(config())));
        assert!(!is_bad_input(&model_error(ModelsError::Candle(tensor()))));
        assert!(is_bad_input(&pipeline_error(PipelineError::Models(config()))));
        assert!(is_bad_input(&pipeline_error(PipelineError::Model("a refiner folder given as the estimator".into()))));
        assert!(is_bad_input(&pipeline_error(PipelineError::Invalid("--views 0".into()))));
        assert!(!is_bad_input(&pipeline_error(PipelineError::from(tensor()))));
        assert!(!is_bad_input(&pipeline_error(PipelineError::Runtime("decoded 32² for a 64² view".into()))));
        let io = |kind| std::io::Error::new(kind, "x");
        assert!(!is_bad_input(&pipeline_error(PipelineError::Io { path: "out/model.glb".into(), source: io(std::io::ErrorKind::StorageFull) })));
        use matany_train::dataset::DatasetError;
        assert!(is_bad_input(&dataset_error(DatasetError::Invalid("data/: no estimator-*.safetensors shards".into()))));
        assert!(is_bad_input(&dataset_error(DatasetError::Io { path: "data/".into(), source: io(std::io::ErrorKind::NotFound) })));
        assert!(!is_bad_input(&dataset_error(DatasetError::Candle(tensor()))));
        assert!(!is_bad_input(&dataset_error(DatasetError::Runtime("lock poisoned".into()))));
        let paint = |e| matany_eval::fidelity::FidelityError::Paint { asset: "a".into(), variant: "scan", source: Box::new(e) };
        assert!(is_bad_input(&fidelity_error(paint(PipelineError::Invalid("x".into())))));
        assert!(!is_bad_input(&fidelity_error(paint(PipelineError::from(tensor())))));
        // Context added on the way up keeps the classification.
        assert!(is_bad_input(&pipeline_error(PipelineError::Models(config())).context("--texture-model")));
    }
}
