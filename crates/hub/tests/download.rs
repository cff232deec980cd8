//! `matany_hub::download` against a hub-compatible server on 127.0.0.1: the cache layout that
//! `matany_models::folder::resolve` finds, resuming, hash checks, tokens, and refusals.
#![allow(clippy::unwrap_used, missing_docs)]

use std::cell::RefCell;
use std::path::{Path, PathBuf};

use matany_hub::testing::{FakeFile, FakeHub, FakeRepo};
use matany_hub::{HubError, NoProgress, Options, Progress, RepoSpec, download};

const COMMIT: &str = "7f3e2d1c0b9a8f7e6d5c4b3a2f1e0d9c8b7a6f5e";
const BIG: usize = 300_000;

/// Bytes that no accident reproduces: a small LCG.
fn weights() -> Vec<u8> {
    let mut x: u32 = 12345;
    (0..BIG)
        .map(|_| {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
            (x >> 16) as u8
        })
        .collect()
}

fn files() -> Vec<FakeFile> {
    vec![
        FakeFile::regular("config.json", br#"{"_class_name": "UNet2DConditionModel"}"#.to_vec()),
        FakeFile::regular("unet/config.json", br#"{"in_channels": 4}"#.to_vec()),
        FakeFile::lfs("model.safetensors", weights()),
    ]
}

fn repo() -> FakeRepo {
    FakeRepo { id: "org/name".into(), commit: COMMIT.into(), files: files() }
}

fn hub() -> FakeHub {
    FakeHub::start(vec![repo()]).unwrap()
}

fn options(hub: &FakeHub, cache: &Path) -> Options {
    let mut o = Options::new(cache);
    o.endpoint = hub.url().to_string();
    // Each call fails at the first broken connection unless a test asks for retries, so
    // that resuming across calls is what gets tested.
    o.retries = 0;
    o
}

fn spec(s: &str) -> RepoSpec {
    s.parse().unwrap()
}

fn repo_dir(cache: &Path) -> PathBuf {
    cache.join("models--org--name")
}

fn sha(path: &str) -> String {
    files().into_iter().find(|f| f.path == path).unwrap().sha256()
}

/// Every `*.incomplete` and temporary file left in the cache.
fn leftovers(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else { return out };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() && !p.is_symlink() {
            out.extend(leftovers(&p));
        } else if p.to_string_lossy().contains(".incomplete") || p.to_string_lossy().contains("matany-tmp") {
            out.push(p);
        }
    }
    out
}

#[test]
fn full_download_lays_out_the_cache_that_resolve_finds() {
    let hub = hub();
    let cache = tempfile::tempdir().unwrap();
    let snap = download(&spec("org/name"), &options(&hub, cache.path()), &NoProgress).unwrap();
    let repo = repo_dir(cache.path());
    assert_eq!(snap.commit, COMMIT);
    assert_eq!(snap.path, repo.join("snapshots").join(COMMIT));
    assert_eq!(snap.fetched_bytes as usize, files().iter().map(|f| f.bytes.len()).sum::<usize>());
    assert_eq!(std::fs::read_to_string(repo.join("refs/main")).unwrap(), COMMIT);

    // Blobs named by the hub's ETags (the LFS file by its sha256, not the CDN's ETag), and
    // snapshot entries as relative symlinks to them, as huggingface_hub lays them out.
    for f in files() {
        let name = if f.lfs { f.sha256() } else { f.blob_id() };
        assert_eq!(std::fs::read(repo.join("blobs").join(&name)).unwrap(), f.bytes, "{}", f.path);
        let link = snap.path.join(&f.path);
        let up = "../".repeat(f.path.split('/').count() + 1);
        assert_eq!(std::fs::read_link(&link).unwrap(), PathBuf::from(format!("{up}blobs/{name}")), "{}", f.path);
        assert_eq!(std::fs::read(&link).unwrap(), f.bytes);
    }
    assert!(leftovers(&repo).is_empty(), "{:?}", leftovers(&repo));
    assert!(hub.requests().iter().any(|r| r.path == format!("/lfs/{}", sha("model.safetensors"))), "the LFS redirect was followed");

    // What `--model org/name` finds offline, by ref and by commit.
    let found = matany_models::folder::resolve("org/name", Some(cache.path())).unwrap();
    assert_eq!(found, snap.path);
    assert_eq!(matany_models::folder::resolve(&format!("org/name@{COMMIT}"), Some(cache.path())).unwrap(), snap.path);
    assert_eq!(std::fs::read(found.join("model.safetensors")).unwrap(), weights());

    // A second call asks only for the listing and fetches nothing.
    hub.clear_log();
    let again = download(&spec("org/name"), &options(&hub, cache.path()), &NoProgress).unwrap();
    assert_eq!((again.fetched_bytes, again.cached_files), (0, 3));
    assert_eq!(hub.requests().len(), 1, "{:?}", hub.requests());
}

#[test]
fn an_interrupted_download_resumes_with_a_range_request() {
    let hub = hub();
    hub.set(|b| {
        b.cuts_left = 1;
        b.cut_after = 100_000;
    });
    let cache = tempfile::tempdir().unwrap();
    let opts = options(&hub, cache.path());
    let e = download(&spec("org/name"), &opts, &NoProgress).unwrap_err();
    assert!(matches!(e, HubError::Network { .. }) && !e.is_bad_input(), "{e}");
    let repo = repo_dir(cache.path());
    let partial = repo.join("blobs").join(format!("{}.incomplete", sha("model.safetensors")));
    assert_eq!(std::fs::metadata(&partial).unwrap().len(), 100_000, "what arrived is kept");
    // Nothing a `--model` lookup could mistake for a whole model.
    assert!(!repo.join("snapshots").exists() && !repo.join("refs").exists());
    assert!(!repo.join("blobs").join(sha("model.safetensors")).exists());

    hub.clear_log();
    let snap = download(&spec("org/name"), &opts, &NoProgress).unwrap();
    assert_eq!(snap.fetched_bytes as usize, BIG - 100_000, "only the rest was fetched");
    let ranges: Vec<_> = hub.requests().into_iter().filter_map(|r| r.range).collect();
    assert!(ranges.iter().any(|r| r == "bytes=100000-"), "{ranges:?}");
    assert_eq!(std::fs::read(snap.path.join("model.safetensors")).unwrap(), weights());
    assert!(!partial.exists());
}

/// Records what a download reports.
#[derive(Default)]
struct Recorder(RefCell<Vec<String>>);

impl Progress for Recorder {
    fn listed(&self, files: usize, total_bytes: u64) {
        self.0.borrow_mut().push(format!("listed {files} {total_bytes}"));
    }
    fn file_started(&self, path: &str, total: Option<u64>) {
        self.0.borrow_mut().push(format!("start {path} {total:?}"));
    }
    fn resumed(&self, path: &str, offset: u64) {
        self.0.borrow_mut().push(format!("resumed {path} {offset}"));
    }
    fn retrying(&self, path: &str, _error: &str) {
        self.0.borrow_mut().push(format!("retry {path}"));
    }
    fn file_done(&self, path: &str) {
        self.0.borrow_mut().push(format!("done {path}"));
    }
    fn file_cached(&self, path: &str, _size: Option<u64>) {
        self.0.borrow_mut().push(format!("cached {path}"));
    }
}

#[test]
fn broken_connections_are_resumed_within_a_call_when_retries_are_allowed() {
    let hub = hub();
    hub.set(|b| {
        b.cuts_left = 2;
        b.cut_after = 70_000;
    });
    let cache = tempfile::tempdir().unwrap();
    let mut opts = options(&hub, cache.path());
    opts.retries = 3;
    let progress = Recorder::default();
    let snap = download(&spec("org/name"), &opts, &progress).unwrap();
    assert_eq!(std::fs::read(snap.path.join("model.safetensors")).unwrap(), weights());
    let log = progress.0.into_inner();
    let total: usize = files().iter().map(|f| f.bytes.len()).sum();
    assert_eq!(log[0], format!("listed 3 {total}"));
    for want in [
        "start model.safetensors Some(300000)",
        "retry model.safetensors",
        "resumed model.safetensors 70000",
        "resumed model.safetensors 140000",
        "done model.safetensors",
    ] {
        assert!(log.iter().any(|l| l == want), "{want} in {log:?}");
    }
}

/// A hub whose connection is cut once after `at` bytes, and a first download that it
/// interrupted (leaving a partial file in the cache).
fn interrupted_once(at: usize) -> (FakeHub, tempfile::TempDir, Options) {
    let hub = hub();
    hub.set(|b| {
        b.cuts_left = 1;
        b.cut_after = at;
    });
    let cache = tempfile::tempdir().unwrap();
    let opts = options(&hub, cache.path());
    assert!(download(&spec("org/name"), &opts, &NoProgress).is_err());
    (hub, cache, opts)
}

#[test]
fn a_server_answering_a_range_with_the_whole_file_is_handled() {
    let (hub, _cache, opts) = interrupted_once(50_000);
    hub.set(|b| b.ignore_range = true);
    let snap = download(&spec("org/name"), &opts, &NoProgress).unwrap();
    assert_eq!(snap.fetched_bytes as usize, BIG, "started over from byte 0");
    assert_eq!(std::fs::read(snap.path.join("model.safetensors")).unwrap(), weights());
}

fn assert_refused_as_corrupt(e: &HubError, cache: &Path) {
    let want = sha("model.safetensors");
    match e {
        HubError::HashMismatch { path, expected, actual } => {
            assert_eq!((path.as_str(), expected.as_str()), ("model.safetensors", want.as_str()));
            assert_ne!(actual, expected);
        }
        other => panic!("expected a hash mismatch, got {other}"),
    }
    let msg = e.to_string();
    assert!(msg.contains("model.safetensors") && msg.contains(&want), "{msg}");
    assert!(!e.is_bad_input());
    let repo = repo_dir(cache);
    assert!(!repo.join("blobs").join(&want).exists(), "no final blob");
    assert!(leftovers(&repo).is_empty(), "the partial is deleted: {:?}", leftovers(&repo));
    assert!(!repo.join("snapshots").exists());
}

#[test]
fn corrupted_bytes_are_refused_with_the_hash_named() {
    let hub = hub();
    hub.set(|b| b.corrupt_lfs = true);
    let cache = tempfile::tempdir().unwrap();
    let opts = options(&hub, cache.path());
    let e = download(&spec("org/name"), &opts, &NoProgress).unwrap_err();
    assert_refused_as_corrupt(&e, cache.path());
    // Once the server serves the right bytes, the download completes.
    hub.set(|b| b.corrupt_lfs = false);
    let snap = download(&spec("org/name"), &opts, &NoProgress).unwrap();
    assert_eq!(std::fs::read(snap.path.join("model.safetensors")).unwrap(), weights());
}

#[test]
fn a_resumed_download_whose_tail_is_corrupt_is_refused() {
    let (hub, cache, opts) = interrupted_once(100_000);
    hub.set(|b| b.corrupt_lfs = true);
    let e = download(&spec("org/name"), &opts, &NoProgress).unwrap_err();
    assert_refused_as_corrupt(&e, cache.path());
}

#[test]
fn the_token_goes_to_the_hub_and_not_to_the_lfs_host_it_redirects_to() {
    let cdn = hub();
    let hub = hub();
    hub.set(|b| {
        b.token = Some("hf_test_token".into());
        b.lfs_base = Some(cdn.url().to_string());
    });
    let cache = tempfile::tempdir().unwrap();
    let mut opts = options(&hub, cache.path());

    let e = download(&spec("org/name"), &opts, &NoProgress).unwrap_err();
    assert!(matches!(e, HubError::RepoNotFound { authenticated: false, .. }) && e.is_bad_input(), "{e}");
    assert!(e.to_string().contains("HF_TOKEN"), "{e}");

    opts.token = Some("hf_test_token".into());
    let snap = download(&spec("org/name"), &opts, &NoProgress).unwrap();
    assert_eq!(std::fs::read(snap.path.join("model.safetensors")).unwrap(), weights());
    let authorized = hub.requests().into_iter().filter(|r| r.authorization.as_deref() == Some("Bearer hf_test_token")).count();
    assert!(authorized >= 4, "the listing and every resolve carry the token: {:?}", hub.requests());
    let lfs = cdn.requests();
    assert!(!lfs.is_empty() && lfs.iter().all(|r| r.path.starts_with("/lfs/") && r.authorization.is_none()), "{lfs:?}");

    // A wrong token is refused as the user's input too.
    opts.token = Some("hf_wrong".into());
    let e = download(&spec("org/name"), &opts, &NoProgress).unwrap_err();
    assert!(matches!(e, HubError::RepoNotFound { authenticated: true, .. }) && e.is_bad_input(), "{e}");
}

#[test]
fn unknown_repos_revisions_and_patterns_are_bad_input() {
    let hub = hub();
    let cache = tempfile::tempdir().unwrap();
    let mut opts = options(&hub, cache.path());
    let e = download(&spec("org/missing"), &opts, &NoProgress).unwrap_err();
    assert!(matches!(e, HubError::RepoNotFound { .. }) && e.is_bad_input(), "{e}");
    assert!(e.to_string().contains("org/missing"), "{e}");
    let e = download(&spec("org/name@v9"), &opts, &NoProgress).unwrap_err();
    assert!(matches!(e, HubError::RevisionNotFound { .. }) && e.is_bad_input(), "{e}");
    opts.include = vec!["*.bin".into()];
    let e = download(&spec("org/name"), &opts, &NoProgress).unwrap_err();
    assert!(matches!(e, HubError::NoMatch { .. }) && e.is_bad_input(), "{e}");
    assert!(!cache.path().join("models--org--missing").exists(), "nothing written for a refused id");
}

#[test]
fn include_patterns_select_files() {
    let hub = hub();
    let cache = tempfile::tempdir().unwrap();
    let mut opts = options(&hub, cache.path());
    opts.include = vec!["*.json".into()];
    let snap = download(&spec("org/name"), &opts, &NoProgress).unwrap();
    assert_eq!(snap.files, ["config.json", "unet/config.json"]);
    assert!(snap.path.join("unet/config.json").is_file() && !snap.path.join("model.safetensors").exists());
    assert!(!hub.requests().iter().any(|r| r.path.starts_with("/lfs/")));
}

#[test]
fn a_commit_revision_writes_no_ref_and_resolves_by_hash() {
    let hub = hub();
    let cache = tempfile::tempdir().unwrap();
    let snap = download(&spec(&format!("org/name@{COMMIT}")), &options(&hub, cache.path()), &NoProgress).unwrap();
    assert!(!repo_dir(cache.path()).join("refs").exists());
    assert_eq!(matany_models::folder::resolve(&format!("org/name@{COMMIT}"), Some(cache.path())).unwrap(), snap.path);
}

#[test]
fn without_blob_metadata_the_hub_etags_name_and_check_the_files() {
    let hub = hub();
    hub.set(|b| b.bare_listing = true);
    let cache = tempfile::tempdir().unwrap();
    let opts = options(&hub, cache.path());
    let snap = download(&spec("org/name"), &opts, &NoProgress).unwrap();
    let blobs = repo_dir(cache.path()).join("blobs");
    for f in files() {
        let name = if f.lfs { f.sha256() } else { f.blob_id() };
        assert_eq!(std::fs::read(blobs.join(name)).unwrap(), f.bytes);
    }
    assert!(!blobs.join("cdn-etag-0").exists(), "the CDN's ETag names nothing");
    assert_eq!(std::fs::read(snap.path.join("model.safetensors")).unwrap(), weights());

    // The sha256 in the LFS file's ETag is checked too.
    let cache = tempfile::tempdir().unwrap();
    hub.set(|b| b.corrupt_lfs = true);
    let e = download(&spec("org/name"), &options(&hub, cache.path()), &NoProgress).unwrap_err();
    assert_refused_as_corrupt(&e, cache.path());
}

#[test]
fn an_unreachable_endpoint_is_a_network_failure() {
    // A port that was free a moment ago and has no listener now.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let cache = tempfile::tempdir().unwrap();
    let mut opts = Options::new(cache.path());
    opts.endpoint = format!("http://127.0.0.1:{port}");
    let e = download(&spec("org/name"), &opts, &NoProgress).unwrap_err();
    assert!(matches!(e, HubError::Network { .. }) && !e.is_bad_input(), "{e}");
    opts.endpoint = "huggingface.co".into();
    assert!(download(&spec("org/name"), &opts, &NoProgress).unwrap_err().is_bad_input());
}
