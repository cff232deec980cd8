#![allow(clippy::unwrap_used, clippy::print_stdout, missing_docs)]
use std::time::Instant;
use matany_mesh::uv::{UnwrapOptions, unwrap};
use matany_mesh::{LoadOptions, load};
fn main() {
    let path = std::env::args().nth(1).unwrap_or("../shared/assets/FlightHelmet/FlightHelmet.gltf".into());
    let size: u32 = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(4096);
    let t = Instant::now();
    let mut m = load(std::path::Path::new(&path), &LoadOptions::default()).unwrap().mesh;
    m.normalize();
    println!("load {:.2}s", t.elapsed().as_secs_f64());
    let n = m.triangles.len();
    for _ in 0..3 {
        let t = Instant::now();
        let (out, _s) = unwrap(&m, &UnwrapOptions { base_color_only: true, ..UnwrapOptions::for_mesh(size, n) }, &|_, _, _| true).unwrap();
        println!("unwrap {:.2}s ({} textures)", t.elapsed().as_secs_f64(), out.textures.len());
        dilate_only(&out, size);
    }
}
#[allow(dead_code)]
pub fn dilate_only(m: &matany_mesh::Mesh, size: u32) {
    let r = matany_mesh::uv::raster::rasterize(m.uv0().unwrap(), &m.triangles, None, size, size);
    let texels: Vec<Option<[f32; 4]>> = r.triangle.iter().enumerate().map(|(i, &t)| (t != matany_mesh::uv::raster::EMPTY).then(|| [(i % 7) as f32, 0.5, 0.25, 1.0])).collect();
    let covered = texels.iter().filter(|t| t.is_some()).count();
    let t = Instant::now();
    let d = matany_mesh::uv::dilate::dilate_owned(texels, size, size, 32);
    let after = d.iter().filter(|t| t.is_some()).count();
    println!("dilate {:.2}s: {} covered, {} after ({:.1} per pass)", t.elapsed().as_secs_f64(), covered, after, (after - covered) as f64 / 32.0);
}
