//! `ORG/NAME[@REVISION]`, checked before anything is asked of the network.

use std::fmt;
use std::str::FromStr;

use crate::error::HubError;

/// A model repository and the revision wanted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RepoSpec {
    org: String,
    name: String,
    revision: Option<String>,
}

impl RepoSpec {
    /// `ORG/NAME`.
    pub fn id(&self) -> String {
        format!("{}/{}", self.org, self.name)
    }

    /// The organisation or user.
    pub fn org(&self) -> &str {
        &self.org
    }

    /// The repository name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The revision asked for: a branch, tag or commit hash; `main` when none was given.
    pub fn revision(&self) -> &str {
        self.revision.as_deref().unwrap_or("main")
    }

    /// Whether a revision was given explicitly.
    pub fn has_revision(&self) -> bool {
        self.revision.is_some()
    }

    /// The cache folder's name, `models--ORG--NAME`, as huggingface_hub names it.
    pub fn cache_folder_name(&self) -> String {
        format!("models--{}--{}", self.org, self.name)
    }
}

impl fmt::Display for RepoSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.revision {
            Some(rev) => write!(f, "{}/{}@{rev}", self.org, self.name),
            None => write!(f, "{}/{}", self.org, self.name),
        }
    }
}

impl FromStr for RepoSpec {
    type Err = HubError;

    fn from_str(s: &str) -> Result<Self, HubError> {
        let bad = |why: &str| HubError::InvalidRepoId(format!("{s:?}: {why}; expected ORG/NAME or ORG/NAME@REVISION"));
        let (id, revision) = match s.split_once('@') {
            Some((id, rev)) => (id, Some(rev)),
            None => (s, None),
        };
        let Some((org, name)) = id.split_once('/') else {
            return Err(bad("not a model id"));
        };
        for part in [org, name] {
            if let Some(why) = id_part_problem(part) {
                return Err(bad(why));
            }
        }
        if let Some(rev) = revision
            && let Some(why) = revision_problem(rev)
        {
            return Err(bad(why));
        }
        Ok(RepoSpec { org: org.to_string(), name: name.to_string(), revision: revision.map(str::to_string) })
    }
}

/// Why `part` cannot be an organisation or repository name: the hub's rules (letters,
/// digits, `-`, `_`, `.`; no `--` or `..`, which would also make the cache folder's name
/// ambiguous; neither starting nor ending with `-` or `.`; at most 96 characters).
fn id_part_problem(part: &str) -> Option<&'static str> {
    if part.is_empty() {
        return Some("empty organisation or name");
    }
    if part.len() > 96 {
        return Some("a name is longer than 96 characters");
    }
    if !part.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
        return Some("names hold only letters, digits, '-', '_' and '.'");
    }
    if part.contains("--") || part.contains("..") {
        return Some("names contain no '--' or '..'");
    }
    if part.starts_with(['-', '.']) || part.ends_with(['-', '.']) {
        return Some("names neither start nor end with '-' or '.'");
    }
    None
}

/// Why `rev` cannot be a revision. It becomes a path under `refs/`, so no component may be
/// empty, `.` or `..`.
fn revision_problem(rev: &str) -> Option<&'static str> {
    if rev.is_empty() {
        return Some("empty revision after '@'");
    }
    if !rev.chars().all(|c| c.is_ascii_alphanumeric() || "-_./".contains(c)) {
        return Some("revisions hold only letters, digits, '-', '_', '.' and '/'");
    }
    if rev.split('/').any(|c| c.is_empty() || c == "." || c == "..") {
        return Some("a revision's '/'-separated parts are neither empty, '.' nor '..'");
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ids_and_revisions() {
        let s: RepoSpec = "xanderhuang/material_estimator".parse().unwrap();
        assert_eq!((s.id().as_str(), s.revision(), s.has_revision()), ("xanderhuang/material_estimator", "main", false));
        assert_eq!(s.cache_folder_name(), "models--xanderhuang--material_estimator");
        let s: RepoSpec = "org/name.v2@refs/pr/1".parse().unwrap();
        assert_eq!((s.org(), s.name(), s.revision()), ("org", "name.v2", "refs/pr/1"));
        assert_eq!(s.to_string(), "org/name.v2@refs/pr/1");
    }

    #[test]
    fn refuses_malformed_ids() {
        for bad in [
            "",
            "name",
            "org/",
            "/name",
            "a/b/c",
            "org/na me",
            "org/..",
            "org/a--b",
            "-org/name",
            "org/name@",
            "org/name@../x",
            "org/name@a//b",
            "org/name@x y",
        ] {
            let e = bad.parse::<RepoSpec>().unwrap_err();
            assert!(e.is_bad_input(), "{bad}");
            assert!(e.to_string().contains("ORG/NAME"), "{e}");
        }
    }
}
