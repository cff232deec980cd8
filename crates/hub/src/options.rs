//! Where to download from and to, and with which token. Tests fill [`Options`] directly; the
//! CLI reads the environment with [`Options::from_env`], as huggingface_hub does.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::error::{HubError, Result};

/// The public hub.
pub const DEFAULT_ENDPOINT: &str = "https://huggingface.co";

/// How to download.
#[derive(Clone)]
pub struct Options {
    /// The hub's base URL, without a trailing `/` (`HF_ENDPOINT`).
    pub endpoint: String,
    /// The hub cache folder: `models--ORG--NAME` folders go in it.
    pub cache_dir: PathBuf,
    /// Sent as `Authorization: Bearer` to the endpoint (never to a host it redirects to).
    pub token: Option<String>,
    /// Only files whose path matches one of these globs (`*` matches any run of characters,
    /// `/` included, `?` one character; a pattern ending in `/` matches a folder's contents);
    /// all files when empty.
    pub include: Vec<String>,
    /// How many times one file's download is resumed within a call after the connection
    /// breaks, before the call fails (a later call still resumes it).
    pub retries: u32,
    /// How long a connection may be silent before it counts as broken.
    pub read_timeout: Duration,
}

impl Options {
    /// Downloads from the public hub into `cache_dir`, without a token.
    pub fn new(cache_dir: impl Into<PathBuf>) -> Self {
        Options {
            endpoint: DEFAULT_ENDPOINT.to_string(),
            cache_dir: cache_dir.into(),
            token: None,
            include: Vec::new(),
            retries: 3,
            read_timeout: Duration::from_secs(60),
        }
    }

    /// Options from the environment: `HF_ENDPOINT`, the token ([`token_from_env`]) and the
    /// cache folder ([`default_cache_dir`]).
    pub fn from_env() -> Result<Self> {
        let Some(cache) = default_cache_dir() else {
            return Err(HubError::InvalidOptions("no Hugging Face cache folder is known: set HF_HOME".into()));
        };
        let mut options = Options::new(cache);
        if let Some(endpoint) = env("HF_ENDPOINT") {
            options.endpoint = endpoint.to_string_lossy().into_owned();
        }
        options.token = token_from_env();
        Ok(options)
    }

    /// The endpoint without trailing slashes, refused unless it is an http(s) URL.
    pub(crate) fn checked_endpoint(&self) -> Result<String> {
        let e = self.endpoint.trim().trim_end_matches('/');
        let rest = e.strip_prefix("https://").or_else(|| e.strip_prefix("http://"));
        match rest {
            Some(host) if !host.is_empty() && !host.contains(['?', '#', ' ']) => Ok(e.to_string()),
            _ => Err(HubError::InvalidOptions(format!("HF_ENDPOINT {:?} is not an http:// or https:// URL", self.endpoint))),
        }
    }
}

// By hand, so that a token never lands in a log through `{:?}`.
impl fmt::Debug for Options {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Options")
            .field("endpoint", &self.endpoint)
            .field("cache_dir", &self.cache_dir)
            .field("token", &self.token.as_ref().map(|_| "<redacted>"))
            .field("include", &self.include)
            .field("retries", &self.retries)
            .field("read_timeout", &self.read_timeout)
            .finish()
    }
}

fn env(key: &str) -> Option<std::ffi::OsString> {
    std::env::var_os(key).filter(|v| !v.is_empty())
}

/// `$HF_HOME`, else `$XDG_CACHE_HOME/huggingface`, else `~/.cache/huggingface`.
fn hf_home() -> Option<PathBuf> {
    env("HF_HOME")
        .map(PathBuf::from)
        .or_else(|| env("XDG_CACHE_HOME").map(|c| Path::new(&c).join("huggingface")))
        .or_else(|| env("HOME").map(|h| Path::new(&h).join(".cache/huggingface")))
}

/// The hub cache folder, found as huggingface_hub finds it (the one place matany looks it up:
/// the CLI hands it to `matany_models::folder::resolve` too): `$HF_HUB_CACHE`, `$HUGGINGFACE_HUB_CACHE`, `$HF_HOME/hub`,
/// `$XDG_CACHE_HOME/huggingface/hub`, `~/.cache/huggingface/hub`.
pub fn default_cache_dir() -> Option<PathBuf> {
    env("HF_HUB_CACHE").or_else(|| env("HUGGINGFACE_HUB_CACHE")).map(PathBuf::from).or_else(|| hf_home().map(|h| h.join("hub")))
}

/// The token: `$HF_TOKEN`, else `$HUGGING_FACE_HUB_TOKEN` (its older name), else the file
/// `$HF_TOKEN_PATH` or `$HF_HOME/token` that `huggingface-cli login` writes.
pub fn token_from_env() -> Option<String> {
    let nonempty = |s: String| Some(s.trim().to_string()).filter(|t| !t.is_empty());
    for key in ["HF_TOKEN", "HUGGING_FACE_HUB_TOKEN"] {
        if let Some(t) = std::env::var(key).ok().and_then(nonempty) {
            return Some(t);
        }
    }
    let file = env("HF_TOKEN_PATH").map(PathBuf::from).or_else(|| hf_home().map(|h| h.join("token")))?;
    std::fs::read_to_string(file).ok().and_then(nonempty)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoint_is_checked_and_trimmed() {
        let mut o = Options::new("/tmp/cache");
        o.endpoint = "http://127.0.0.1:8080/".into();
        assert_eq!(o.checked_endpoint().unwrap(), "http://127.0.0.1:8080");
        for bad in ["", "huggingface.co", "ftp://x", "https://"] {
            o.endpoint = bad.into();
            assert!(o.checked_endpoint().unwrap_err().is_bad_input(), "{bad}");
        }
    }

    #[test]
    fn debug_hides_the_token() {
        let mut o = Options::new("/tmp/cache");
        o.token = Some("hf_secret".into());
        let shown = format!("{o:?}");
        assert!(!shown.contains("hf_secret") && shown.contains("redacted"), "{shown}");
    }
}
