//! UV-space benchmark: bake the 10 reference views at 768² (albedo, roughness-metallic and
//! bump) into a 4096² atlas of a 100,000-triangle mesh, then pad and fill every map.
//! Prints a Markdown table for BENCHMARKS.md.
//!
//! Run: `cargo bench -p matany-texture --bench bake`.
#![allow(clippy::unwrap_used, clippy::print_stdout, clippy::print_stderr, missing_docs)]

use std::time::Instant;

use matany_mesh::uv::{UnwrapOptions, unwrap};
use matany_mesh::{Material, Mesh};
use matany_render::{GBuffer, Lighting, Materials, Pass, ViewOptions, ViewSet, render_view};
use matany_texture::{BakeOptions, BakeView, UvAtlas, bake, fill_all_maps};

/// A bumpy closed sphere of exactly 100,000 triangles (no UVs: it is unwrapped first).
fn mesh() -> Mesh {
    let (rings, segments) = (201u32, 250u32);
    let mut m = Mesh::default();
    for i in 1..rings {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..segments {
            let phi = std::f32::consts::TAU * j as f32 / segments as f32;
            let r = 0.45 + 0.03 * (7.0 * phi).sin() * (5.0 * theta).cos();
            m.positions.push([r * theta.sin() * phi.cos(), r * theta.cos(), r * theta.sin() * phi.sin()]);
        }
    }
    let (north, south) = (m.positions.len() as u32, m.positions.len() as u32 + 1);
    m.positions.push([0.0, 0.45, 0.0]);
    m.positions.push([0.0, -0.45, 0.0]);
    let at = |i: u32, j: u32| (i - 1) * segments + j % segments;
    for j in 0..segments {
        m.triangles.push([north, at(1, j + 1), at(1, j)]);
        m.triangles.push([south, at(rings - 1, j), at(rings - 1, j + 1)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            m.triangles.push([at(i, j), at(i, j + 1), at(i + 1, j)]);
            m.triangles.push([at(i, j + 1), at(i + 1, j + 1), at(i + 1, j)]);
        }
    }
    assert_eq!(m.triangles.len(), 100_000);
    m.material_ids = vec![0; m.triangles.len()];
    m.materials.push(Material { metallic_factor: 0.0, roughness_factor: 0.6, ..Material::default() });
    m.recompute_normals();
    m.colors = m.positions.iter().map(|p| [p[0] + 0.5, p[1] + 0.5, p[2] + 0.5, 1.0]).collect();
    m
}

fn main() {
    let (atlas_size, view_size) = (4096u32, 768u32);
    let t = Instant::now();
    let (mesh, stats) = unwrap(&mesh(), &UnwrapOptions::for_size(atlas_size), &|_, _, _| true).unwrap();
    let unwrap_s = t.elapsed().as_secs_f64();
    eprintln!("unwrapped: {} charts in {unwrap_s:.2} s", stats.charts);

    let materials = Materials::new(&mesh);
    let t = Instant::now();
    let mut gbuffers = Vec::new();
    let mut images = Vec::new();
    for cam in ViewSet::Objaverse10.cameras() {
        gbuffers.push(GBuffer::render(&mesh, &cam, view_size, view_size));
        let passes = [Pass::Albedo, Pass::RoughnessMetallic, Pass::Bump];
        let out = render_view(&mesh, &materials, &cam, &passes, &Lighting::default(), None, &ViewOptions { size: view_size, ..ViewOptions::default() });
        images.push(out.into_iter().map(|(_, img)| img).collect::<Vec<_>>());
    }
    let render_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let atlas = UvAtlas::new(&mesh, atlas_size);
    let atlas_s = t.elapsed().as_secs_f64();
    let refs: Vec<Vec<&matany_render::Image>> = images.iter().map(|v| v.iter().collect()).collect();
    let views: Vec<BakeView<'_>> = gbuffers.iter().zip(&refs).map(|(g, i)| BakeView { gbuffer: g, images: i }).collect();
    let t = Instant::now();
    let mut baked = bake(&atlas, &views, &BakeOptions::materials());
    let bake_s = t.elapsed().as_secs_f64();
    let chart = (0..atlas.len()).filter(|&i| atlas.in_chart(i)).count();
    let covered = (0..atlas.len()).filter(|&i| atlas.in_chart(i) && baked.known(i)).count();
    let t = Instant::now();
    let known = baked.known_mask();
    let mut k = known.clone();
    let mut maps: Vec<&mut matany_render::Image> = baked.maps.iter_mut().collect();
    let filled = [fill_all_maps(&mut maps, &mut k, &atlas, 8)];
    assert!(k.iter().all(|&b| b));
    let fill_s = t.elapsed().as_secs_f64();
    let threads = rayon::current_num_threads();
    println!("UV space: 10 objaverse views at {view_size}² (albedo, rm, bump) into a {atlas_size}² atlas of a 100,000-triangle mesh, {threads} threads\n");
    println!("| stage | seconds |");
    println!("|---|---:|");
    println!("| (not timed below) unwrap at {atlas_size}², {} charts | {unwrap_s:.2} |", stats.charts);
    println!("| (not timed below) render 10 G-buffers + 3 material passes at {view_size}² | {render_s:.2} |");
    println!("| rasterize the atlas (triangle, barycentrics, position, normal) | {atlas_s:.2} |");
    println!("| bake 10 views × 3 maps, depth-tested, cos-weighted (k = 1, 1, 6) | {bake_s:.2} |");
    println!("| pad (8 texels) and fill 3 maps (3D holes + nearest seed) | {fill_s:.2} |");
    println!("| **bake + pad + fill** | **{:.2}** |", atlas_s + bake_s + fill_s);
    println!(
        "\n{covered} of {chart} chart texels ({:.3} %) seen by some view; {} holes filled from 3D neighbours, {} gutter texels, {} by nearest seed.",
        100.0 * covered as f64 / chart as f64,
        filled[0].holes_3d,
        filled[0].padded,
        filled[0].voronoi
    );
}
