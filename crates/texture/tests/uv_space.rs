//! UV-space properties: a known surface colour baked from the reference views and projected
//! back, complete coverage of a convex mesh, padding that never touches charts, filling that
//! leaves nothing empty, 3D filling across seams, the CCM, and consistent region masks.
#![allow(clippy::unwrap_used, clippy::print_stderr, missing_docs)]

use std::f32::consts::PI;

use matany_mesh::uv::{UnwrapOptions, unwrap};
use matany_mesh::{Material, Mesh};
use matany_render::{GBuffer, Image, Lighting, Materials, Pass, ViewOptions, ViewSet, render_view};
use matany_texture::atlas::UvAtlas;
use matany_texture::bake::{BakeOptions, BakeView, bake};
use matany_texture::fill::{fill_all, fill_holes_3d, fill_voronoi, pad};
use matany_texture::masks::{MaskOptions, best_views, region_masks};
use matany_texture::project::project;

/// A smooth colour over the surface, in linear RGB.
fn colour(p: [f32; 3]) -> [f32; 4] {
    [0.5 + 0.4 * (5.0 * p[0]).sin(), 0.5 + 0.4 * (4.0 * p[1] + 1.0).cos(), 0.5 + 0.3 * (6.0 * p[2]).sin() * (3.0 * p[0]).cos(), 1.0]
}

/// A closed UV sphere (no texture coordinates), unwrapped into a fresh atlas, with vertex
/// colours from [`colour`]: the renderer shows exactly the interpolated vertex colours, so the
/// ground truth of every texel is known.
fn coloured_sphere(atlas: u32) -> Mesh {
    let (rings, segments) = (48u32, 96u32);
    let mut m = Mesh::default();
    for i in 1..rings {
        let theta = PI * i as f32 / rings as f32;
        for j in 0..segments {
            let phi = 2.0 * PI * j as f32 / segments as f32;
            m.positions.push([0.45 * theta.sin() * phi.cos(), 0.45 * theta.cos(), -0.45 * theta.sin() * phi.sin()]);
        }
    }
    let (north, south) = (m.positions.len() as u32, m.positions.len() as u32 + 1);
    m.positions.push([0.0, 0.45, 0.0]);
    m.positions.push([0.0, -0.45, 0.0]);
    let at = |i: u32, j: u32| (i - 1) * segments + j % segments;
    for j in 0..segments {
        m.triangles.push([north, at(1, j), at(1, j + 1)]);
        m.triangles.push([south, at(rings - 1, j + 1), at(rings - 1, j)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            m.triangles.push([at(i, j), at(i + 1, j), at(i, j + 1)]);
            m.triangles.push([at(i, j + 1), at(i + 1, j), at(i + 1, j + 1)]);
        }
    }
    m.material_ids = vec![0; m.triangles.len()];
    m.materials.push(Material { metallic_factor: 0.0, ..Material::default() });
    m.recompute_normals();
    m.colors = m.positions.iter().map(|&p| colour(p)).collect();
    let (u, _) = unwrap(&m, &UnwrapOptions::for_size(atlas), &|_, _, _| true).unwrap();
    u
}

fn truth(mesh: &Mesh, atlas: &UvAtlas, i: usize) -> [f32; 4] {
    let tri = mesh.triangles[atlas.triangle[i] as usize];
    let b = atlas.bary[i];
    let c = tri.map(|v| mesh.colors[v as usize]);
    std::array::from_fn(|k| b[0] * c[0][k] + b[1] * c[1][k] + b[2] * c[2][k])
}

/// Chart texels whose 3×3 neighbourhood is inside charts (away from seams).
fn interior(atlas: &UvAtlas, i: usize) -> bool {
    let s = atlas.size as usize;
    let (x, y) = (i % s, i / s);
    if x == 0 || y == 0 || x + 1 >= s || y + 1 >= s {
        return false;
    }
    (-1i64..=1).all(|dy| (-1i64..=1).all(|dx| atlas.in_chart(((y as i64 + dy) as usize) * s + (x as i64 + dx) as usize)))
}

struct Views {
    gbuffers: Vec<GBuffer>,
    albedo: Vec<Image>,
}

fn render_albedo(mesh: &Mesh, size: u32) -> Views {
    let materials = Materials::new(mesh);
    let mut views = Views { gbuffers: Vec::new(), albedo: Vec::new() };
    for cam in ViewSet::Objaverse10.cameras() {
        views.gbuffers.push(GBuffer::render(mesh, &cam, size, size));
        let opts = ViewOptions { size, ..ViewOptions::default() };
        views.albedo.push(render_view(mesh, &materials, &cam, &[Pass::Albedo], &Lighting::default(), None, &opts).remove(0).1);
    }
    views
}

#[test]
fn baking_known_colours_from_the_reference_views_reproduces_them_and_projects_back() {
    let mesh = coloured_sphere(256);
    let atlas = UvAtlas::new(&mesh, 256);
    let views = render_albedo(&mesh, 256);
    let images: Vec<[&Image; 1]> = views.albedo.iter().map(|a| [a]).collect();
    let bake_views: Vec<BakeView<'_>> = views.gbuffers.iter().zip(&images).map(|(g, i)| BakeView { gbuffer: g, images: i }).collect();
    let baked = bake(&atlas, &bake_views, &BakeOptions::default());

    // Every chart texel of this convex, closed mesh is seen by some reference view.
    let chart = (0..atlas.len()).filter(|&i| atlas.in_chart(i)).count();
    let known = (0..atlas.len()).filter(|&i| atlas.in_chart(i) && baked.known(i)).count();
    assert_eq!(known, chart, "coverage of a convex closed mesh must be complete");

    // Away from seams the baked colour is the surface colour (two bilinear resamplings of a
    // smooth function at comparable resolutions).
    let (mut total, mut worst, mut n) = (0.0f64, 0.0f32, 0);
    for i in 0..atlas.len() {
        if !interior(&atlas, i) {
            continue;
        }
        let (got, want) = (baked.maps[0].pixels[i], truth(&mesh, &atlas, i));
        let e = (0..3).map(|k| (got[k] - want[k]).abs()).fold(0.0, f32::max);
        total += e as f64;
        worst = worst.max(e);
        n += 1;
    }
    let mean = total / n as f64;
    eprintln!("bake error over {n} interior texels: mean {mean:.4}, worst {worst:.4}");
    assert!(mean < 0.01 && worst < 0.08, "mean {mean}, worst {worst}");

    // Projected back into a view, the UV map shows what the camera saw.
    let (proj, known_px) = project(&[&baked.maps[0]], &baked.known_mask(), &views.gbuffers[1], [1.0; 4]);
    let g = &views.gbuffers[1];
    let (mut total, mut count) = (0.0f64, 0);
    for i in 0..g.len() {
        if g.mask[i] > 0.0 && g.similarity[i] > 0.3 {
            assert!(known_px[i], "pixel {i} should be known");
            let (a, b) = (proj[0].pixels[i], views.albedo[1].pixels[i]);
            total += (0..3).map(|k| (a[k] - b[k]).abs() as f64).sum::<f64>() / 3.0;
            count += 1;
        }
    }
    let mean = total / count as f64;
    assert!(mean < 0.01, "projection error {mean}");
}

#[test]
fn padding_never_writes_inside_a_chart_and_filling_leaves_nothing_empty() {
    let mesh = coloured_sphere(128);
    let atlas = UvAtlas::new(&mesh, 128);
    let mut img = Image::new(128, 128, [0.0; 4]);
    let mut known = vec![false; atlas.len()];
    // Known: chart texels with even x (so every chart has holes inside).
    for i in 0..atlas.len() {
        if atlas.in_chart(i) && (i % 128) % 4 != 0 {
            img.pixels[i] = truth(&mesh, &atlas, i);
            known[i] = true;
        }
    }
    let before = img.clone();
    let known_before = known.clone();
    pad(&mut img, &mut known, &atlas, 4);
    for i in 0..atlas.len() {
        if atlas.in_chart(i) {
            assert_eq!(img.pixels[i], before.pixels[i], "padding wrote inside a chart at {i}");
            assert_eq!(known[i], known_before[i]);
        }
    }
    assert!(known.iter().filter(|&&k| k).count() > known_before.iter().filter(|&&k| k).count(), "padding grew the gutters");
    let mut img2 = before.clone();
    let mut known2 = known_before.clone();
    let stats = fill_all(&mut img2, &mut known2, &atlas, 4);
    assert!(known2.iter().all(|&k| k), "filling left empty texels");
    assert!(stats.holes_3d > 0 && stats.voronoi > 0, "{stats:?}");
    // Holes inside charts came back close to the surface colour.
    for i in 0..atlas.len() {
        if atlas.in_chart(i) && !known_before[i] {
            let (a, b) = (img2.pixels[i], truth(&mesh, &atlas, i));
            assert!((0..3).all(|k| (a[k] - b[k]).abs() < 0.08), "hole texel {i}: {a:?} vs {b:?}");
        }
    }
}

#[test]
fn three_d_filling_crosses_seams_where_uv_filling_cannot() {
    // Blank out every texel within 0.08 of a point that lies on a UV seam: in UV the hole is
    // split over charts far apart, on the surface it is one small disc.
    let mesh = coloured_sphere(256);
    let atlas = UvAtlas::new(&mesh, 256);
    let s = 256usize;
    // A seam point: a chart texel with a non-chart 4-neighbour, near the equator.
    let seam = (0..atlas.len())
        .find(|&i| {
            atlas.in_chart(i)
                && atlas.position[i][1].abs() < 0.05
                && [1i64, -1, 256, -256].iter().any(|d| {
                    let j = i as i64 + d;
                    j >= 0 && (j as usize) < atlas.len() && !atlas.in_chart(j as usize)
                })
        })
        .unwrap();
    let centre = atlas.position[seam];
    let near = |p: [f32; 3]| ((p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2) + (p[2] - centre[2]).powi(2)).sqrt() < 0.08;
    let mut img = Image::new(s as u32, s as u32, [0.0; 4]);
    let mut known = vec![false; atlas.len()];
    for i in 0..atlas.len() {
        if atlas.in_chart(i) && !near(atlas.position[i]) {
            img.pixels[i] = truth(&mesh, &atlas, i);
            known[i] = true;
        }
    }
    let holes: Vec<usize> = (0..atlas.len()).filter(|&i| atlas.in_chart(i) && !known[i]).collect();
    assert!(holes.len() > 50);
    let error = |img: &Image| {
        holes.iter().map(|&i| (0..3).map(|k| (img.pixels[i][k] - truth(&mesh, &atlas, i)[k]).abs()).fold(0.0f32, f32::max)).sum::<f32>() / holes.len() as f32
    };
    let (mut a, mut ka) = (img.clone(), known.clone());
    fill_holes_3d(&mut a, &mut ka, &atlas);
    let (mut b, mut kb) = (img.clone(), known.clone());
    fill_voronoi(&mut b, &mut kb);
    let (e3, e2) = (error(&a), error(&b));
    eprintln!("hole error: 3D fill {e3:.4}, UV nearest-seed fill {e2:.4}");
    assert!(e3 < 0.06, "{e3}");
    assert!(e3 <= e2, "3D fill {e3} should beat UV fill {e2}");
}

#[test]
fn ccm_texels_hold_their_triangle_s_interpolated_position() {
    let mesh = coloured_sphere(128);
    let atlas = UvAtlas::new(&mesh, 128);
    let ccm = atlas.ccm(5);
    let uv = mesh.uv0().unwrap();
    let mut checked = 0;
    for i in 0..atlas.len() {
        if !atlas.in_chart(i) {
            // Outside charts: white, or dilated colour, but never marked as surface.
            assert_eq!(ccm.pixels[i][3], 0.0);
            continue;
        }
        let t = mesh.triangles[atlas.triangle[i] as usize];
        // Barycentrics recomputed here from the texel centre and the triangle's UVs.
        let (x, y) = ((i % 128) as f32 + 0.5, (i / 128) as f32 + 0.5);
        let q = [x / 128.0, y / 128.0];
        let [a, b, c] = t.map(|v| uv[v as usize]);
        let d = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]);
        let l1 = ((q[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (q[1] - a[1])) / d;
        let l2 = ((b[0] - a[0]) * (q[1] - a[1]) - (q[0] - a[0]) * (b[1] - a[1])) / d;
        let l0 = 1.0 - l1 - l2;
        // The rasterizer snaps vertices to 1/256 texel, so centres within that of an edge may
        // fall either way.
        assert!(l0 > -0.02 && l1 > -0.02 && l2 > -0.02, "texel centre outside its triangle: {l0} {l1} {l2}");
        let p: [f32; 3] =
            std::array::from_fn(|k| l0 * mesh.positions[t[0] as usize][k] + l1 * mesh.positions[t[1] as usize][k] + l2 * mesh.positions[t[2] as usize][k]);
        for k in 0..3 {
            assert!((ccm.pixels[i][k] - (p[k] + 0.5)).abs() < 1e-3, "texel {i}: {:?} vs {p:?}", ccm.pixels[i]);
        }
        checked += 1;
    }
    assert!(checked > 5000);
    // Far from every chart the CCM is white.
    let far = (0..atlas.len()).filter(|&i| {
        let (x, y) = ((i % 128) as i64, (i / 128) as i64);
        (-6i64..=6).all(|dy| {
            (-6i64..=6).all(|dx| {
                let (nx, ny) = (x + dx, y + dy);
                nx < 0 || ny < 0 || nx >= 128 || ny >= 128 || !atlas.in_chart((ny * 128 + nx) as usize)
            })
        })
    });
    for i in far {
        assert_eq!(&ccm.pixels[i][..3], &[1.0, 1.0, 1.0]);
    }
}

#[test]
fn region_masks_partition_the_valid_pixels() {
    let mesh = coloured_sphere(128);
    let atlas = UvAtlas::new(&mesh, 128);
    let views = render_albedo(&mesh, 96);
    let gb: Vec<&GBuffer> = views.gbuffers.iter().collect();
    let best = best_views(&atlas, &gb, 2.5);
    // Bake only the front view, then look from 45°.
    let imgs = [&views.albedo[0]];
    let baked = bake(&atlas, &[BakeView { gbuffer: &views.gbuffers[0], images: &imgs }], &BakeOptions::default());
    let (_, known) = project(&[&baked.maps[0]], &baked.known_mask(), &views.gbuffers[1], [1.0; 4]);
    let m = region_masks(&views.gbuffers[1], &known, &best, 128, 1, &MaskOptions::default());
    let (mut n_new, mut n_update, mut n_keep) = (0, 0, 0);
    for i in 0..m.valid.len() {
        let count = m.new[i] as u8 + m.update[i] as u8 + m.keep[i] as u8;
        assert_eq!(count, m.valid[i] as u8, "pixel {i}: every valid pixel is in exactly one region");
        n_new += m.new[i] as usize;
        n_update += m.update[i] as usize;
        n_keep += m.keep[i] as usize;
    }
    // From 45° part of the sphere was never seen by the front view, part is seen best from
    // here, and part was seen better from the front.
    assert!(n_new > 100 && n_update > 100 && n_keep > 100, "{n_new} {n_update} {n_keep}");
    // The front view itself: everything it baked, it owns or keeps; nothing is new.
    let (_, known0) = project(&[&baked.maps[0]], &baked.known_mask(), &views.gbuffers[0], [1.0; 4]);
    let m0 = region_masks(&views.gbuffers[0], &known0, &best, 128, 0, &MaskOptions::default());
    let new0 = m0.new.iter().filter(|&&b| b).count();
    assert!(new0 * 50 < m0.valid.iter().filter(|&&b| b).count(), "{new0}");
}
