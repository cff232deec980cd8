//! ARCHITECTURE.md cannot drift from the tree: its crate table names every crate folder with
//! its package, and its table of which crate uses which is each library's `matany-*`
//! dependencies (tests' and benchmarks' own dependencies aside).
#![allow(clippy::unwrap_used, missing_docs)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

/// The backticked words of `s`.
fn ticked(s: &str) -> Vec<String> {
    s.split('`').skip(1).step_by(2).map(str::to_string).collect()
}

/// Every crate folder: (folder name, package name, its `matany-*` dependencies by folder name).
fn crates() -> BTreeMap<String, (String, BTreeSet<String>)> {
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(root().join("crates")).unwrap() {
        let dir = entry.unwrap().path();
        let Ok(toml) = std::fs::read_to_string(dir.join("Cargo.toml")) else { continue };
        let folder = dir.file_name().unwrap().to_string_lossy().into_owned();
        let package = toml.lines().find_map(|l| l.strip_prefix("name = \"")).unwrap().trim_end_matches('"').to_string();
        // [dependencies] only, up to the next section.
        let deps: BTreeSet<String> = toml
            .split("\n[")
            .find(|s| s.starts_with("dependencies]"))
            .map(|s| s.lines().filter_map(|l| l.strip_prefix("matany-")).map(|l| l.split(['.', ' ', '=']).next().unwrap().to_string()).collect())
            .unwrap_or_default();
        out.insert(folder, (package, deps));
    }
    out
}

#[test]
fn the_crate_tables_of_architecture_md_match_the_tree() {
    let doc = std::fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap();
    let tree = crates();
    // | `crates/NAME` (`PACKAGE`) | … |
    let listed: BTreeMap<String, String> = doc
        .lines()
        .filter(|l| l.starts_with("| `crates/"))
        .map(|l| {
            let t = ticked(l);
            (t[0].trim_start_matches("crates/").to_string(), t[1].clone())
        })
        .collect();
    let actual: BTreeMap<String, String> = tree.iter().map(|(f, (p, _))| (f.clone(), p.clone())).collect();
    assert_eq!(listed, actual, "ARCHITECTURE.md's crate table against crates/*/Cargo.toml");
    // | `a`, `b` | `x`, `y` | (or — for none), after "| crate | uses |".
    let table = doc.split("| crate | uses |").nth(1).expect("the table of which crate uses which");
    let mut uses: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for line in table.lines().skip(2).take_while(|l| l.starts_with('|')) {
        let cells: Vec<&str> = line.split('|').collect();
        let used: BTreeSet<String> = ticked(cells[2]).into_iter().collect();
        for c in ticked(cells[1]) {
            uses.insert(c, used.clone());
        }
    }
    let actual: BTreeMap<String, BTreeSet<String>> = tree.iter().filter(|(f, _)| f.as_str() != "testdata").map(|(f, (_, d))| (f.clone(), d.clone())).collect();
    assert_eq!(uses, actual, "ARCHITECTURE.md's table of which crate uses which, against each crate's [dependencies]");
}

/// The workspace's Rust sources: crates' `src/`, `tests/` and `benches/`.
fn sources() -> Vec<std::path::PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, out);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    let mut out = Vec::new();
    for entry in std::fs::read_dir(root().join("crates")).unwrap() {
        let dir = entry.unwrap().path();
        for sub in ["src", "tests", "benches"] {
            walk(&dir.join(sub), &mut out);
        }
    }
    out.sort();
    out
}

/// `source` with comments, strings and character literals blanked to spaces (line breaks
/// kept), so that braces and `fn` are only code's.
fn code_only(source: &str) -> Vec<u8> {
    let s = source.as_bytes();
    let mut out = s.to_vec();
    let blank = |out: &mut Vec<u8>, from: usize, to: usize| {
        for b in &mut out[from..to] {
            if *b != b'\n' {
                *b = b' ';
            }
        }
    };
    let mut i = 0;
    while i < s.len() {
        let rest = &s[i..];
        let start = i;
        if rest.starts_with(b"//") {
            i += rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        } else if rest.starts_with(b"/*") {
            let mut depth = 0;
            while i < s.len() {
                if s[i..].starts_with(b"/*") {
                    (depth, i) = (depth + 1, i + 2);
                } else if s[i..].starts_with(b"*/") {
                    (depth, i) = (depth - 1, i + 2);
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
        } else if let Some(hashes) = raw_string_hashes(rest).filter(|_| i == 0 || !(s[i - 1].is_ascii_alphanumeric() || s[i - 1] == b'_')) {
            // A raw string: r##"…"## closes on a quote followed by as many hashes.
            let close: Vec<u8> = std::iter::once(b'"').chain(std::iter::repeat_n(b'#', hashes)).collect();
            i += rest.iter().position(|&b| b == b'"').unwrap_or(0) + 1;
            while i < s.len() && !s[i..].starts_with(&close) {
                i += 1;
            }
            i = (i + close.len()).min(s.len());
        } else if rest[0] == b'"' {
            i += 1;
            while i < s.len() && s[i] != b'"' {
                i += if s[i] == b'\\' { 2 } else { 1 };
            }
            i = (i + 1).min(s.len());
        } else if rest[0] == b'\'' {
            // A character literal ('x', '\n', '\u{7f}', '{'), not a lifetime ('a).
            let end = if rest.get(1) == Some(&b'\\') {
                rest.iter().skip(2).position(|&b| b == b'\'').map(|p| p + 3)
            } else {
                let width = source[i + 1..].chars().next().map_or(1, char::len_utf8);
                (rest.get(1 + width) == Some(&b'\'')).then_some(2 + width)
            };
            i += end.unwrap_or(1);
        } else {
            i += 1;
            continue;
        }
        blank(&mut out, start, i);
    }
    out
}

/// The number of hashes of the raw string (r"…", r#"…"#, br"…") that `rest` starts with.
fn raw_string_hashes(rest: &[u8]) -> Option<usize> {
    let after_r = rest.strip_prefix(b"r").or_else(|| rest.strip_prefix(b"br"))?;
    let hashes = after_r.iter().take_while(|&&b| b == b'#').count();
    (after_r.get(hashes) == Some(&b'"')).then_some(hashes)
}

/// Every function definition of `source` longer than `limit` lines: (its line, its name,
/// its length from the `fn` line to the closing brace).
fn long_functions(source: &str, limit: usize) -> Vec<(usize, String, usize)> {
    let code = code_only(source);
    let line_of = |at: usize| code[..at].iter().filter(|&&b| b == b'\n').count() + 1;
    let word = |b: u8| b.is_ascii_alphanumeric() || b == b'_';
    let mut out = Vec::new();
    for at in 0..code.len().saturating_sub(3) {
        if &code[at..at + 3] != b"fn " || (at > 0 && word(code[at - 1])) {
            continue;
        }
        let name: String = code[at + 3..].iter().take_while(|&&b| word(b)).map(|&b| b as char).collect();
        if name.is_empty() {
            continue; // a function pointer type, fn(…)
        }
        // The body: the first brace outside parentheses, unless a `;` (a declaration) comes first.
        let (mut depth, mut body) = (0i32, None);
        for (k, &b) in code.iter().enumerate().skip(at) {
            match b {
                b'(' | b'[' => depth += 1,
                b')' | b']' => depth -= 1,
                b';' | b'}' if depth == 0 => break,
                b'{' if depth == 0 => {
                    body = Some(k);
                    break;
                }
                _ => {}
            }
        }
        let Some(open) = body else { continue };
        let mut level = 0;
        let close = code[open..].iter().position(|&b| {
            level += match b {
                b'{' => 1,
                b'}' => -1,
                _ => 0,
            };
            level == 0
        });
        let Some(close) = close else { continue };
        let length = line_of(open + close) - line_of(at) + 1;
        if length > limit {
            out.push((line_of(at), name, length));
        }
    }
    out
}

/// A newcomer reads a file and a function whole: no source file over 800 lines before its
/// test module, no function over 120 lines (issue 38). Split by section, not by line count.
#[test]
fn no_source_file_over_800_lines_and_no_function_over_120() {
    let mut faults = Vec::new();
    for path in sources() {
        let source = std::fs::read_to_string(&path).unwrap();
        let name = path.strip_prefix(root()).unwrap_or(&path).display().to_string();
        if !name.contains("/tests/") {
            let lines = source.lines().take_while(|l| !l.starts_with("#[cfg(test)]")).count();
            if lines > 800 {
                faults.push(format!("{name}: {lines} lines before its tests"));
            }
        }
        for (line, function, length) in long_functions(&source, 120) {
            faults.push(format!("{name}:{line}: fn {function} is {length} lines"));
        }
    }
    assert!(faults.is_empty(), "split these by section:\n{}", faults.join("\n"));
}

#[test]
fn the_function_measure_sees_braces_in_code_only() {
    let body = "    let x = \"}}\"; let c = '}'; // }\n".repeat(3);
    let source = format!("fn short<'a>(x: &'a str) -> Vec<fn(u32)> {{\n{body}}}\n/* fn not_a_function() {{ */\nfn long() {{\n{}}}\n", "    x;\n".repeat(5));
    // `short` spans lines 1–5 (the braces in its strings, character and comment are not
    // code), `long` lines 7–13; the commented-out one is not a function.
    assert_eq!(long_functions(&source, 5), vec![(7, "long".to_string(), 7)]);
    assert_eq!(long_functions(&source, 7), vec![]);
    assert_eq!(long_functions(&source, 4), vec![(1, "short".to_string(), 5), (7, "long".to_string(), 7)]);
    let raw = "fn r#type() {\n    let s = r#\"}\"#; let t = br\"{\";\n}\n";
    // A raw identifier is not a raw string; a brace inside a raw string is not code.
    assert_eq!(long_functions(raw, 2), vec![(1, "r".to_string(), 3)]);
}
