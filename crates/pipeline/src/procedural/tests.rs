use matany_mesh::uv::{UnwrapOptions, unwrap};

use super::*;

/// The example barrel, unwrapped, normalized, with its atlas at `size`.
fn barrel(merged: bool, size: u32) -> (Mesh, UvAtlas) {
    let mut m = matany_mesh::procedural::barrel();
    if merged {
        m.material_ids.iter_mut().for_each(|id| *id = 0);
        m.materials.truncate(1);
        m.materials[0].name = "barrel".into();
    }
    m.normalize();
    let (m, _) = unwrap(&m, &UnwrapOptions::for_size(size), &|_, _, _| true).expect("unwrap");
    let atlas = UvAtlas::new(&m, size);
    (m, atlas)
}

/// (planks, bands): per chart texel whether it lies on an iron hoop of the example (the
/// generator's own labels, which the texturer never sees when the slots are merged).
fn labels(atlas: &UvAtlas, iron: &[bool]) -> Vec<Option<bool>> {
    (0..atlas.len()).map(|i| atlas.in_chart(i).then(|| iron[atlas.triangle[i] as usize])).collect()
}

fn fraction(v: impl Iterator<Item = bool>) -> f32 {
    let (mut yes, mut n) = (0usize, 0usize);
    for b in v {
        yes += b as usize;
        n += 1;
    }
    yes as f32 / n.max(1) as f32
}

fn check_wood_and_rusty_iron(merged: bool) {
    let (mesh, atlas) = barrel(merged, 256);
    // Which triangles are hoops: the unmerged example's slot 1 (triangle order survives
    // unwrapping).
    let original = barrel(false, 256).0;
    let iron: Vec<bool> = original.material_ids.iter().map(|&m| m == 1).collect();
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a wooden barrel with rusty iron bands".into(), ..Default::default() }).expect("texture");
    let lab = labels(&atlas, &iron);
    let texels = |band: bool| -> Vec<usize> { (0..atlas.len()).filter(|&i| lab[i] == Some(band)).collect() };
    // Planks: brown wood, not metal.
    let plank_metal = fraction(texels(false).into_iter().map(|i| maps.rm.pixels[i][2] < 0.1));
    assert!(plank_metal >= 0.95, "merged {merged}: {plank_metal} of plank texels have metallic < 0.1; {:?}", maps.report.assignments);
    let brown = fraction(texels(false).into_iter().map(|i| {
        let a = maps.albedo.pixels[i];
        a[0] > a[1] && a[1] > a[2] && a[0] - a[2] > 0.1
    }));
    assert!(brown >= 0.9, "merged {merged}: {brown} of plank texels are brown");
    // Bands: iron, with rust where the metal is gone; rust is rougher.
    let band: Vec<usize> = texels(true);
    let metal: Vec<usize> = band.iter().copied().filter(|&i| maps.rm.pixels[i][2] > 0.7).collect();
    let rust: Vec<usize> = band
        .iter()
        .copied()
        .filter(|&i| {
            let a = maps.albedo.pixels[i];
            maps.rm.pixels[i][2] <= 0.7 && a[0] > a[2] + 0.1
        })
        .collect();
    assert!(
        metal.len() as f32 >= 0.5 * band.len() as f32,
        "merged {merged}: {} of {} band texels are metal; {:?}",
        metal.len(),
        band.len(),
        maps.report.assignments
    );
    assert!(
        (metal.len() + rust.len()) as f32 >= 0.9 * band.len() as f32,
        "merged {merged}: band texels are metal or rust ({} + {} of {})",
        metal.len(),
        rust.len(),
        band.len()
    );
    assert!(!rust.is_empty(), "merged {merged}: the iron is rusty somewhere");
    let mean_r = |v: &[usize]| v.iter().map(|&i| maps.rm.pixels[i][1]).sum::<f32>() / v.len().max(1) as f32;
    assert!(mean_r(&rust) > mean_r(&metal) + 0.15, "merged {merged}: rust roughness {} vs metal {}", mean_r(&rust), mean_r(&metal));
}

#[test]
fn the_example_barrel_gets_wooden_planks_and_rusty_iron_bands() {
    check_wood_and_rusty_iron(false);
}

#[test]
fn segmentation_alone_finds_the_bands_when_the_slots_are_merged() {
    check_wood_and_rusty_iron(true);
}

#[test]
fn a_gold_barrel_is_gold_everywhere() {
    let (mesh, atlas) = barrel(false, 128);
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a gold barrel".into(), ..Default::default() }).expect("texture");
    let chart: Vec<usize> = (0..atlas.len()).filter(|&i| atlas.in_chart(i)).collect();
    let metal = fraction(chart.iter().map(|&i| maps.rm.pixels[i][2] > 0.9));
    let golden = fraction(chart.iter().map(|&i| {
        let a = maps.albedo.pixels[i];
        a[0] > 0.8 && a[2] < 0.8 * a[0]
    }));
    assert!(metal >= 0.9 && golden >= 0.9, "metal {metal}, golden {golden}");
}

#[test]
fn grain_runs_along_the_planks() {
    // On a stave (a piece whose axis runs up through its own centre line), wood changes more
    // across its length than along it.
    let wood = Instance::new(find("wood").unwrap_or(&NEUTRAL), Modifiers::default(), &mut Rng::new(4));
    let at = |x: f32, y: f32| {
        wood.sample(&Point {
            position: [0.38, y, x],
            normal: [1.0, 0.0, 0.0],
            axis: [0.0, 1.0, 0.0],
            centre: [0.38, 0.5, 0.0],
            openness: 1.0,
            convexity: 0.0,
            footprint: 0.0,
        })
        .albedo[0]
    };
    let (mut along, mut across) = (0.0, 0.0);
    for k in 0..200 {
        let (x, y) = (-0.05 + 0.0005 * k as f32, 0.1 + 0.004 * k as f32);
        along += (at(x, y + 0.01) - at(x, y)).abs();
        across += (at(x + 0.01, y) - at(x, y)).abs();
    }
    assert!(across > 1.5 * along, "across {across}, along {along}");
}

#[test]
fn an_unknown_word_gives_a_neutral_material_and_a_note() {
    let (mut mesh, _) = barrel(true, 64);
    mesh.materials[0].name = "Material.001".into();
    let atlas = UvAtlas::new(&mesh, 64);
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a flumph".into(), ..Default::default() }).expect("texture");
    assert!(maps.report.notes.iter().any(|n| n.contains("flumph")), "{:?}", maps.report.notes);
    assert!(maps.report.assignments.iter().all(|a| a.material == "neutral"), "{:?}", maps.report.assignments);
}

#[test]
fn the_seed_changes_the_variation_not_the_assignment_and_is_repeatable() {
    let (mesh, atlas) = barrel(false, 64);
    let run = |seed: u64| {
        texture(&mesh, &atlas, &ProceduralOptions { prompt: "a wooden barrel with rusty iron bands".into(), seed, ..Default::default() }).expect("texture")
    };
    let (a, b, c) = (run(1), run(1), run(2));
    assert_eq!(a.albedo.pixels, b.albedo.pixels);
    assert_eq!(a.rm.pixels, b.rm.pixels);
    assert_ne!(a.albedo.pixels, c.albedo.pixels);
    let names = |m: &ProceduralMaps| m.report.assignments.iter().map(|x| (x.part.clone(), x.material.clone())).collect::<Vec<_>>();
    assert_eq!(names(&a), names(&c));
}

#[test]
fn part_materials_override_the_rules_and_bad_names_are_refused() {
    let (mesh, atlas) = barrel(false, 64);
    let opts =
        |pm: Vec<(String, String)>| ProceduralOptions { prompt: "a wooden barrel with rusty iron bands".into(), part_materials: pm, ..Default::default() };
    let maps = texture(&mesh, &atlas, &opts(vec![("iron".into(), "gold".into())])).expect("texture");
    assert!(maps.report.assignments.iter().any(|a| a.part == "iron" && a.material == "gold"));
    let e = texture(&mesh, &atlas, &opts(vec![("lid".into(), "gold".into())])).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("no part \"lid\"") && e.contains("wood"), "{e}");
    let e = texture(&mesh, &atlas, &opts(vec![("iron".into(), "unobtainium".into())])).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("unknown material") && e.contains("gold"), "{e}");
}

#[test]
fn a_marble_statue_is_pale_veined_stone_without_metal() {
    let mut mesh = matany_mesh::procedural::uv_sphere(32, 64, 0.45);
    mesh.normalize();
    let atlas = UvAtlas::new(&mesh, 128);
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a marble statue".into(), ..Default::default() }).expect("texture");
    let chart: Vec<usize> = (0..atlas.len()).filter(|&i| atlas.in_chart(i)).collect();
    assert!(chart.iter().all(|&i| maps.rm.pixels[i][2] < 0.05), "marble has no metal");
    let lum: Vec<f32> = chart
        .iter()
        .map(|&i| {
            let a = maps.albedo.pixels[i];
            0.2126 * a[0] + 0.7152 * a[1] + 0.0722 * a[2]
        })
        .collect();
    let mean = lum.iter().sum::<f32>() / lum.len() as f32;
    // Pale stone with dark veins: bright on average, a few texels much darker.
    let veins = lum.iter().filter(|&&l| l < mean - 0.15).count() as f32 / lum.len() as f32;
    assert!(mean > 0.75, "mean display luminance {mean}");
    assert!(veins > 0.005 && veins < 0.3, "{veins} of texels are vein-dark");
    let rough = chart.iter().map(|&i| maps.rm.pixels[i][1]).sum::<f32>() / chart.len() as f32;
    assert!((0.1..0.35).contains(&rough), "polished stone: roughness {rough}");
}

/// The example barrel as one material slot but three named nodes — staves, hoops and the two
/// lids — as a file from a modelling tool has them; with the per-triangle labels (0 stave,
/// 1 hoop, 2 lid) and its atlas.
fn barrel_with_nodes(names: [&str; 3], size: u32) -> (Mesh, UvAtlas, Vec<u8>) {
    let mut m = matany_mesh::procedural::barrel();
    let label: Vec<u8> = (0..m.triangle_count())
        .map(|t| {
            let [a, b, c] = m.corners(t);
            let n = matany_render::math::normalize(matany_render::math::cross(matany_render::math::sub(b, a), matany_render::math::sub(c, a)));
            if m.material_ids[t] == 1 {
                1
            } else if n[1].abs() > 0.9 {
                2
            } else {
                0
            }
        })
        .collect();
    m.nodes = names.iter().map(|n| matany_mesh::Node { name: n.to_string(), ..Default::default() }).collect();
    m.node_ids = label.iter().map(|&l| l as u32).collect();
    m.material_ids.iter_mut().for_each(|id| *id = 0);
    m.materials.truncate(1);
    m.materials[0].name = "Material.001".into();
    m.normalize();
    let (m, _) = unwrap(&m, &UnwrapOptions::for_size(size), &|_, _, _| true).expect("unwrap");
    let atlas = UvAtlas::new(&m, size);
    (m, atlas, label)
}

/// Per texel of `atlas`: the label of the triangle it lies on.
fn texel_labels(atlas: &UvAtlas, label: &[u8]) -> Vec<Option<u8>> {
    (0..atlas.len()).map(|i| atlas.in_chart(i).then(|| label[atlas.triangle[i] as usize])).collect()
}

#[test]
fn node_names_say_what_parts_are_made_of_when_the_prompt_does_not() {
    let (mesh, atlas, label) = barrel_with_nodes(["oak_staves", "iron_bands", "lids"], 128);
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a barrel".into(), ..Default::default() }).expect("texture");
    assert_eq!(maps.report.segmentation, "nodes");
    let lab = texel_labels(&atlas, &label);
    let metal = |l: u8| fraction((0..atlas.len()).filter(|&i| lab[i] == Some(l)).map(|i| maps.rm.pixels[i][2] > 0.7));
    assert!(metal(0) < 0.05, "staves: {} metal; {:?}", metal(0), maps.report.assignments);
    // Iron, rusty in places: mostly metal.
    assert!(metal(1) > 0.5, "bands: {} metal; {:?}", metal(1), maps.report.assignments);
    let staves = maps.report.assignments.iter().find(|a| a.part == "oak_staves").expect("a part per node");
    assert!(staves.material.contains("oak") || staves.material.contains("wood"), "{:?}", maps.report.assignments);
}

#[test]
fn a_part_the_file_names_after_the_prompt_s_part_word_takes_its_material() {
    let (mesh, atlas, label) = barrel_with_nodes(["Staves", "Hoops", "Lid"], 128);
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a wooden barrel with copper lids".into(), ..Default::default() }).expect("texture");
    let lab = texel_labels(&atlas, &label);
    let metal = |l: u8| fraction((0..atlas.len()).filter(|&i| lab[i] == Some(l)).map(|i| maps.rm.pixels[i][2] > 0.7));
    assert!(metal(2) > 0.8, "lids: {} metal; {:?}", metal(2), maps.report.assignments);
    // The hoops are small and as high up as the lids, but not named lids: wood.
    assert!(metal(1) < 0.05 && metal(0) < 0.05, "hoops {} / staves {} metal; {:?}", metal(1), metal(0), maps.report.assignments);
}

#[test]
fn a_material_named_only_after_with_goes_to_its_parts_and_the_rest_keep_their_names() {
    // "a … with copper lids" and no body material: only the lids are copper; the staves keep
    // the oak their node names, the hoops the iron theirs.
    let (mesh, atlas, label) = barrel_with_nodes(["oak_staves", "iron_hoops", "Lid"], 128);
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a keg with copper lids".into(), ..Default::default() }).expect("texture");
    let lab = texel_labels(&atlas, &label);
    let metal = |l: u8| fraction((0..atlas.len()).filter(|&i| lab[i] == Some(l)).map(|i| maps.rm.pixels[i][2] > 0.7));
    let part = |name: &str| maps.report.assignments.iter().find(|a| a.part == name).map(|a| a.material.clone()).unwrap_or_default();
    assert!(part("Lid").contains("copper") && metal(2) > 0.8, "lids: {} metal; {:?}", metal(2), maps.report.assignments);
    assert!(part("oak_staves").contains("oak") || part("oak_staves").contains("wood"), "{:?}", maps.report.assignments);
    assert!(metal(0) < 0.05, "staves: {} metal; {:?}", metal(0), maps.report.assignments);
    assert!(part("iron_hoops").contains("iron") && metal(1) > 0.5, "hoops: {} metal; {:?}", metal(1), maps.report.assignments);
    // A grip is the part named handle; the other parts are not rubber.
    let (mesh, atlas, _) = barrel_with_nodes(["frame", "handle", "plastic_cap"], 128);
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a tennis racquet with a rubber grip".into(), ..Default::default() }).expect("texture");
    let part = |name: &str| maps.report.assignments.iter().find(|a| a.part == name).map(|a| a.material.clone()).unwrap_or_default();
    assert!(part("handle").contains("rubber"), "{:?}", maps.report.assignments);
    assert!(!part("frame").contains("rubber") && part("plastic_cap").contains("plastic"), "{:?}", maps.report.assignments);
}

#[test]
fn camel_case_names_are_read_and_a_part_named_after_another_material_keeps_it() {
    // Names as modelling tools write them: "LeatherStaves" is the prompt's leather;
    // "CopperHoops" names a material the prompt does not mention and keeps it rather than
    // taking the prompt's fill or its "metal parts"; "LidMat" names nothing and gets the
    // metal the prompt gives the smaller parts.
    let (mesh, atlas, label) = barrel_with_nodes(["LeatherStaves", "CopperHoops", "LidMat"], 128);
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a leather drum with steel parts".into(), ..Default::default() }).expect("texture");
    let part = |name: &str| maps.report.assignments.iter().find(|a| a.part == name).map(|a| a.material.clone()).unwrap_or_default();
    assert_eq!(
        (part("LeatherStaves").as_str(), part("CopperHoops").as_str(), part("LidMat").as_str()),
        ("leather", "copper", "steel"),
        "{:?}",
        maps.report.assignments
    );
    let lab = texel_labels(&atlas, &label);
    let metal = |l: u8| fraction((0..atlas.len()).filter(|&i| lab[i] == Some(l)).map(|i| maps.rm.pixels[i][2] > 0.7));
    assert!(metal(0) < 0.05 && metal(1) > 0.9 && metal(2) > 0.9, "staves {} hoops {} lids {}", metal(0), metal(1), metal(2));
}

#[test]
fn metal_named_for_parts_is_bare_and_finds_the_part_the_file_calls_metal() {
    // "with metal parts" reads as bare steel (small metal parts are rarely painted), and the
    // node the file calls "MetalHoops" is the one it names, though "steel" is not in its name.
    let (mesh, atlas, label) = barrel_with_nodes(["LeatherStaves", "MetalHoops", "LidMat"], 128);
    let maps = texture(&mesh, &atlas, &ProceduralOptions { prompt: "a leather drum with metal parts".into(), ..Default::default() }).expect("texture");
    let part = |name: &str| maps.report.assignments.iter().find(|a| a.part == name).map(|a| a.material.clone()).unwrap_or_default();
    assert_eq!(
        (part("LeatherStaves").as_str(), part("MetalHoops").as_str(), part("LidMat").as_str()),
        ("leather", "steel", "leather"),
        "{:?}",
        maps.report.assignments
    );
    let lab = texel_labels(&atlas, &label);
    let metal = |l: u8| fraction((0..atlas.len()).filter(|&i| lab[i] == Some(l)).map(|i| maps.rm.pixels[i][2] > 0.7));
    assert!(metal(1) > 0.9 && metal(0) < 0.05 && metal(2) < 0.05, "staves {} hoops {} lids {}", metal(0), metal(1), metal(2));
}
