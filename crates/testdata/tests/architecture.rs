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
