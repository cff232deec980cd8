//! Times `uv::unwrap` (base colour re-baked, as `paint` does for an albedo input) and the gutter
//! dilation alone on a mesh, three times each: the numbers behind BENCHMARKS.md's 4096² unwrap.
//!
//! Run: `cargo run --release -p matany-mesh --example unwrap_time -- MESH [SIZE]`
//! (default ../shared/assets/FlightHelmet/FlightHelmet.gltf at 4096).
#![allow(clippy::unwrap_used, clippy::print_stdout, clippy::print_stderr, missing_docs)]

use std::time::Instant;

use matany_formats::{LoadOptions, load};
use matany_mesh::Mesh;
use matany_mesh::uv::raster::{EMPTY, rasterize};
use matany_mesh::uv::{UnwrapOptions, dilate::dilate_owned, unwrap};

/// The dilation `unwrap` runs (32 passes at 4096²) on the atlas of `m`, timed alone.
fn time_dilation(m: &Mesh, size: u32, passes: u32) {
    let r = rasterize(m.uv0().unwrap(), &m.triangles, None, size, size);
    let texels: Vec<Option<[f32; 4]>> = r.triangle.iter().enumerate().map(|(i, &t)| (t != EMPTY).then_some([(i % 7) as f32, 0.5, 0.25, 1.0])).collect();
    let covered = texels.iter().filter(|t| t.is_some()).count();
    let t = Instant::now();
    let d = dilate_owned(texels, size, size, passes);
    let after = d.iter().filter(|t| t.is_some()).count();
    println!("dilation {:.2} s: {covered} texels covered, {after} after {passes} passes", t.elapsed().as_secs_f64());
}

fn main() {
    let path = std::env::args().nth(1).unwrap_or_else(|| "../shared/assets/FlightHelmet/FlightHelmet.gltf".into());
    let size: u32 = std::env::args().nth(2).map_or(4096, |s| s.parse().expect("SIZE is a number"));
    let mut m = match load(std::path::Path::new(&path), &LoadOptions::default()) {
        Ok(l) => l.mesh,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    m.normalize();
    let options = UnwrapOptions { base_color_only: true, ..UnwrapOptions::for_mesh(size, m.triangles.len()) };
    for _ in 0..3 {
        let t = Instant::now();
        let (out, stats) = unwrap(&m, &options, &|_, _, _| true).unwrap();
        println!("unwrap {:.2} s ({} charts, {} textures re-baked)", t.elapsed().as_secs_f64(), stats.charts, stats.textures_rebaked);
        time_dilation(&out, size, options.padding.max(2) * 2);
    }
}
