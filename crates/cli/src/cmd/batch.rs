//! `matany batch`: `paint` (or `dataset`) over a manifest or a folder, one output folder per
//! item, resumable and shardable, so that the same command runs as a Slurm job array or a
//! Kubernetes Indexed Job.
//!
//! Items run inside this process (threads, not child processes): a SIGKILL then ends every
//! item at once and leaves nothing running behind it. Each item writes into a staging folder
//! that is renamed into place when it succeeds; its status (done, or failed with the error) is
//! written after that, atomically. A re-run skips done items, re-runs items that have no
//! status (they were interrupted) and retries failed ones only with `--retry-failed`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;

use crate::common::BadInput;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Job {
    /// `matany paint` per item (manifest fields: mesh, prompt, args).
    Paint,
    /// `matany dataset` per item (manifest field: args, e.g. ["--objects", "100", "--seed", "3"]).
    Dataset,
}

#[derive(clap::Args)]
pub struct Args {
    /// A JSON-lines manifest ({"id": …, "mesh": …, "prompt": …, "args": […]} per line; mesh
    /// paths relative to the manifest's folder) or a folder of meshes (.obj .gltf .glb .ply).
    input: PathBuf,
    /// Output folder: one folder per item, statuses in .matany-batch/.
    #[arg(short, long)]
    output: PathBuf,
    /// What to run per item.
    #[arg(long, value_enum, default_value = "paint")]
    job: Job,
    /// This machine's share: I/N (items i with i mod N = I), or "auto": Slurm's
    /// SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT, else Kubernetes' JOB_COMPLETION_INDEX with
    /// --shards, else everything.
    #[arg(long, default_value = "auto")]
    shard: String,
    /// Shard count for a Kubernetes Indexed Job (its `completions`).
    #[arg(long)]
    shards: Option<usize>,
    /// Items run at once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    jobs: u64,
    /// Run items that failed before again.
    #[arg(long)]
    retry_failed: bool,
    /// Give up on an item after this many seconds (0: never).
    #[arg(long, default_value_t = 0)]
    timeout_s: u64,
    /// Stop the running items when this process's resident memory passes this many MiB (0:
    /// no guard); they are marked failed and can be retried with fewer --jobs.
    #[arg(long, default_value_t = 0)]
    max_memory_mib: u64,
    /// Arguments given to every item after its own (e.g. -- --views 10 --uv-size 2048).
    #[arg(last = true)]
    extra: Vec<String>,
}

/// One unit of work.
#[derive(Clone, Debug)]
struct Item {
    id: String,
    /// Arguments of the subcommand, without -o.
    args: Vec<String>,
}

/// What is recorded per item.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Status {
    state: String,
    #[serde(default)]
    error: Option<String>,
    #[serde(default)]
    seconds: f64,
}

const MESH_EXTENSIONS: [&str; 4] = ["obj", "gltf", "glb", "ply"];

fn bad(m: String) -> anyhow::Error {
    anyhow::Error::new(BadInput(m))
}

/// Ids name folders: keep them to a safe alphabet.
fn valid_id(id: &str) -> bool {
    !id.is_empty() && id.len() <= 200 && !id.starts_with('.') && id.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
}

/// Mesh files under `dir`, recursively (libraries keep one folder per asset), sorted, with
/// their path relative to `dir`. Hidden folders are skipped, and so is anything deeper than
/// 16 levels (a symlink loop, not a library).
fn mesh_files(dir: &Path, rel: &Path, depth: u32, out: &mut Vec<(PathBuf, PathBuf)>) -> Result<()> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))?.flatten().map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        let name = p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        if name.starts_with('.') {
            continue;
        }
        if p.is_dir() {
            if depth < 16 {
                mesh_files(&p, &rel.join(&name), depth + 1, out)?;
            }
        } else if p.is_file() && p.extension().and_then(|e| e.to_str()).is_some_and(|e| MESH_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str())) {
            out.push((p.clone(), rel.join(&name)));
        }
    }
    Ok(())
}

/// Items for every mesh under `dir`, ids from the path relative to it (folders joined by
/// "_", so "barrels/oak/model.glb" is `barrels_oak_model`; a mesh directly in `dir` is its
/// stem as before). Textures, buffers and MTL files are not meshes and never become items.
fn items_from_folder(dir: &Path) -> Result<Vec<Item>> {
    let mut files = Vec::new();
    mesh_files(dir, Path::new(""), 0, &mut files)?;
    let mut seen = BTreeSet::new();
    let mut items = Vec::new();
    let safe = |s: &str| -> String { s.chars().map(|c| if c.is_ascii_alphanumeric() || "-_".contains(c) { c } else { '_' }).collect() };
    for (f, rel) in files {
        let stem = f.file_stem().map(|s| safe(&s.to_string_lossy())).unwrap_or_default();
        let folders: Vec<String> = rel.parent().map(|p| p.iter().map(|c| safe(&c.to_string_lossy())).collect()).unwrap_or_default();
        let base = if folders.is_empty() { stem } else { format!("{}_{stem}", folders.join("_")) };
        // model.obj and model.glb both become items: the second keeps its extension.
        let ext = f.extension().map(|e| e.to_string_lossy().to_string()).unwrap_or_default();
        let id = if seen.contains(&base) { format!("{base}_{ext}") } else { base };
        seen.insert(id.clone());
        items.push(Item { id, args: vec![f.display().to_string()] });
    }
    Ok(items)
}

fn items_from_manifest(path: &Path, job: Job) -> Result<Vec<Item>> {
    let text = std::fs::read_to_string(path).map_err(|e| bad(format!("{}: {e}", path.display())))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let mut items = Vec::new();
    let mut ids = BTreeSet::new();
    for (n, line) in text.lines().enumerate() {
        let at = || format!("{}:{}", path.display(), n + 1);
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| bad(format!("{}: {e}", at())))?;
        let id = v["id"].as_str().ok_or_else(|| bad(format!("{}: needs a string \"id\"", at())))?.to_string();
        if !valid_id(&id) {
            return Err(bad(format!("{}: id {id:?} must be letters, digits, '-', '_' or '.' and not start with '.'", at())));
        }
        if !ids.insert(id.clone()) {
            return Err(bad(format!("{}: id {id:?} appears twice", at())));
        }
        let mut args = Vec::new();
        if job == Job::Paint {
            let mesh = v["mesh"].as_str().ok_or_else(|| bad(format!("{}: needs a string \"mesh\"", at())))?;
            args.push(base.join(mesh).display().to_string());
            if let Some(p) = v["prompt"].as_str() {
                args.extend(["--prompt".to_string(), p.to_string()]);
            }
        }
        match &v["args"] {
            serde_json::Value::Null => {}
            serde_json::Value::Array(a) => {
                for x in a {
                    args.push(x.as_str().ok_or_else(|| bad(format!("{}: \"args\" must be strings", at())))?.to_string());
                }
            }
            _ => return Err(bad(format!("{}: \"args\" must be a list of strings", at()))),
        }
        items.push(Item { id, args });
    }
    Ok(items)
}

/// (index, count) of this machine's shard.
fn shard(spec: &str, shards: Option<usize>) -> Result<(usize, usize)> {
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.trim().parse::<usize>().ok());
    let (i, n) = if spec == "auto" {
        match (env("SLURM_ARRAY_TASK_ID"), env("SLURM_ARRAY_TASK_COUNT"), env("JOB_COMPLETION_INDEX")) {
            (Some(id), Some(count), _) => (id - env("SLURM_ARRAY_TASK_MIN").unwrap_or(0).min(id), count),
            (_, _, Some(index)) => (index, shards.ok_or_else(|| bad("JOB_COMPLETION_INDEX is set: give the Indexed Job's completions as --shards N".into()))?),
            _ => (0, 1),
        }
    } else {
        let (a, b) = spec.split_once('/').ok_or_else(|| bad(format!("--shard {spec}: expected I/N or auto")))?;
        (
            a.trim().parse().map_err(|_| bad(format!("--shard {spec}: I is not a number")))?,
            b.trim().parse().map_err(|_| bad(format!("--shard {spec}: N is not a number")))?,
        )
    };
    if n == 0 || i >= n {
        return Err(bad(format!("shard {i}/{n}: needs 0 ≤ I < N")));
    }
    Ok((i, n))
}

fn status_path(out: &Path, id: &str) -> PathBuf {
    out.join(".matany-batch").join(format!("{id}.json"))
}

fn read_status(out: &Path, id: &str) -> Option<Status> {
    serde_json::from_str(&std::fs::read_to_string(status_path(out, id)).ok()?).ok()
}

fn write_status(out: &Path, id: &str, s: &Status) -> Result<()> {
    let p = status_path(out, id);
    let bytes = serde_json::to_vec_pretty(s)?;
    matany_mesh::files::write_atomic(&p, &bytes).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
}

/// This process's resident memory in bytes (Linux).
fn resident_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse::<u64>().ok().map(|kb| kb * 1024)
}

/// The subcommand's arguments as clap sees them, with `-o` pointing at `out`.
fn run_item(job: Job, item: &Item, extra: &[String], out: &Path, stop: Arc<AtomicBool>) -> Result<()> {
    let mut argv: Vec<String> = vec![format!("matany {}", if job == Job::Paint { "paint" } else { "dataset" })];
    argv.extend(item.args.iter().cloned());
    argv.extend(extra.iter().cloned());
    argv.extend(["-o".to_string(), out.display().to_string()]);
    match job {
        Job::Paint => {
            #[derive(Parser)]
            struct P {
                #[command(flatten)]
                a: crate::cmd::paint::Args,
            }
            let p = P::try_parse_from(&argv).map_err(|e| bad(format!("item arguments: {}", e.to_string().lines().next().unwrap_or(""))))?;
            crate::cmd::paint::run_with(p.a, stop, true)
        }
        Job::Dataset => {
            #[derive(Parser)]
            struct D {
                #[command(flatten)]
                a: crate::cmd::dataset::Args,
            }
            let d = D::try_parse_from(&argv).map_err(|e| bad(format!("item arguments: {}", e.to_string().lines().next().unwrap_or(""))))?;
            crate::cmd::dataset::run_with(d.a, &stop, true)
        }
    }
}

/// Removes what an interrupted run of `id` left: its staging folders.
fn clear_leftovers(out: &Path, id: &str) {
    // Ours (.ID.partial) and paint's own staging inside it (..ID.partial.partial-PID).
    let prefixes = [format!(".{id}.partial"), format!("..{id}.partial")];
    if let Ok(rd) = std::fs::read_dir(out) {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if prefixes.iter().any(|p| name == *p || name.starts_with(&format!("{p}-")) || name.starts_with(&format!("{p}."))) {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
}

/// Runs one item: staging folder → final folder, then the status.
fn process(job: Job, item: &Item, extra: &[String], out: &Path, stop: Arc<AtomicBool>, timeout: Option<Duration>) -> Status {
    let t0 = Instant::now();
    clear_leftovers(out, &item.id);
    let staging = out.join(format!(".{}.partial", item.id));
    let watchdog_stop = stop.clone();
    let done = Arc::new(AtomicBool::new(false));
    let done2 = done.clone();
    let timed_out = Arc::new(AtomicBool::new(false));
    let timed_out2 = timed_out.clone();
    let watchdog = timeout.map(|limit| {
        std::thread::spawn(move || {
            while !done2.load(Ordering::Relaxed) {
                if t0.elapsed() > limit {
                    timed_out2.store(true, Ordering::Relaxed);
                    watchdog_stop.store(true, Ordering::Relaxed);
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    });
    // A panic is a bug, but it must fail this item only.
    // On a worker of rayon's pool, as `main` runs the other commands.
    let result =
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| matany_kernels::pool::on_pool(|| run_item(job, item, extra, &staging, stop.clone()))))
            .unwrap_or_else(|p| {
                Err(anyhow::anyhow!(
                    "internal error: {}",
                    p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default()
                ))
            });
    done.store(true, Ordering::Relaxed);
    if let Some(w) = watchdog {
        let _ = w.join();
    }
    let finish = |r: Result<()>| -> Result<()> {
        r?;
        let target = out.join(&item.id);
        if target.exists() {
            // A run killed between its rename and its status left this: it is ours.
            std::fs::remove_dir_all(&target).with_context(|| format!("replacing {}", target.display()))?;
        }
        std::fs::rename(&staging, &target).with_context(|| format!("moving {} into place", staging.display()))
    };
    let seconds = t0.elapsed().as_secs_f64();
    match finish(result) {
        Ok(()) => Status { state: "done".into(), error: None, seconds },
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            let error = if timed_out.load(Ordering::Relaxed) {
                format!("timed out after {} s", timeout.map_or(0, |t| t.as_secs()))
            } else if stop.load(Ordering::Relaxed) {
                format!("stopped ({})", crate::common::message(&e))
            } else {
                crate::common::message(&e)
            };
            Status { state: "failed".into(), error: Some(error), seconds }
        }
    }
}

/// The items `args.input` names: every mesh of a folder, or a manifest's lines.
fn discover(args: &Args) -> Result<Vec<Item>> {
    if args.input.is_dir() {
        if args.job != Job::Paint {
            return Err(bad(format!("{}: a folder of meshes is a paint batch; --job dataset needs a manifest", args.input.display())));
        }
        items_from_folder(&args.input)
    } else {
        items_from_manifest(&args.input, args.job)
    }
}

/// A shard's items after what earlier runs recorded: those to run, and the counts skipped.
struct Pending {
    todo: Vec<Item>,
    done_before: usize,
    failed_before: usize,
}

/// Skips what is settled: done items whose folder is still there, and failed ones unless
/// they are to be retried.
fn pending(mine: &[Item], output: &Path, retry_failed: bool) -> Pending {
    let mut todo = Vec::new();
    let (mut done_before, mut failed_before) = (0, 0);
    for it in mine {
        match read_status(output, &it.id) {
            Some(s) if s.state == "done" && output.join(&it.id).is_dir() => done_before += 1,
            Some(s) if s.state == "failed" && !retry_failed => failed_before += 1,
            _ => todo.push(it.clone()),
        }
    }
    Pending { todo, done_before, failed_before }
}

/// Sets the stop flag of every running item while resident memory is over `limit` bytes,
/// until `all_done`.
fn guard_memory(limit: u64, running: &Mutex<Vec<Arc<AtomicBool>>>, all_done: &AtomicBool) {
    while !all_done.load(Ordering::Relaxed) {
        if resident_bytes().is_some_and(|r| r > limit) {
            for s in running.lock().map(|g| g.clone()).unwrap_or_default() {
                s.store(true, Ordering::Relaxed);
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// What the worker threads share: the queue, the running items' stop flags, the outcomes.
struct Workers<'a> {
    args: &'a Args,
    todo: Vec<Item>,
    timeout: Option<Duration>,
    /// Set by Ctrl-C.
    stop_all: Arc<AtomicBool>,
    /// The next item to take.
    next: AtomicUsize,
    finished: AtomicUsize,
    running: Mutex<Vec<Arc<AtomicBool>>>,
    outcomes: Mutex<Vec<(String, Status)>>,
}

impl Workers<'_> {
    /// Runs the items on `--jobs` threads, with the memory guard beside them when asked for.
    fn run_all(&self) {
        let all_done = AtomicBool::new(false);
        std::thread::scope(|scope| {
            if self.args.max_memory_mib > 0 {
                let limit = self.args.max_memory_mib << 20;
                let (running, all_done) = (&self.running, &all_done);
                scope.spawn(move || guard_memory(limit, running, all_done));
            }
            let workers: Vec<_> = (0..self.args.jobs.min(self.todo.len().max(1) as u64)).map(|_| scope.spawn(|| self.work())).collect();
            for w in workers {
                let _ = w.join();
            }
            all_done.store(true, Ordering::Relaxed);
        });
    }

    /// One worker: takes items until none are left or Ctrl-C.
    fn work(&self) {
        loop {
            let k = self.next.fetch_add(1, Ordering::Relaxed);
            if k >= self.todo.len() || self.stop_all.load(Ordering::Relaxed) {
                break;
            }
            let item = &self.todo[k];
            let status = self.run_one(item);
            self.record(item, status);
        }
    }

    /// Runs one item under a stop flag of its own, which the memory guard can set.
    fn run_one(&self, item: &Item) -> Status {
        let args = self.args;
        let stop = Arc::new(AtomicBool::new(false));
        if let Ok(mut r) = self.running.lock() {
            r.push(stop.clone());
        }
        // Ctrl-C stops the running items too.
        let relay_stop = stop.clone();
        let relay_done = Arc::new(AtomicBool::new(false));
        let relay = {
            let (all, done) = (self.stop_all.clone(), relay_done.clone());
            std::thread::spawn(move || {
                while !done.load(Ordering::Relaxed) {
                    if all.load(Ordering::Relaxed) {
                        relay_stop.store(true, Ordering::Relaxed);
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        };
        let mut status = process(args.job, item, &args.extra, &args.output, stop.clone(), self.timeout);
        relay_done.store(true, Ordering::Relaxed);
        let _ = relay.join();
        if let Ok(mut r) = self.running.lock() {
            r.retain(|s| !Arc::ptr_eq(s, &stop));
        }
        if stop.load(Ordering::Relaxed)
            && status.state == "failed"
            && status.error.as_deref().is_some_and(|e| e.starts_with("stopped"))
            && args.max_memory_mib > 0
            && !self.stop_all.load(Ordering::Relaxed)
        {
            status.error = Some(format!("memory guard: resident memory passed {} MiB", args.max_memory_mib));
        }
        status
    }

    /// Writes an item's status, reports it and keeps it for the summary.
    #[allow(clippy::print_stderr)]
    fn record(&self, item: &Item, status: Status) {
        // Interrupted by Ctrl-C: no status, so the next run does it again.
        if !self.stop_all.load(Ordering::Relaxed)
            && let Err(e) = write_status(&self.args.output, &item.id, &status)
        {
            eprintln!("{}: could not record its status: {}", item.id, crate::common::message(&e));
        }
        let n = self.finished.fetch_add(1, Ordering::Relaxed) + 1;
        match &status.error {
            None => eprintln!("[{n}/{}] {}: done in {:.1} s", self.todo.len(), item.id, status.seconds),
            Some(e) => eprintln!("[{n}/{}] {}: failed: {e}", self.todo.len(), item.id),
        }
        if let Ok(mut o) = self.outcomes.lock() {
            o.push((item.id.clone(), status));
        }
    }
}

/// Writes summary-I-of-N.json and says how the shard went: an error when any item failed,
/// now or in an earlier run, so that the job is marked failed.
#[allow(clippy::print_stderr)]
fn summarize(
    output: &Path,
    (index, count): (usize, usize),
    items: usize,
    done_before: usize,
    failed_before: usize,
    outcomes: &[(String, Status)],
) -> Result<()> {
    let failed: Vec<&(String, Status)> = outcomes.iter().filter(|(_, s)| s.state != "done").collect();
    let summary = serde_json::json!({
        "shard": [index, count],
        "items": items,
        "done_before": done_before,
        "failed_before": failed_before,
        "ran": outcomes.len(),
        "done": outcomes.len() - failed.len(),
        "failed": failed.iter().map(|(id, s)| serde_json::json!({ "id": id, "error": s.error })).collect::<Vec<_>>(),
    });
    let summary_path = output.join(format!("summary-{index}-of-{count}.json"));
    matany_mesh::files::write_atomic(&summary_path, &serde_json::to_vec_pretty(&summary)?).map_err(|e| anyhow::anyhow!("{}: {e}", summary_path.display()))?;
    eprintln!(
        "shard {index}/{count}: {} done now, {} failed, {} done before; summary in {}",
        outcomes.len() - failed.len(),
        failed.len(),
        done_before,
        summary_path.display()
    );
    if failed.is_empty() && failed_before == 0 {
        Ok(())
    } else {
        Err(anyhow::anyhow!("{} items failed (see {})", failed.len() + failed_before, summary_path.display()))
    }
}

#[allow(clippy::print_stderr)]
pub fn run(args: Args) -> Result<()> {
    let items = discover(&args)?;
    let (index, count) = shard(&args.shard, args.shards)?;
    let mine: Vec<Item> = items.into_iter().enumerate().filter(|(i, _)| i % count == index).map(|(_, it)| it).collect();
    std::fs::create_dir_all(args.output.join(".matany-batch")).with_context(|| format!("creating {}", args.output.display()))?;
    let Pending { todo, done_before, failed_before } = pending(&mine, &args.output, args.retry_failed);
    eprintln!(
        "shard {index}/{count}: {} items — {} done already, {} failed before (--retry-failed), {} to run",
        mine.len(),
        done_before,
        failed_before,
        todo.len()
    );
    let workers = Workers {
        args: &args,
        todo,
        timeout: (args.timeout_s > 0).then(|| Duration::from_secs(args.timeout_s)),
        stop_all: crate::common::stop_on_signals(),
        next: AtomicUsize::new(0),
        finished: AtomicUsize::new(0),
        running: Mutex::new(Vec::new()),
        outcomes: Mutex::new(Vec::new()),
    };
    workers.run_all();
    if workers.stop_all.load(Ordering::Relaxed) {
        return Err(crate::common::interrupted().context("finished items are kept, the rest run next time"));
    }
    let outcomes = workers.outcomes.into_inner().unwrap_or_default();
    summarize(&args.output, (index, count), mine.len(), done_before, failed_before, &outcomes)
}
