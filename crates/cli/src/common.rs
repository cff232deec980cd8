//! What every subcommand shares: resource-limit flags, warnings, exit codes.

use std::process::ExitCode;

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
pub fn fidelity_error(e: matany_train::fidelity::FidelityError) -> anyhow::Error {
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

/// Ends the process: 0 on success, 2 for bad input, 1 for anything else.
#[allow(clippy::print_stderr)]
pub fn exit(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", message(&e));
            if is_bad_input(&e) { ExitCode::from(2) } else { ExitCode::from(1) }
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
        let paint = |e| matany_train::fidelity::FidelityError::Paint { asset: "a".into(), variant: "scan", source: Box::new(e) };
        assert!(is_bad_input(&fidelity_error(paint(PipelineError::Invalid("x".into())))));
        assert!(!is_bad_input(&fidelity_error(paint(PipelineError::from(tensor())))));
        // Context added on the way up keeps the classification.
        assert!(is_bad_input(&pipeline_error(PipelineError::Models(config())).context("--texture-model")));
    }
}
