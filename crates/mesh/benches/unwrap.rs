//! Unwrap benchmark: time, charts and atlas utilisation of matany's unwrapper on the
//! Stanford bunny, a subdivided Spot (≈375K triangles) and a procedural 400K-triangle mesh,
//! side by side with xatlas (the reference's unwrapper, through its Python binding) when
//! `python3 -c "import xatlas"` works. Prints a Markdown table for BENCHMARKS.md.
//!
//! Run: `cargo bench -p matany-mesh --bench unwrap` (set MATANY_BENCH_NO_PEER=1 to skip
//! xatlas, MATANY_PEER_TIMEOUT=SECONDS to bound it; default 1800).
#![allow(clippy::unwrap_used, clippy::print_stdout, clippy::print_stderr, missing_docs)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use matany_formats::export::{ExportOptions, write_obj};
use matany_formats::{LoadOptions, load};
use matany_mesh::uv::{UnwrapOptions, unwrap};
use matany_mesh::{Material, Mesh};

const SIZE: u32 = 1024;
const PADDING: u32 = 4;

/// Midpoint subdivision: every triangle becomes four, sharing edge midpoints.
fn subdivide(m: &Mesh) -> Mesh {
    let mut out = Mesh { positions: m.positions.clone(), materials: m.materials.clone(), ..Mesh::default() };
    let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
    let mut midpoint = |a: u32, b: u32, pos: &mut Vec<[f32; 3]>| {
        *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
            let (p, q) = (pos[a as usize], pos[b as usize]);
            pos.push([(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0, (p[2] + q[2]) / 2.0]);
            pos.len() as u32 - 1
        })
    };
    for t in &m.triangles {
        let [a, b, c] = *t;
        let ab = midpoint(a, b, &mut out.positions);
        let bc = midpoint(b, c, &mut out.positions);
        let ca = midpoint(c, a, &mut out.positions);
        out.triangles.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    out.material_ids = vec![0; out.triangles.len()];
    out.recompute_normals();
    out
}

/// A bumpy closed surface of exactly 400,000 triangles: a latitude-longitude sphere with
/// radial ridges, so charts must follow real curvature.
fn bumpy_sphere() -> Mesh {
    let (rings, segments) = (401u32, 500u32);
    let mut m = Mesh::default();
    for i in 1..rings {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..segments {
            let phi = std::f32::consts::TAU * j as f32 / segments as f32;
            let r = 0.5 + 0.03 * (7.0 * phi).sin() * (5.0 * theta).cos() + 0.01 * (23.0 * phi + 11.0 * theta).sin();
            m.positions.push([r * theta.sin() * phi.cos(), r * theta.cos(), r * theta.sin() * phi.sin()]);
        }
    }
    let (north, south) = (m.positions.len() as u32, m.positions.len() as u32 + 1);
    m.positions.push([0.0, 0.5, 0.0]);
    m.positions.push([0.0, -0.5, 0.0]);
    let at = |i: u32, j: u32| (i - 1) * segments + j % segments;
    for j in 0..segments {
        m.triangles.push([north, at(1, j + 1), at(1, j)]);
        m.triangles.push([south, at(rings - 1, j), at(rings - 1, j + 1)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j), at(i + 1, j + 1));
            m.triangles.push([a, b, c]);
            m.triangles.push([b, d, c]);
        }
    }
    // 2·500 pole fans + 2·399·500 quads = 400,000 triangles.
    m.material_ids = vec![0; m.triangles.len()];
    m.materials.push(Material::default());
    m.recompute_normals();
    m
}

struct Row {
    name: String,
    triangles: usize,
    seconds: f64,
    charts: u32,
    utilization: f32,
    obj: PathBuf,
}

fn run_peer(rows: &[Row]) -> Vec<Option<(f64, u64, f64)>> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench/unwrap_peer.py");
    let available =
        std::env::var_os("MATANY_BENCH_NO_PEER").is_none() && Command::new("python3").args(["-c", "import xatlas, numpy"]).status().is_ok_and(|s| s.success());
    if !available {
        eprintln!("xatlas peer skipped (pip install xatlas numpy to compare)");
        return rows.iter().map(|_| None).collect();
    }
    let timeout: u64 = std::env::var("MATANY_PEER_TIMEOUT").ok().and_then(|s| s.parse().ok()).unwrap_or(1800);
    rows.iter()
        .map(|r| {
            eprintln!("xatlas: {} …", r.name);
            let out = Command::new("timeout")
                .arg(timeout.to_string())
                .arg("python3")
                .arg(&script)
                .args([SIZE.to_string(), PADDING.to_string()])
                .arg(&r.obj)
                .output()
                .ok()?;
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
            Some((v["seconds"].as_f64()?, v["charts"].as_u64()?, v["utilization"].as_f64()?))
        })
        .collect()
}

fn main() {
    let tmp = tempfile::tempdir().unwrap();
    let mut meshes: Vec<(String, Mesh)> = Vec::new();
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/assets");
    if let Ok(l) = load(&assets.join("untextured-stanford-bunny/stanford-bunny.obj"), &LoadOptions::default()) {
        meshes.push(("Stanford bunny".into(), l.mesh));
    }
    if let Ok(l) = load(&assets.join("untextured-spot/spot.obj"), &LoadOptions::default()) {
        meshes.push(("Spot, subdivided 3×".into(), subdivide(&subdivide(&subdivide(&l.mesh)))));
    }
    meshes.push(("bumpy sphere (procedural)".into(), bumpy_sphere()));

    let threads = rayon::current_num_threads();
    let mut rows = Vec::new();
    for (name, mut mesh) in meshes {
        mesh.uv_sets.clear();
        mesh.normalize();
        let runs = if mesh.triangle_count() < 100_000 { 3 } else { 1 };
        let mut best = Duration::MAX;
        let mut stats = None;
        for _ in 0..runs {
            let t = Instant::now();
            let (_, s) = unwrap(&mesh, &UnwrapOptions { texture_size: SIZE, padding: PADDING, ..Default::default() }, &|_, _, _| true).unwrap();
            best = best.min(t.elapsed());
            stats = Some(s);
        }
        let s = stats.unwrap();
        let obj = tmp.path().join(format!("{}.obj", rows.len()));
        write_obj(&mesh, &obj, &ExportOptions::default()).unwrap();
        eprintln!("matany: {name}: {:.2} s", best.as_secs_f64());
        rows.push(Row { name, triangles: mesh.triangle_count(), seconds: best.as_secs_f64(), charts: s.charts, utilization: s.utilization, obj });
    }
    let peer = run_peer(&rows);
    println!("UV unwrap, {SIZE}² page, padding {PADDING}, {threads} threads (best of 3 below 100K triangles)\n");
    println!("| mesh | triangles | matany s | charts | utilisation | xatlas s | charts | utilisation | speed-up |");
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (r, p) in rows.iter().zip(peer) {
        let (ps, pc, pu, ratio) = match p {
            Some((s, c, u)) => (format!("{s:.2}"), c.to_string(), format!("{:.1} %", 100.0 * u), format!("{:.0}×", s / r.seconds)),
            None => ("—".into(), "—".into(), "—".into(), "—".into()),
        };
        println!("| {} | {} | {:.2} | {} | {:.1} % | {ps} | {pc} | {pu} | {ratio} |", r.name, r.triangles, r.seconds, r.charts, 100.0 * r.utilization);
    }
}
