//! `matany download ORG/NAME[@REV]`: a model repository from the Hugging Face hub into the
//! local hub cache, where `--model ORG/NAME` finds it offline — without Python. The only
//! command that uses the network.

use std::cell::{Cell, RefCell};

use anyhow::Result;
use indicatif::{HumanBytes, MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use matany_hub::{HubError, Options, Progress, RepoSpec, Snapshot};

use crate::common::BadInput;

#[derive(clap::Args)]
pub struct Args {
    /// The model repository: ORG/NAME, optionally @REVISION (a branch, tag or commit hash;
    /// main by default). The hub is HF_ENDPOINT (https://huggingface.co by default); a token
    /// for private and gated models comes from HF_TOKEN or $HF_HOME/token.
    #[arg(value_name = "ORG/NAME[@REV]")]
    repo: String,
    /// Download only the files matching this glob (repeatable; `*` matches across folders),
    /// e.g. --include 'unet/*' --include '*.json'.
    #[arg(long, value_name = "GLOB")]
    include: Vec<String>,
    /// No progress bars.
    #[arg(long, short)]
    quiet: bool,
}

/// A hub error as the CLI's: a malformed id, a repository or revision the hub does not have
/// or refuses, patterns matching nothing exit 2; the network, the server or the disk 1 (as
/// `common::classified` does for the other crates).
fn hub_error(e: HubError) -> anyhow::Error {
    if e.is_bad_input() { anyhow::Error::new(BadInput(e.to_string())) } else { anyhow::Error::new(e) }
}

fn bad(message: String) -> anyhow::Error {
    anyhow::Error::new(BadInput(message))
}

/// huggingface_hub's reading of a boolean variable.
fn env_flag(key: &str) -> bool {
    std::env::var(key).is_ok_and(|v| matches!(v.trim().to_ascii_lowercase().as_str(), "1" | "on" | "yes" | "true"))
}

#[allow(clippy::print_stderr, clippy::print_stdout)]
pub fn run(args: Args) -> Result<()> {
    let spec: RepoSpec = args.repo.parse().map_err(hub_error)?;
    let snap = fetch(&spec, args.include, args.quiet)?;
    let cached = if snap.cached_files > 0 { format!(", {} already in the cache", snap.cached_files) } else { String::new() };
    eprintln!(
        "downloaded {} at commit {} ({} files, {} fetched{cached}) into {}",
        spec.id(),
        snap.commit,
        snap.files.len(),
        HumanBytes(snap.fetched_bytes),
        snap.path.display()
    );
    let model = if spec.has_revision() { spec.to_string() } else { spec.id() };
    eprintln!("`--model {model}` now finds it offline");
    // The snapshot folder alone on stdout, for scripts.
    println!("{}", snap.path.display());
    Ok(())
}

/// Downloads `spec` (the files matching `include`, or all) into the cache `--model` reads,
/// with progress bars on stderr unless `quiet`. Settings come from the environment as
/// huggingface_hub reads them; `HF_HUB_OFFLINE` refuses. (What a `paint --download` would
/// call before resolving its models again.)
pub fn fetch(spec: &RepoSpec, include: Vec<String>, quiet: bool) -> Result<Snapshot> {
    if env_flag("HF_HUB_OFFLINE") {
        return Err(bad(format!("HF_HUB_OFFLINE is set: unset it to download {spec}")));
    }
    let mut options = Options::from_env().map_err(hub_error)?;
    // The folder `--model` reads, whatever this crate's own lookup would say.
    options.cache_dir = matany_hub::default_cache_dir().ok_or_else(|| bad("no Hugging Face cache folder is known: set HF_HOME".into()))?;
    options.include = include;
    let bars = Bars::new(quiet);
    let result = matany_hub::download(spec, &options, &bars);
    bars.total.finish_and_clear();
    result.map_err(hub_error)
}

/// An overall bar (bytes of all files) under a bar for the file being fetched.
struct Bars {
    multi: MultiProgress,
    total: ProgressBar,
    file: RefCell<Option<ProgressBar>>,
    files: Cell<usize>,
    done: Cell<usize>,
}

fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar())
}

impl Bars {
    fn new(quiet: bool) -> Self {
        let multi = if quiet { MultiProgress::with_draw_target(ProgressDrawTarget::hidden()) } else { MultiProgress::new() };
        let total = multi.add(ProgressBar::new(0));
        total.set_style(style("{msg:>12} {bar:30} {bytes}/{total_bytes} {binary_bytes_per_sec} eta {eta}"));
        total.set_message("listing");
        Bars { multi, total, file: RefCell::new(None), files: Cell::new(0), done: Cell::new(0) }
    }

    fn count(&self) {
        self.total.set_message(format!("{}/{} files", self.done.get(), self.files.get()));
    }
}

impl Progress for Bars {
    fn listed(&self, files: usize, total_bytes: u64) {
        self.files.set(files);
        self.total.set_length(total_bytes);
        self.count();
    }

    fn file_started(&self, path: &str, total: Option<u64>) {
        let bar = self.multi.insert_before(&self.total, ProgressBar::new(total.unwrap_or(0)));
        bar.set_style(style("{wide_msg} {bar:30} {bytes}/{total_bytes}"));
        bar.set_message(path.to_string());
        *self.file.borrow_mut() = Some(bar);
    }

    fn resumed(&self, _path: &str, offset: u64) {
        if let Some(bar) = self.file.borrow().as_ref() {
            // Bytes from an earlier call count as done; after a retry within this call they
            // were counted as they arrived.
            self.total.inc(offset.saturating_sub(bar.position()));
            bar.set_position(offset);
        }
    }

    fn advanced(&self, bytes: u64) {
        if let Some(bar) = self.file.borrow().as_ref() {
            bar.inc(bytes);
        }
        self.total.inc(bytes);
    }

    fn retrying(&self, path: &str, error: &str) {
        let _ = self.multi.println(format!("{path}: {error}; resuming"));
    }

    fn file_done(&self, _path: &str) {
        if let Some(bar) = self.file.borrow_mut().take() {
            bar.finish_and_clear();
        }
        self.done.set(self.done.get() + 1);
        self.count();
    }

    fn file_cached(&self, _path: &str, size: Option<u64>) {
        // Found in the cache only once the hub named it: its bar, if started, goes.
        if let Some(bar) = self.file.borrow_mut().take() {
            bar.finish_and_clear();
        }
        self.total.inc(size.unwrap_or(0));
        self.done.set(self.done.get() + 1);
        self.count();
    }
}
