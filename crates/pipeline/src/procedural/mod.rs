//! The offline coarse texturer for texture-less meshes: the role SD-1.5 plays in the
//! paper's texture-less path, without a pretrained image model. The prompt, the mesh's
//! material slots (names and factors) and its parts decide which library material each part
//! gets (`prompt`, `parts`); the materials are solid textures evaluated per texel of the UV
//! atlas from the surface position and normal (`library`), so they have no seams and run
//! at any map size, wood grain along each piece's length, rust and dirt where the surface
//! is enclosed, wear on its edges.

pub mod library;
pub mod parts;
pub mod prompt;

use std::collections::HashMap;

use rayon::prelude::*;

use matany_mesh::Mesh;
use matany_mesh::color::linear_to_srgb;
use matany_mesh::rng::Rng;
use matany_render::Image;
use matany_render::bvh::Bvh;
use matany_render::math::{Vec3, dot, length, normalize_or, sub};
use matany_texture::light::sky_visibility_within;
use matany_texture::{SurfacePoint, UvAtlas};

use crate::error::PipelineError;
use library::{Instance, MaterialDef, Modifiers, NEUTRAL, Point, find};
use parts::{Segmentation, name_words, role_fit, segment};
use prompt::{Reading, read};

/// What a part was given, and why.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Assignment {
    /// The part's name (a material slot, or part1, part2, … by decreasing area).
    pub part: String,
    /// Triangles in it.
    pub triangles: usize,
    /// Its share of the surface.
    pub area_share: f32,
    /// The library material.
    pub material: String,
    /// Its modifiers.
    pub modifiers: Modifiers,
    /// Why this material.
    pub reason: String,
}

/// What the texturer did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ProceduralReport {
    /// How the parts were found.
    pub segmentation: String,
    /// Per part.
    pub assignments: Vec<Assignment>,
    /// What the prompt was read as.
    pub reading: Reading,
    /// Notes for the user (words not understood, fallbacks).
    pub notes: Vec<String>,
}

/// The maps the texturer made.
pub struct ProceduralMaps {
    /// sRGB albedo.
    pub albedo: Image,
    /// R = 1, G = roughness, B = metallic.
    pub rm: Image,
    /// Tangent-space normal map.
    pub bump: Image,
    /// Per texel: inside a chart.
    pub known: Vec<bool>,
    /// What was done.
    pub report: ProceduralReport,
}

/// Words that say how a material looks, not what it is: a slot called "iron" is the
/// prompt's "rusty iron".
pub(crate) const CONDITION_WORDS: &[&str] = &[
    "rusty",
    "rusted",
    "brushed",
    "polished",
    "painted",
    "stainless",
    "weathered",
    "old",
    "light",
    "dark",
    "matte",
    "glossy",
    "cast",
    "wrought",
    "sci-fi",
    "scifi",
    "terra",
];

/// Whether a slot name names `def`: a word of its name or of one of its phrases, other than
/// a condition word, is a word of the slot's name ("iron" in "iron_bands").
fn slot_names(slot: &str, def: &MaterialDef) -> bool {
    let words = name_words(slot);
    std::iter::once(def.name)
        .chain(def.words.iter().copied())
        .flat_map(|w| w.split(' '))
        .filter(|w| w.len() >= 3 && !CONDITION_WORDS.contains(w))
        .any(|w| words.iter().any(|s| s == w))
}

/// The library material a slot or node name names (the longest library word it contains).
fn named_material(name: &str, what: &str) -> Option<Choice> {
    let lower = name.to_ascii_lowercase();
    let named = library::LIBRARY
        .iter()
        .filter(|d| slot_names(name, d))
        .max_by_key(|d| std::iter::once(d.name).chain(d.words.iter().copied()).filter(|w| lower.contains(w)).map(str::len).max().unwrap_or(0))?;
    let painted = named.name == "painted metal" && lower.contains("paint");
    Some(Choice::new(*named, Modifiers { painted, ..Modifiers::default() }, Cue::of_name(what), format!("{what} name \"{name}\"")))
}

/// A material for a part from its slot alone (no prompt material for it): the slot's name
/// when it names one, else its factors (metallic → steel, otherwise a neutral dielectric in
/// its colour and roughness).
fn from_slot(slot: Option<&matany_mesh::Material>) -> Choice {
    let Some(m) = slot else { return Choice::new(NEUTRAL, Modifiers::default(), Cue::Default, "no prompt material and no slot: neutral".into()) };
    if let Some(named) = named_material(&m.name, "slot") {
        return named;
    }
    let c = m.base_color_factor;
    // Pure white is glTF's default factor (and what a file without colours has): no colour.
    let srgb = (c[..3] != [1.0; 3]).then(|| [c[0], c[1], c[2]].map(|v| linear_to_srgb(v.clamp(0.0, 1.0))));
    if m.metallic_factor >= 0.5 {
        Choice::new(find("steel").copied().unwrap_or(NEUTRAL), Modifiers::default(), Cue::Default, format!("slot \"{}\" is metallic", m.name))
    } else {
        let shift = m.roughness_factor.clamp(0.0, 1.0) - 0.55;
        let what = if srgb.is_some() { "colour and roughness" } else { "roughness" };
        Choice::new(NEUTRAL, Modifiers { color: srgb, roughness_shift: shift, ..Modifiers::default() }, Cue::Default, format!("slot \"{}\"'s {what}", m.name))
    }
}

/// A part's material: its class, the prompt's modifiers for it, what named it and why.
#[derive(Clone, Debug)]
pub struct Choice {
    /// The library class.
    pub def: MaterialDef,
    /// Colour, condition and finish from the prompt.
    pub modifiers: Modifiers,
    /// What named it.
    pub cue: Cue,
    /// Why, in words.
    pub reason: String,
}

impl Choice {
    fn new(def: MaterialDef, modifiers: Modifiers, cue: Cue, reason: String) -> Choice {
        Choice { def, modifiers, cue, reason }
    }
}

/// Where a part's material came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Cue {
    /// A word of the prompt.
    Prompt,
    /// The part's material slot name (alone, or matching a word of the prompt).
    SlotName,
    /// The part's node (or OBJ object) name (alone, or matching a word of the prompt).
    NodeName,
    /// `--part-material`.
    Override,
    /// Nothing named one: the slot's factors for a texture-less part, the constants for a
    /// textured one.
    Default,
}

impl Cue {
    /// The cue of a part name of kind `what` ("slot" or "node").
    fn of_name(what: &str) -> Cue {
        if what == "node" { Cue::NodeName } else { Cue::SlotName }
    }
}

/// Decides each part's material: what the prompt, the names and the overrides say
/// ([`cues`]), else what its slot's factors say.
fn assign(mesh: &Mesh, seg: &Segmentation, reading: &Reading, overrides: &[(String, String)]) -> Result<Vec<Choice>, PipelineError> {
    let slot_of = |p: &parts::Part| p.pieces.first().and_then(|&i| seg.pieces.get(i)).and_then(|pc| mesh.materials.get(pc.slot as usize));
    Ok(cues(mesh, seg, reading, overrides, Albedo::Painted)?
        .into_iter()
        .enumerate()
        .map(|(k, o)| o.unwrap_or_else(|| from_slot(slot_of(&seg.parts[k]))))
        .collect())
}

/// Whose albedo a part shows, which decides how far the file's material names beat a
/// prompt that names one material.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Albedo {
    /// The input's own (a textured input): a class changes only roughness and metalness, and
    /// the parts the file names after another material ("…_glass", "Fabric") keep theirs.
    /// On the training assets with their prompts that took roughness from 0.2031 to 0.2013
    /// (the ceiling lamp's glass slots 0.220 → 0.076).
    Kept,
    /// The class's (texture-less): a prompt that names its material ("a metal security
    /// light") paints every part with it. Letting the file's glass slots be glass there
    /// painted them in glass's colour against the assets' white globes: training albedo
    /// 0.2698 → 0.2839, relit 0.1675 → 0.1732.
    Painted,
}

/// Each part's material where the prompt, the part's slot or node name, or a
/// `--part-material` override names one; None where nothing does (a texture-less part then
/// goes by its slot's factors; a textured one keeps the constants).
pub fn cues(mesh: &Mesh, seg: &Segmentation, reading: &Reading, overrides: &[(String, String)], albedo: Albedo) -> Result<Vec<Option<Choice>>, PipelineError> {
    let lookup = |name: &str| {
        find(name).copied().ok_or_else(|| {
            PipelineError::Invalid(format!(
                "--part-material: unknown material \"{name}\" (one of: {})",
                library::LIBRARY.iter().map(|d| d.name).collect::<Vec<_>>().join(", ")
            ))
        })
    };
    let slot_of = |p: &parts::Part| p.pieces.first().and_then(|&i| seg.pieces.get(i)).and_then(|pc| mesh.materials.get(pc.slot as usize));
    // Parts named by the file (slots, nodes) may name their material.
    let named_parts = seg.method == "material slots" || seg.method == "nodes";
    let what = if seg.method == "nodes" { "node" } else { "slot" };
    let mut out: Vec<Option<Choice>> = vec![None; seg.parts.len()];
    let wanted: Vec<(MaterialDef, &prompt::Wanted)> = reading.wanted.iter().map(|w| (find(w.material).copied().unwrap_or(NEUTRAL), w)).collect();
    // Materials named only after "with" are for some parts: with no body material, the parts
    // they do not fit keep what their slot or node says (a neutral dielectric otherwise).
    let all_secondary = wanted.first().is_some_and(|(_, w)| w.secondary) && seg.parts.len() >= 2;
    match wanted.as_slice() {
        [] => {}
        [(d, w)] if !all_secondary => out = only_material(seg, named_parts.then_some(what), d, w, albedo),
        all => {
            let (main, rest) = if all_secondary { (None, all) } else { (all.first(), &all[1..]) };
            // Part names first: a slot or node called "iron" takes the prompt's iron.
            if named_parts {
                // By the entry's words or the prompt's own material words ("metal parts" read
                // as steel still names "MetalPartsMat"; "chair" in "a wicker chair" is the
                // object, and "WickerChair" names no material).
                let material_word = |x: &str| x.len() >= 3 && !CONDITION_WORDS.contains(&x) && library::is_material_word(x);
                let prompt_words: Vec<Vec<String>> =
                    wanted.iter().map(|(_, w)| name_words(&w.words).into_iter().filter(|x| material_word(x)).collect()).collect();
                for (k, p) in seg.parts.iter().enumerate() {
                    let part_words = name_words(&p.name);
                    if let Some(((d, w), _)) =
                        wanted.iter().zip(&prompt_words).find(|((d, _), pw)| slot_names(&p.name, d) || pw.iter().any(|x| part_words.contains(x)))
                    {
                        out[k] = Some(Choice::new(*d, w.modifiers, Cue::of_name(what), format!("{what} name \"{}\" matches \"{}\"", p.name, w.words)));
                    }
                }
            }
            // A part the file names after a material the prompt does not mention
            // ("RubberWoodMat" under "a leather helmet with metal parts") keeps it: the file
            // says more about that part than the prompt's fill does.
            let kept: Vec<bool> =
                seg.parts.iter().enumerate().map(|(k, p)| named_parts && out[k].is_none() && named_material(&p.name, what).is_some()).collect();
            // Then each secondary material to the parts its part word fits best, among those
            // still free (all parts but the largest may take one).
            for (d, w) in rest {
                if out.iter().any(|o| o.as_ref().is_some_and(|c| c.def.name == d.name && c.modifiers == w.modifiers)) {
                    continue;
                }
                let role = w.role.clone().unwrap_or_default();
                let free: Vec<usize> = (1..seg.parts.len()).filter(|&k| out[k].is_none() && !kept[k]).collect();
                let fits: Vec<(usize, f32)> = free.iter().map(|&k| (k, role_fit(&seg.parts[k], &role))).collect();
                let best = fits.iter().map(|f| f.1).fold(0.0f32, f32::max);
                if best <= 0.0 {
                    continue;
                }
                // Everything that fits about as well as the best (the four hoops are one
                // part; a barrel's lids and hoops are not alike).
                for (k, f) in fits {
                    if f >= 0.9 * best {
                        let why =
                            if role.is_empty() { format!("\"{}\" goes to the smaller parts", w.words) } else { format!("\"{}\" fits its {role}", w.words) };
                        out[k] = Some(Choice::new(*d, w.modifiers, Cue::Prompt, why));
                    }
                }
            }
            match main {
                Some((main, mw)) => {
                    for (_, o) in out.iter_mut().enumerate().filter(|(k, o)| o.is_none() && !kept[*k]) {
                        *o = Some(Choice::new(*main, mw.modifiers, Cue::Prompt, format!("the prompt's main material (\"{}\")", mw.words)));
                    }
                }
                // Nothing fitted: the one material the prompt names is better than none.
                None if out.iter().all(Option::is_none) && !kept.contains(&true) => {
                    let (d, w) = &all[0];
                    for o in &mut out {
                        *o = Some(Choice::new(
                            *d,
                            w.modifiers,
                            Cue::Prompt,
                            format!("the prompt's only material (\"{}\"; no part fits \"{}\")", w.words, w.role.as_deref().unwrap_or("")),
                        ));
                    }
                }
                None => {}
            }
        }
    }
    let mut done: Vec<Option<Choice>> = out
        .into_iter()
        .enumerate()
        .map(|(k, o)| {
            o.or_else(|| (seg.method == "nodes").then(|| named_material(&seg.parts[k].name, "node")).flatten())
                .or_else(|| slot_of(&seg.parts[k]).and_then(|m| named_material(&m.name, "slot")))
        })
        .collect();
    for (part, material) in overrides {
        let k = seg.parts.iter().position(|p| p.name.eq_ignore_ascii_case(part)).ok_or_else(|| {
            PipelineError::Invalid(format!(
                "--part-material: no part \"{part}\" (parts: {})",
                seg.parts.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(", ")
            ))
        })?;
        // A class the user picks by name is what it says: "painted metal" is paint.
        let def = lookup(material)?;
        let painted = def.name == "painted metal";
        done[k] = Some(Choice::new(def, Modifiers { painted, ..Modifiers::default() }, Cue::Override, "chosen with --part-material".into()));
    }
    Ok(done)
}

/// Each part's material when the prompt names one material (`d`, read from `w`). `names`:
/// the word for the parts' names ("slot", "node") when the file names the parts.
///
/// Parts the file names after another material ("iron_bands", "security_light_glass", a toy
/// car's "Fabric") keep theirs where the prompt only implies its material ("a barrel": wood)
/// and, on a textured input, where it names it too ("a metal security light" speaks of its
/// body: [`Albedo`]). A prompt that names its material ("a gold barrel") has it somewhere: on
/// the largest part when the file names every part after another. A name that repeats the
/// prompt's material ("painted_wooden_cabinet_door" under "a painted wooden cabinet") takes
/// the prompt's reading (its colour, its condition).
fn only_material(seg: &Segmentation, names: Option<&str>, d: &MaterialDef, w: &prompt::Wanted, albedo: Albedo) -> Vec<Option<Choice>> {
    let repeats = |p: &parts::Part, n: &Choice| n.def.name == d.name || slot_names(&p.name, d);
    let implied = !slot_names(&w.words, d);
    let named: Vec<Option<Choice>> = seg
        .parts
        .iter()
        .map(|p| names.filter(|_| implied || albedo == Albedo::Kept).and_then(|what| named_material(&p.name, what)).filter(|n| !repeats(p, n)))
        .collect();
    let nowhere = named.iter().all(Option::is_some);
    named
        .into_iter()
        .enumerate()
        .map(|(k, named)| {
            let body = k == 0 && nowhere && !implied;
            Some(named.filter(|_| !body).unwrap_or_else(|| Choice::new(*d, w.modifiers, Cue::Prompt, format!("the prompt's only material (\"{}\")", w.words))))
        })
        .collect()
}

/// Per vertex: sky visibility (16 rays) and convexity, on positions welded so that split
/// vertices along a crease see both sides of it.
fn vertex_terms(mesh: &Mesh) -> (Vec<f32>, Vec<f32>) {
    let key = |p: Vec3| p.map(|c| (c * 1e5).round() as i64);
    let mut weld: HashMap<[i64; 3], u32> = HashMap::new();
    let ids: Vec<u32> = mesh
        .positions
        .iter()
        .map(|&p| {
            let n = weld.len() as u32;
            *weld.entry(key(p)).or_insert(n)
        })
        .collect();
    let w = weld.len();
    let mut pos = vec![[0.0f32; 3]; w];
    let mut nrm = vec![[0.0f32; 3]; w];
    for (v, &id) in ids.iter().enumerate() {
        pos[id as usize] = mesh.positions[v];
        let n = mesh.normals.get(v).copied().unwrap_or([0.0; 3]);
        for k in 0..3 {
            nrm[id as usize][k] += n[k];
        }
    }
    let nrm: Vec<Vec3> = nrm.into_iter().map(|n| normalize_or(n, [0.0, 1.0, 0.0])).collect();
    // Convexity: how far neighbours sit below the tangent plane, per unit distance.
    let mut sum = vec![0.0f32; w];
    let mut count = vec![0u32; w];
    for tri in &mesh.triangles {
        for e in 0..3 {
            let (a, b) = (ids[tri[e] as usize] as usize, ids[tri[(e + 1) % 3] as usize] as usize);
            for (i, j) in [(a, b), (b, a)] {
                let d = sub(pos[j], pos[i]);
                let l = length(d);
                if l > 1e-9 {
                    sum[i] += -dot(nrm[i], d) / l;
                    count[i] += 1;
                }
            }
        }
    }
    let convexity: Vec<f32> = (0..w).map(|i| if count[i] > 0 { (4.0 * sum[i] / count[i] as f32).clamp(-1.0, 1.0) } else { 0.0 }).collect();
    let bvh = Bvh::new(&mesh.positions, &mesh.triangles);
    let eps = mesh.bounds().map_or(1e-4, |b| length(b.extent()) * 2e-4);
    let points: Vec<Option<SurfacePoint>> =
        (0..w).map(|i| Some(SurfacePoint { triangle: 0, bary: [1.0, 0.0, 0.0], position: pos[i], normal: nrm[i], face_normal: nrm[i] })).collect();
    // Cavities are local: occluders within a fifth of the object's size.
    let open = sky_visibility_within(&bvh, &points, 16, eps, 0.2);
    (ids.iter().map(|&i| open[i as usize]).collect(), ids.iter().map(|&i| convexity[i as usize]).collect())
}

/// Settings of [`texture`].
#[derive(Clone, Debug, Default)]
pub struct ProceduralOptions {
    /// The prompt.
    pub prompt: String,
    /// (part, material) choices that override the rules.
    pub part_materials: Vec<(String, String)>,
    /// Seed of every variation (never of the assignment).
    pub seed: u64,
}

/// The library material of every triangle as [`texture`] chooses it: one name per part and
/// each triangle's part (what an evaluation needs to measure each material against the truth).
/// A part whose colour the prompt or its slot set is named "MATERIAL (given colour)": its
/// colour says nothing about the material's own.
pub fn triangle_materials(mesh: &Mesh, options: &ProceduralOptions) -> Result<(Vec<String>, Vec<u32>), PipelineError> {
    let seg = segment(mesh);
    let chosen = assign(mesh, &seg, &read(&options.prompt), &options.part_materials)?;
    let names = chosen.iter().map(|c| if c.modifiers.color.is_some() { format!("{} (given colour)", c.def.name) } else { c.def.name.to_string() }).collect();
    Ok((names, seg.part_of))
}

/// Per texel of `atlas`: how wide it is on the surface, in object units — the larger step to
/// its right or lower neighbour where that lies on the same surface, else the mean over the
/// atlas (texels at a chart's edge).
fn texel_footprints(atlas: &UvAtlas) -> Vec<f32> {
    let s = atlas.size as usize;
    let n = atlas.len();
    let near = 8.0 / atlas.size as f32;
    let step = |i: usize, j: usize| -> Option<f32> {
        let d = length(sub(atlas.position[j], atlas.position[i]));
        (j < n && atlas.in_chart(j) && d > 0.0 && d < near).then_some(d)
    };
    let own: Vec<Option<f32>> = (0..n)
        .into_par_iter()
        .map(|i| {
            if !atlas.in_chart(i) {
                return None;
            }
            let right = if (i + 1) % s != 0 { step(i, i + 1) } else { None };
            let down = if i + s < n { step(i, i + s) } else { None };
            match (right, down) {
                (Some(a), Some(b)) => Some(a.max(b)),
                (a, b) => a.or(b),
            }
        })
        .collect();
    let (sum, count) = own.iter().flatten().fold((0.0f64, 0usize), |(s, c), &d| (s + d as f64, c + 1));
    let mean = if count > 0 { (sum / count as f64) as f32 } else { 0.0 };
    own.into_iter().map(|d| d.unwrap_or(mean)).collect()
}

/// Strength of the normal map relative to the materials' heights: real normal maps are
/// mostly subtle.
const BUMP_GAIN: f32 = 0.5;

/// Paints `mesh` (normalized, with a unique UV0 atlas) procedurally into `atlas`.
pub fn texture(mesh: &Mesh, atlas: &UvAtlas, options: &ProceduralOptions) -> Result<ProceduralMaps, PipelineError> {
    let reading = read(&options.prompt);
    let mut notes = Vec::new();
    if !reading.unknown.is_empty() {
        notes.push(format!(
            "no material in the prompt is known ({}); using the mesh's material slots, else a neutral grey dielectric",
            reading.unknown.join(", ")
        ));
    }
    let seg = segment(mesh);
    let chosen = assign(mesh, &seg, &reading, &options.part_materials)?;
    let instances: Vec<Instance> =
        chosen.iter().enumerate().map(|(k, c)| Instance::new(&c.def, c.modifiers, &mut Rng::child(options.seed, k as u64))).collect();
    let assignments = seg
        .parts
        .iter()
        .zip(&chosen)
        .map(|(p, c)| Assignment {
            part: p.name.clone(),
            triangles: p.triangles,
            area_share: p.area_share,
            material: c.def.name.to_string(),
            modifiers: c.modifiers,
            reason: c.reason.clone(),
        })
        .collect();
    let (openness, convexity) = vertex_terms(mesh);
    let size = atlas.size;
    let n = atlas.len();
    let footprint = texel_footprints(atlas);
    let samples: Vec<Option<library::Sample>> = (0..n)
        .into_par_iter()
        .map(|i| {
            if !atlas.in_chart(i) {
                return None;
            }
            let t = atlas.triangle[i] as usize;
            let tri = mesh.triangles[t];
            let b = atlas.bary[i];
            let interp = |v: &[f32]| tri.iter().zip(b).map(|(&k, w)| v[k as usize] * w).sum::<f32>();
            let piece = &seg.pieces[seg.piece_of[t] as usize];
            let pt = Point {
                position: atlas.position[i],
                normal: atlas.normal[i],
                axis: piece.axis,
                centre: piece.centre,
                openness: interp(&openness),
                convexity: interp(&convexity),
                footprint: footprint[i],
            };
            Some(instances[seg.part_of[t] as usize].sample(&pt))
        })
        .collect();
    let mut albedo = Image::new(size, size, [1.0; 4]);
    let mut rm = Image::new(size, size, [1.0, 0.5, 0.0, 1.0]);
    let mut bump = Image::new(size, size, [0.5, 0.5, 1.0, 1.0]);
    let known: Vec<bool> = samples.iter().map(Option::is_some).collect();
    // Tangent-space normals from the heights by central differences in the atlas, over
    // neighbours on the same surface (a neighbour texel across a seam is elsewhere in 3D),
    // per unit of surface distance. Rows grow downward and tangent +Y points up the image.
    let s = size as i64;
    let height = |x: i64, y: i64, i: usize| -> Option<(f32, Vec3)> {
        if x < 0 || y < 0 || x >= s || y >= s {
            return None;
        }
        let j = (y * s + x) as usize;
        let h = samples[j]?.height;
        let d = length(sub(atlas.position[j], atlas.position[i]));
        (d < 8.0 / size as f32 && d > 0.0).then_some((h, atlas.position[j]))
    };
    let normals: Vec<[f32; 3]> = (0..n)
        .into_par_iter()
        .map(|i| {
            let Some(c) = samples[i] else { return [0.5, 0.5, 1.0] };
            let (x, y) = ((i as i64) % s, (i as i64) / s);
            let slope = |a: Option<(f32, Vec3)>, b: Option<(f32, Vec3)>| -> f32 {
                match (a, b) {
                    (Some((ha, pa)), Some((hb, pb))) => (hb - ha) / length(sub(pb, pa)).max(1e-9),
                    (Some((ha, pa)), None) => (c.height - ha) / length(sub(atlas.position[i], pa)).max(1e-9),
                    (None, Some((hb, pb))) => (hb - c.height) / length(sub(pb, atlas.position[i])).max(1e-9),
                    (None, None) => 0.0,
                }
            };
            let du = slope(height(x - 1, y, i), height(x + 1, y, i));
            let dv = slope(height(x, y + 1, i), height(x, y - 1, i));
            let nv = normalize_or([-du * BUMP_GAIN, -dv * BUMP_GAIN, 1.0], [0.0, 0.0, 1.0]);
            nv.map(|v| v * 0.5 + 0.5)
        })
        .collect();
    for i in 0..n {
        if let Some(smp) = samples[i] {
            albedo.pixels[i] = [linear_to_srgb(smp.albedo[0]), linear_to_srgb(smp.albedo[1]), linear_to_srgb(smp.albedo[2]), 1.0];
            rm.pixels[i] = [1.0, smp.roughness, smp.metallic, 1.0];
            let nv = normals[i];
            bump.pixels[i] = [nv[0], nv[1], nv[2], 1.0];
        }
    }
    Ok(ProceduralMaps { albedo, rm, bump, known, report: ProceduralReport { segmentation: seg.method.to_string(), assignments, reading, notes } })
}

#[cfg(test)]
mod tests;
