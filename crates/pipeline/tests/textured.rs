//! Textured inputs read their prompt, slot names and overrides: each part gets its class's
//! roughness and metalness from the procedural library while the albedo stays as given.
#![allow(clippy::unwrap_used, missing_docs)]

use matany_mesh::rng::Rng;
use matany_mesh::{Mesh, procedural};
use matany_pipeline::procedural::library::find;
use matany_pipeline::textured::{Cue, PLAIN_METAL_METALLIC, ROUGHNESS_WEIGHT, bare_metal};
use matany_pipeline::{InputKind, MaterialEstimator, MaterialMaps, PaintOptions, Painted, PipelineError, ViewCondition, paint};
use matany_texture::UvAtlas;

/// An estimator whose estimates are all replaced by the prior (what the compact models are
/// for albedo inputs): `paint` never runs it.
struct PriorOnly;

impl MaterialEstimator for PriorOnly {
    fn id(&self) -> String {
        "prior".into()
    }

    fn view_size(&self) -> u32 {
        32
    }

    fn estimate(&self, _view: &ViewCondition<'_>, _steps: usize, _rng: &mut Rng) -> Result<MaterialMaps, PipelineError> {
        panic!("a prior-only estimator is never asked to estimate");
    }

    fn shrinkage(&self) -> matany_pipeline::Shrinkage {
        matany_pipeline::Shrinkage { prior_roughness: 0.61, prior_metallic: 0.0, roughness: 0.0, metallic: 0.0, metallic_threshold: 0.0, bump: 0.0 }
    }
}

/// Spheres side by side, sphere k at height `heights[k]` with radius `radii[k]`, each in its
/// own cell of a 3×2 UV grid (no overlap: the input's UVs are the atlas), all reading one
/// checker texture of two greys a bare metal could have. `slots` gives each sphere's material
/// slot name; one name for all puts every sphere in that one slot.
fn spheres(slots: &[&str], heights: &[f32], radii: &[f32]) -> (Mesh, image::RgbaImage) {
    spheres_with(slots, heights, radii, |x, y| if (x / 6 + y / 6) % 2 == 0 { [190, 190, 195] } else { [120, 120, 125] })
}

/// [`spheres`] with the texel colour (sRGB) `color` gives at each texel of the 96×64 texture.
fn spheres_with(slots: &[&str], heights: &[f32], radii: &[f32], color: impl Fn(u32, u32) -> [u8; 3]) -> (Mesh, image::RgbaImage) {
    let mut m = Mesh::default();
    for (k, (&y, &r)) in heights.iter().zip(radii).enumerate() {
        let s = procedural::uv_sphere(12, 24, r);
        let base = m.positions.len() as u32;
        let (cx, cy) = ((k % 3) as f32, (k / 3) as f32);
        m.positions.extend(s.positions.iter().map(|p| [p[0] + k as f32 * 0.7, p[1] + y, p[2]]));
        m.normals.extend(&s.normals);
        if m.uv_sets.is_empty() {
            m.uv_sets.push(Vec::new());
        }
        m.uv_sets[0].extend(s.uv_sets[0].iter().map(|uv| [(cx + 0.05 + 0.9 * uv[0]) / 3.0, (cy + 0.05 + 0.9 * uv[1]) / 2.0]));
        m.triangles.extend(s.triangles.iter().map(|t| t.map(|v| v + base)));
        let slot = if slots.len() == 1 { 0 } else { k as u32 };
        m.material_ids.extend(std::iter::repeat_n(slot, s.triangles.len()));
    }
    let img = image::RgbaImage::from_fn(96, 64, |x, y| {
        let [r, g, b] = color(x, y);
        image::Rgba([r, g, b, 255])
    });
    m.textures = vec![matany_mesh::Texture { name: "checker".into(), image: std::sync::Arc::new(image::DynamicImage::ImageRgba8(img.clone())), source: None }];
    m.materials = slots
        .iter()
        .map(|&name| matany_mesh::Material { name: name.into(), base_color_texture: Some(matany_mesh::TextureRef::uv0(0)), ..matany_mesh::Material::default() })
        .collect();
    m.normalize();
    (m, img)
}

fn run(mesh: &Mesh, prompt: &str, overrides: &[(&str, &str)]) -> Painted {
    let options = PaintOptions {
        kind: Some(InputKind::Albedo),
        uv_size: 128,
        prompt: prompt.into(),
        part_materials: overrides.iter().map(|&(p, m)| (p.to_string(), m.to_string())).collect(),
        ..PaintOptions::default()
    };
    paint(mesh, &PriorOnly, None, None, &options, &mut matany_pipeline::Silent).unwrap()
}

/// The painted map's mean (roughness, metallic) over the texels of the triangles `of` picks,
/// read through the input's UVs (which are the atlas: they do not overlap).
fn values(painted: &Painted, mesh: &Mesh, of: impl Fn(usize) -> bool) -> (f32, f32) {
    let atlas = UvAtlas::new(mesh, painted.rm.width);
    let (mut r, mut m, mut n) = (0.0, 0.0, 0.0);
    for i in 0..atlas.len() {
        if atlas.in_chart(i) && of(atlas.triangle[i] as usize) {
            let p = painted.rm.pixels[i];
            (r, m, n) = (r + p[1], m + p[2], n + 1.0);
        }
    }
    assert!(n > 50.0, "{n} texels");
    (r / n, m / n)
}

/// The texels of the output's base colour, as the GLB carries them.
fn albedo_bytes(painted: &Painted) -> Vec<Vec<u8>> {
    painted.mesh.materials.iter().map(|m| painted.mesh.textures[m.base_color_texture.unwrap().texture].image.to_rgba8().into_raw()).collect()
}

#[test]
fn slots_named_for_materials_get_their_class_values_with_the_albedo_kept() {
    let names = ["steel", "gold", "wood", "glass", "leather", "rubber"];
    let (mesh, img) = spheres(&names, &[0.0; 6], &[0.3; 6]);
    let painted = run(&mesh, "", &[]);
    let mut roughness = Vec::new();
    for (k, name) in names.iter().enumerate() {
        let def = find(name).unwrap();
        let (r, m) = values(&painted, &mesh, |t| mesh.material_ids[t] == k as u32);
        // Between the constants' 0.61 and the class's range, on the range's side.
        let (lo, hi) = def.roughness;
        let toward = 0.61 + ROUGHNESS_WEIGHT * ((lo + hi) / 2.0 - 0.61);
        assert!((r - toward).abs() < 0.01, "{name}: roughness {r}, its class's range {lo}..{hi}");
        assert!((m - def.metallic).abs() < 0.02, "{name}: metallic {m}, the class has {}", def.metallic);
        roughness.push(r);
    }
    // Glass glossier than gold, gold than steel, steel than wood; rubber matte.
    let [steel, gold, wood, glass, _, rubber] = roughness[..] else { unreachable!() };
    assert!(glass < gold && gold < steel && steel < wood && wood < 0.61 && rubber > steel, "{roughness:?}");
    // Metals and dielectrics apart, as the classes say.
    let metal = |k: u32| values(&painted, &mesh, |t| mesh.material_ids[t] == k).1;
    assert!(metal(0) > 0.98 && metal(1) > 0.98 && metal(2) < 0.02 && metal(3) < 0.02);
    // The albedo is the user's, byte for byte, and every slot keeps its name.
    assert!(albedo_bytes(&painted).iter().all(|b| b == img.as_raw()));
    assert_eq!(painted.mesh.materials.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(), names);
    // report.json's parts: each slot's class and the cue it came from.
    let report = painted.materials.as_ref().unwrap();
    for (part, name) in report.parts.iter().zip(names) {
        assert_eq!((part.part.as_str(), part.material.as_deref(), part.cue), (name, Some(find(name).unwrap().name), Cue::SlotName));
    }
}

/// One steel-coloured sphere in slot `slot` whose texture is bare grey metal on its left
/// third, red paint in the middle and black rubber on the right.
fn banded(slot: &str) -> (Mesh, image::RgbaImage) {
    spheres_with(&[slot], &[0.0], &[0.3], |x, _| match (x % 32) / 11 {
        0 => [170, 172, 176],
        1 => [170, 30, 25],
        _ => [22, 22, 22],
    })
}

/// [`banded`]'s mean (roughness, metallic) per band (grey, red, black), away from the band
/// edges (the texture is sampled bilinearly).
fn bands(painted: &Painted, mesh: &Mesh) -> [(f32, f32); 3] {
    let atlas = UvAtlas::new(mesh, painted.rm.width);
    let mut bands = [(0.0f32, 0.0f32, 0usize); 3];
    for i in 0..atlas.len() {
        let x = ((i as u32 % atlas.size) as f32 + 0.5) / atlas.size as f32 * 96.0 % 32.0;
        let k = (x / 11.0) as usize;
        let inside = [0.0, 11.0, 22.0, 32.0].iter().all(|edge| (x - edge).abs() > 2.0);
        if atlas.in_chart(i) && inside {
            let [_, r, m, _] = painted.rm.pixels[i];
            bands[k] = (bands[k].0 + r, bands[k].1 + m, bands[k].2 + 1);
        }
    }
    bands.map(|(r, m, n)| {
        assert!(n > 20, "{n} texels");
        (r / n as f32, m / n as f32)
    })
}

#[test]
fn a_metal_part_is_metal_only_where_its_albedo_can_be_bare_metal() {
    // A steel part textured bare grey, red paint and black rubber: only the grey is metal,
    // as the gate says.
    let (mesh, img) = banded("steel");
    let steel = find("steel").unwrap();
    let gate = |[r, g, b]: [u8; 3]| bare_metal([r, g, b].map(|c| matany_mesh::color::srgb_to_linear(c as f32 / 255.0)), steel);
    assert!(gate([170, 172, 176]) && !gate([170, 30, 25]) && !gate([22, 22, 22]));
    let painted = run(&mesh, "a steel bottle", &[]);
    let [(r0, m0), (r1, m1), (r2, m2)] = bands(&painted, &mesh);
    assert!(m0 > 0.98 && m1 < 0.02 && m2 < 0.02, "metallic per band (grey, red, black): {m0} {m1} {m2}");
    // The steel has its class's roughness; the paint and rubber are dielectrics nothing
    // names, with the constants' 0.61.
    let toward = 0.61 + ROUGHNESS_WEIGHT * ((steel.roughness.0 + steel.roughness.1) / 2.0 - 0.61);
    assert!((r0 - toward).abs() < 0.01 && (r1 - 0.61).abs() < 0.01 && (r2 - 0.61).abs() < 0.01, "roughness per band: {r0} {r1} {r2}");
    // The report says how much of the part is bare metal: about a third.
    let share = painted.materials.as_ref().unwrap().parts[0].bare_metal_share.unwrap();
    assert!((share - 1.0 / 3.0).abs() < 0.08, "bare metal share {share}");
    assert!(albedo_bytes(&painted).iter().all(|b| b == img.as_raw()));
}

#[test]
fn plain_metal_is_mostly_metal_where_bare_and_painted_metal_is_paint() {
    let (mesh, img) = banded("body");
    let paint_roughness = {
        let d = find("painted metal").unwrap();
        0.61 + ROUGHNESS_WEIGHT * ((d.roughness.0 + d.roughness.1) / 2.0 - 0.61)
    };
    // "metal" leaves the finish open: the grey that can be bare metal gets the hedged
    // metalness, the red paint and black rubber none, and all of it paint's roughness.
    let painted = run(&mesh, "a metal bottle", &[]);
    let [(r0, m0), (r1, m1), (r2, m2)] = bands(&painted, &mesh);
    assert!((m0 - PLAIN_METAL_METALLIC).abs() < 0.02 && m1 < 0.02 && m2 < 0.02, "metallic per band (grey, red, black): {m0} {m1} {m2}");
    assert!([r0, r1, r2].iter().all(|r| (r - paint_roughness).abs() < 0.01), "roughness per band: {r0} {r1} {r2}");
    let part = &painted.materials.as_ref().unwrap().parts[0];
    assert_eq!((part.material.as_deref(), part.metallic), (Some("painted metal"), PLAIN_METAL_METALLIC));
    assert!(part.bare_metal_share.is_some_and(|s| (s - 1.0 / 3.0).abs() < 0.08), "{part:?}");
    assert!(albedo_bytes(&painted).iter().all(|b| b == img.as_raw()));
    // Words that say paint ("painted", a colour over the metal) leave no metal at all.
    for prompt in ["a painted metal bottle", "a red metal bottle"] {
        let painted = run(&mesh, prompt, &[]);
        let metallic = bands(&painted, &mesh).map(|(_, m)| m);
        assert!(metallic.iter().all(|&m| m < 0.02), "{prompt}: metallic per band {metallic:?}");
        assert!(painted.materials.as_ref().unwrap().parts[0].bare_metal_share.is_none(), "{prompt}");
    }
}

#[test]
fn a_one_material_prompt_leaves_the_parts_the_file_names_after_other_materials() {
    // "a metal security light" speaks of its body: the slot the file calls glass stays glass,
    // and a slot whose name repeats the prompt's material takes the prompt's reading.
    let (mesh, _) = spheres(&["security_light", "security_light_glass", "metal_bracket"], &[0.0; 3], &[0.35, 0.3, 0.25]);
    let painted = run(&mesh, "a metal security light", &[]);
    let report = painted.materials.as_ref().unwrap();
    let classes: Vec<_> = report.parts.iter().map(|p| (p.part.as_str(), p.material.as_deref(), p.cue)).collect();
    let expected = [
        ("security_light", Some("painted metal"), Cue::Prompt),
        ("security_light_glass", Some("glass"), Cue::SlotName),
        ("metal_bracket", Some("painted metal"), Cue::Prompt),
    ];
    assert_eq!(classes, expected, "{report:?}");
    let (_, glass_metallic) = values(&painted, &mesh, |t| mesh.material_ids[t] == 1);
    assert!(glass_metallic < 0.02, "glass metallic {glass_metallic}");
    // Where the file names every part after another material, the prompt's own still lands
    // on the largest: "a gold barrel" on slots called wood and iron has gold staves.
    let (mesh, _) = spheres(&["wood", "iron"], &[0.0; 2], &[0.35, 0.25]);
    let painted = run(&mesh, "a gold barrel", &[]);
    let classes: Vec<_> = painted.materials.as_ref().unwrap().parts.iter().map(|p| (p.part.clone(), p.material.clone())).collect();
    assert_eq!(classes, [("wood".to_string(), Some("gold".to_string())), ("iron".to_string(), Some("iron".to_string()))]);
}

#[test]
fn a_prompts_metal_base_lands_on_the_bottom_piece_of_a_one_slot_mesh() {
    // A large shade above, a small base below, one material for both.
    let (mesh, img) = spheres(&["lamp"], &[0.9, -0.4], &[0.45, 0.25]);
    let painted = run(&mesh, "a stained glass lamp with a metal base", &[]);
    let half = mesh.triangles.len() / 2;
    let (top_r, top_m) = values(&painted, &mesh, |t| t < half);
    let (base_r, base_m) = values(&painted, &mesh, |t| t >= half);
    let glass = find("glass").unwrap();
    // Plain "metal" for a part after "with" is bare metal (the prompt reader's rule).
    let metal = find("steel").unwrap();
    let toward = |d: &matany_pipeline::procedural::library::MaterialDef| 0.61 + ROUGHNESS_WEIGHT * ((d.roughness.0 + d.roughness.1) / 2.0 - 0.61);
    assert!((top_r - toward(glass)).abs() < 0.01 && top_m < 0.02, "shade: roughness {top_r}, metallic {top_m}");
    assert!((base_r - toward(metal)).abs() < 0.01 && (base_m - metal.metallic).abs() < 0.02, "base: roughness {base_r}, metallic {base_m}");
    let report = painted.materials.as_ref().unwrap();
    let class_of = |k: usize| report.parts[k].material.clone();
    assert_eq!((class_of(0).as_deref(), class_of(1).as_deref()), (Some("glass"), Some(metal.name)));
    assert!(report.parts.iter().all(|p| p.cue == Cue::Prompt));
    assert!(albedo_bytes(&painted).iter().all(|b| b == img.as_raw()));
}

#[test]
fn part_material_overrides_apply_to_a_textured_input() {
    let (mesh, img) = spheres(&["shade", "base"], &[0.9, -0.4], &[0.45, 0.25]);
    let painted = run(&mesh, "", &[("base", "brass"), ("shade", "porcelain")]);
    let (r, m) = values(&painted, &mesh, |t| mesh.material_ids[t] == 1);
    let brass = find("brass").unwrap();
    assert!(r < 0.5 && m > 0.98, "base: roughness {r}, metallic {m} (brass {:?})", brass.roughness);
    let (r, m) = values(&painted, &mesh, |t| mesh.material_ids[t] == 0);
    assert!(r < 0.4 && m < 0.02, "shade: roughness {r}, metallic {m} (porcelain)");
    let report = painted.materials.as_ref().unwrap();
    assert!(report.parts.iter().all(|p| p.cue == Cue::Override));
    assert!(albedo_bytes(&painted).iter().all(|b| b == img.as_raw()));
    // An override naming no part is refused, not dropped.
    let options =
        PaintOptions { kind: Some(InputKind::Albedo), uv_size: 64, part_materials: vec![("handle".into(), "brass".into())], ..PaintOptions::default() };
    let err = paint(&mesh, &PriorOnly, None, None, &options, &mut matany_pipeline::Silent).err().unwrap();
    assert!(err.to_string().contains("no part \"handle\""), "{err}");
}

#[test]
fn without_a_cue_a_textured_input_gets_the_constants_as_before() {
    let (mesh, _) = spheres(&["lambert1", "Material.001"], &[0.0, 0.0], &[0.3, 0.3]);
    let painted = run(&mesh, "", &[]);
    assert!(painted.materials.is_none());
    assert!(painted.rm.pixels.iter().all(|p| p[1] == 0.61 && p[2] == 0.0));
    assert!(painted.mesh.materials.iter().all(|m| (m.roughness_factor, m.metallic_factor, m.metallic_roughness_texture) == (0.61, 0.0, None)));
}

#[test]
fn paint_refuses_a_mesh_that_breaks_the_mesh_invariants() {
    // A library caller's mesh with an index past its vertices: an error, not a panic.
    let (mut mesh, _) = spheres(&["steel"], &[0.0], &[0.3]);
    mesh.triangles[0][1] = mesh.positions.len() as u32 + 5;
    let options = PaintOptions { kind: Some(InputKind::Albedo), uv_size: 64, ..PaintOptions::default() };
    let err = paint(&mesh, &PriorOnly, None, None, &options, &mut matany_pipeline::Silent).err().unwrap();
    assert!(matches!(err, PipelineError::Invalid(_)) && err.to_string().contains("not usable"), "{err}");
}
