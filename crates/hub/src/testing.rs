//! A hub-compatible HTTP server on 127.0.0.1 for tests (feature `testing`): the model API
//! with `?blobs=true` metadata, `resolve` URLs that answer regular files directly and
//! redirect LFS files to `/lfs/<sha256>` (on itself or on another server), `Range` requests,
//! and faults to order: connections cut midway, corrupted bytes, ranges ignored, a token
//! required. It records every request so tests can check what the client sent.

use std::io::{self, BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use sha2::{Digest, Sha256};

/// A file of a fake repository.
#[derive(Debug, Clone)]
pub struct FakeFile {
    /// Its path in the repository.
    pub path: String,
    /// Its contents.
    pub bytes: Vec<u8>,
    /// Whether it is stored in LFS (listed with its sha256, served through a redirect).
    pub lfs: bool,
}

impl FakeFile {
    /// A regular (git) file.
    pub fn regular(path: &str, bytes: impl Into<Vec<u8>>) -> Self {
        FakeFile { path: path.to_string(), bytes: bytes.into(), lfs: false }
    }

    /// An LFS file.
    pub fn lfs(path: &str, bytes: impl Into<Vec<u8>>) -> Self {
        FakeFile { path: path.to_string(), bytes: bytes.into(), lfs: true }
    }

    /// The sha256 of its contents, hex.
    pub fn sha256(&self) -> String {
        hex(&Sha256::digest(&self.bytes))
    }

    /// A stand-in for its git blob id: 40 hex digits derived from the contents.
    pub fn blob_id(&self) -> String {
        let mut h = Sha256::new();
        h.update(b"blob ");
        h.update(&self.bytes);
        hex(&h.finalize())[..40].to_string()
    }
}

/// A fake repository at one commit, reachable as revision `main` or by its commit.
#[derive(Debug, Clone)]
pub struct FakeRepo {
    /// `ORG/NAME`.
    pub id: String,
    /// The commit hash, 40 hex digits.
    pub commit: String,
    /// Its files.
    pub files: Vec<FakeFile>,
}

/// Faults and settings, changeable while the server runs.
#[derive(Debug, Clone, Default)]
pub struct Behaviour {
    /// Cut the next this many LFS transfers after `cut_after` bytes of their body.
    pub cuts_left: usize,
    /// Bytes of an LFS body sent before a cut.
    pub cut_after: usize,
    /// Serve LFS files with their bytes flipped.
    pub corrupt_lfs: bool,
    /// Answer `Range` requests with the whole file and 200.
    pub ignore_range: bool,
    /// Answer 401 to API and resolve requests without `Authorization: Bearer <token>`.
    pub token: Option<String>,
    /// Redirect LFS files to `<lfs_base>/lfs/<sha256>` (another server) rather than to a
    /// relative `/lfs/<sha256>` on this one.
    pub lfs_base: Option<String>,
    /// List files with their names only, without `blobId`, sizes and LFS hashes.
    pub bare_listing: bool,
}

/// A request the server received.
#[derive(Debug, Clone)]
pub struct Logged {
    /// `GET`, …
    pub method: String,
    /// The path with its query.
    pub path: String,
    /// The `Range` header.
    pub range: Option<String>,
    /// The `Authorization` header.
    pub authorization: Option<String>,
}

#[derive(Debug, Default)]
struct State {
    repos: Vec<FakeRepo>,
    behaviour: Behaviour,
    log: Vec<Logged>,
}

/// The running server; stopped when dropped.
#[derive(Debug)]
pub struct FakeHub {
    url: String,
    addr: SocketAddr,
    state: Arc<Mutex<State>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

fn lock(state: &Mutex<State>) -> MutexGuard<'_, State> {
    state.lock().unwrap_or_else(|p| p.into_inner())
}

impl FakeHub {
    /// Starts a server for `repos` on a free port of 127.0.0.1.
    pub fn start(repos: Vec<FakeRepo>) -> io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        let addr = listener.local_addr()?;
        let state = Arc::new(Mutex::new(State { repos, ..State::default() }));
        let stop = Arc::new(AtomicBool::new(false));
        let (s, st) = (state.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            for conn in listener.incoming() {
                if st.load(Ordering::SeqCst) {
                    break;
                }
                if let Ok(conn) = conn {
                    // One request per connection (`Connection: close`), one at a time.
                    let _ = serve(conn, &s);
                }
            }
        });
        Ok(FakeHub { url: format!("http://{addr}"), addr, state, stop, thread: Some(thread) })
    }

    /// `http://127.0.0.1:PORT`.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Changes the behaviour.
    pub fn set(&self, f: impl FnOnce(&mut Behaviour)) {
        f(&mut lock(&self.state).behaviour);
    }

    /// The requests received so far.
    pub fn requests(&self) -> Vec<Logged> {
        lock(&self.state).log.clone()
    }

    /// Forgets the requests received so far.
    pub fn clear_log(&self) {
        lock(&self.state).log.clear();
    }
}

impl Drop for FakeHub {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        // Wakes the accept loop so that it sees the flag.
        let _ = TcpStream::connect_timeout(&self.addr, Duration::from_secs(1));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Request {
    method: String,
    path: String,
    headers: Vec<(String, String)>,
}

impl Request {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }
}

fn read_request(conn: &TcpStream) -> io::Result<Request> {
    let mut reader = BufReader::new(conn);
    let mut line = String::new();
    reader.read_line(&mut line)?;
    let mut parts = line.split_whitespace();
    let method = parts.next().unwrap_or("").to_string();
    let path = parts.next().unwrap_or("").to_string();
    let mut headers = Vec::new();
    loop {
        let mut h = String::new();
        if reader.read_line(&mut h)? == 0 || h.trim().is_empty() {
            break;
        }
        if let Some((k, v)) = h.split_once(':') {
            headers.push((k.trim().to_string(), v.trim().to_string()));
        }
    }
    Ok(Request { method, path, headers })
}

/// An answer: status, headers, body, and how much of the body to send before cutting.
struct Answer {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
    cut: Option<usize>,
}

impl Answer {
    fn new(status: u16) -> Self {
        Answer { status, headers: Vec::new(), body: Vec::new(), cut: None }
    }

    fn header(mut self, k: &str, v: impl Into<String>) -> Self {
        self.headers.push((k.to_string(), v.into()));
        self
    }

    fn body(mut self, body: Vec<u8>) -> Self {
        self.body = body;
        self
    }
}

fn serve(mut conn: TcpStream, state: &Mutex<State>) -> io::Result<()> {
    conn.set_read_timeout(Some(Duration::from_secs(5)))?;
    let req = read_request(&conn)?;
    let answer = {
        let mut st = lock(state);
        st.log.push(Logged {
            method: req.method.clone(),
            path: req.path.clone(),
            range: req.header("range").map(str::to_string),
            authorization: req.header("authorization").map(str::to_string),
        });
        route(&req, &mut st)
    };
    let reason = match answer.status {
        200 => "OK",
        206 => "Partial Content",
        302 => "Found",
        401 => "Unauthorized",
        404 => "Not Found",
        416 => "Range Not Satisfiable",
        _ => "Other",
    };
    let mut head = format!("HTTP/1.1 {} {reason}\r\nContent-Length: {}\r\nConnection: close\r\n", answer.status, answer.body.len());
    for (k, v) in &answer.headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    conn.write_all(head.as_bytes())?;
    if req.method != "HEAD" {
        let n = answer.cut.unwrap_or(answer.body.len()).min(answer.body.len());
        conn.write_all(&answer.body[..n])?;
    }
    conn.flush()?;
    // A cut closes the connection with the Content-Length promised but not delivered.
    conn.shutdown(std::net::Shutdown::Both)
}

fn decode(s: &str) -> String {
    percent_encoding::percent_decode_str(s).decode_utf8_lossy().into_owned()
}

fn json(value: serde_json::Value) -> Answer {
    Answer::new(200).header("Content-Type", "application/json").body(value.to_string().into_bytes())
}

fn error(status: u16, code: &str) -> Answer {
    Answer::new(status).header("X-Error-Code", code).body(format!("{{\"error\":\"{code}\"}}").into_bytes())
}

fn route(req: &Request, st: &mut State) -> Answer {
    let path = req.path.split('?').next().unwrap_or("");
    let segments: Vec<&str> = path.trim_start_matches('/').split('/').collect();
    if let ["lfs", sha] = segments.as_slice() {
        return serve_lfs(req, st, sha);
    }
    if let Some(token) = &st.behaviour.token
        && req.header("authorization") != Some(format!("Bearer {token}").as_str())
    {
        return error(401, "RepoNotFound");
    }
    match segments.as_slice() {
        ["api", "models", org, name, "revision", rev] => api_info(st, &format!("{org}/{name}"), &decode(rev)),
        [org, name, "resolve", rev, rest @ ..] if !rest.is_empty() => {
            let file: Vec<String> = rest.iter().map(|s| decode(s)).collect();
            resolve(req, st, &format!("{org}/{name}"), &decode(rev), &file.join("/"))
        }
        _ => error(404, "NotFound"),
    }
}

fn find_repo<'a>(st: &'a State, id: &str, rev: &str) -> Result<&'a FakeRepo, Answer> {
    let repo = st.repos.iter().find(|r| r.id == id).ok_or_else(|| error(404, "RepoNotFound"))?;
    if rev == "main" || rev == repo.commit { Ok(repo) } else { Err(error(404, "RevisionNotFound")) }
}

fn api_info(st: &State, id: &str, rev: &str) -> Answer {
    let repo = match find_repo(st, id, rev) {
        Ok(r) => r,
        Err(a) => return a,
    };
    let siblings: Vec<serde_json::Value> = repo
        .files
        .iter()
        .map(|f| {
            if st.behaviour.bare_listing {
                return serde_json::json!({ "rfilename": f.path });
            }
            let mut v = serde_json::json!({ "rfilename": f.path, "size": f.bytes.len(), "blobId": f.blob_id() });
            if f.lfs {
                v["lfs"] = serde_json::json!({ "sha256": f.sha256(), "size": f.bytes.len(), "pointerSize": 134 });
            }
            v
        })
        .collect();
    json(serde_json::json!({ "id": repo.id, "sha": repo.commit, "siblings": siblings }))
}

fn resolve(req: &Request, st: &State, id: &str, rev: &str, path: &str) -> Answer {
    let repo = match find_repo(st, id, rev) {
        Ok(r) => r,
        Err(a) => return a,
    };
    let Some(file) = repo.files.iter().find(|f| f.path == path) else {
        return error(404, "EntryNotFound");
    };
    if file.lfs {
        let base = st.behaviour.lfs_base.clone().unwrap_or_default();
        return Answer::new(302)
            .header("Location", format!("{base}/lfs/{}", file.sha256()))
            .header("X-Repo-Commit", repo.commit.clone())
            .header("X-Linked-Etag", format!("\"{}\"", file.sha256()))
            .header("X-Linked-Size", file.bytes.len().to_string())
            .header("ETag", format!("\"{}\"", file.blob_id()));
    }
    ranged(&file.bytes, None, &st.behaviour, req).header("X-Repo-Commit", repo.commit.clone()).header("ETag", format!("\"{}\"", file.blob_id()))
}

fn serve_lfs(req: &Request, st: &mut State, sha: &str) -> Answer {
    let found = st.repos.iter().flat_map(|r| &r.files).find(|f| f.lfs && f.sha256() == sha).cloned();
    let Some(file) = found else {
        return error(404, "NotFound");
    };
    let mut bytes = file.bytes.clone();
    if st.behaviour.corrupt_lfs {
        bytes.iter_mut().for_each(|b| *b ^= 0x5a);
    }
    let cut = (st.behaviour.cuts_left > 0).then(|| {
        st.behaviour.cuts_left -= 1;
        st.behaviour.cut_after
    });
    // A CDN's own ETag, which is not the file's hash and must not name the blob.
    ranged(&bytes, cut, &st.behaviour, req).header("ETag", "\"cdn-etag-0\"")
}

/// `bytes`, or the range `req` asks for.
fn ranged(bytes: &[u8], cut: Option<usize>, behaviour: &Behaviour, req: &Request) -> Answer {
    let len = bytes.len();
    let start = if behaviour.ignore_range {
        None
    } else {
        req.header("range").and_then(|r| r.strip_prefix("bytes=")).and_then(|r| r.strip_suffix('-')).and_then(|s| s.parse::<usize>().ok())
    };
    let mut answer = match start {
        Some(s) if s >= len => return Answer::new(416).header("Content-Range", format!("bytes */{len}")),
        Some(s) => Answer::new(206).header("Content-Range", format!("bytes {s}-{}/{len}", len - 1)).body(bytes[s..].to_vec()),
        None => Answer::new(200).body(bytes.to_vec()),
    };
    answer.cut = cut;
    answer.header("Accept-Ranges", "bytes")
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
