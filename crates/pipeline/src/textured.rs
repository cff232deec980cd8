//! Textured inputs (albedo-only, generated, de-lit scans): the albedo is the user's and is
//! kept texel for texel; roughness and metallic come from what the prompt, the material
//! slot and node names and the `--part-material` overrides say about each part — the same
//! reading the texture-less path makes ([`crate::procedural::cues`]) — with the library's
//! physical ranges. Parts nothing speaks for keep the constants (the prior), so a mesh
//! without a prompt or telling names is painted exactly as before.

use rayon::prelude::*;

use matany_mesh::Mesh;
use matany_render::Image;
use matany_texture::UvAtlas;

use crate::error::PipelineError;
pub use crate::procedural::Cue;
use crate::procedural::library::{MaterialDef, Modifiers};
use crate::procedural::parts::segment;
use crate::procedural::prompt::{Reading, read};
use crate::procedural::{Albedo, Choice, cues};

/// One part's material as a textured input gets it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PartMaterial {
    /// The part's name (a material slot, a node, or part1, part2, … by decreasing area).
    pub part: String,
    /// Triangles in it.
    pub triangles: usize,
    /// Its share of the surface.
    pub area_share: f32,
    /// The library class, None where nothing named one (the constants).
    pub material: Option<String>,
    /// Its roughness.
    pub roughness: f32,
    /// Its metalness (for a part that may be bare metal: on its bare-metal texels).
    pub metallic: f32,
    /// Where the class came from.
    pub cue: Cue,
    /// Why, in words.
    pub reason: String,
    /// For a part that may be bare metal (a named metal, or plain "metal"): the share of its
    /// texels whose albedo can be bare metal ([`bare_metal`]) and so get `metallic`; the
    /// rest are dielectric (paint, dirt, rubber). None for other classes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bare_metal_share: Option<f32>,
}

/// What the textured path decided.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TexturedReport {
    /// How the parts were found.
    pub segmentation: String,
    /// Per part.
    pub parts: Vec<PartMaterial>,
    /// What the prompt was read as.
    pub reading: Reading,
}

/// The decision, with each triangle's part.
pub struct Understood {
    /// Per triangle: its part (an index into `report.parts`).
    pub part_of: Vec<u32>,
    /// What was decided, and why.
    pub report: TexturedReport,
    /// Per part that may be bare metal: how its bare metal is told and painted.
    metal: Vec<Option<MetalGate>>,
    /// The constants' (roughness, metallic).
    prior: (f32, f32),
}

/// Below this linear luminance an albedo is too dark to be a bare metal's. Measured metals
/// reflect at least half the light at normal incidence (iron 0.56, titanium 0.54, gold and
/// copper more), and artists paint worn and dirty metal darker than that, but on the
/// training assets (`train-*`, the 21 base-colour textures whose metallic map holds metal)
/// the metal texels' median luminance is 0.05–0.60 while the paint, rubber and dirt beside
/// them sit at 0.01–0.07 on 16 of 21. Chosen there, with [`METAL_MAX_SATURATION`], from
/// 0, 0.02, 0.04, 0.06, 0.1, 0.15: metallic RMSE over those textures when all of a texture
/// is called metal falls from 0.752 to 0.448 at 0.06 (0.532 with this test alone). Painted
/// end to end (`matany eval --paint`, the training assets with their prompts) metallic RMSE
/// went from 0.3400 to 0.3175: the clock's black "brass" parts and the barrel's rusty
/// "iron" bands are no longer metal. Plain "metal" gated into bare metal at 1 cost metallic
/// there (0.3175 → 0.3249: the red barrel and the ceiling lamp's grey paint read as bare);
/// it is gated at [`PLAIN_METAL_METALLIC`] instead.
pub const METAL_MIN_LUMINANCE: f32 = 0.06;

/// Above this saturation (beyond the class's own colour's) an albedo is too coloured to be a
/// grey metal's: red, blue and green paint, rust. Chosen on the same textures from 0.6, 0.8
/// and none (0.448, 0.457, 0.532 with [`METAL_MIN_LUMINANCE`] at 0.06).
pub const METAL_MAX_SATURATION: f32 = 0.6;

/// How a part that may be bare metal is painted: metal where its albedo can be bare metal
/// ([`bare_metal`]), a dielectric elsewhere.
#[derive(Clone, Copy, Debug)]
struct MetalGate {
    /// The most saturated albedo its bare metal can have.
    max_saturation: f32,
    /// The metalness given where the albedo can be bare metal.
    metallic: f32,
    /// A named metal (steel, gold, …): what is not bare metal on it is a dielectric nothing
    /// names, with the constants' roughness. Plain "metal" keeps its class's (paint's)
    /// roughness there.
    named: bool,
}

/// The metalness of plain "metal" (a "metal spray can", a slot called "MetalParts") where
/// its albedo can be bare metal. The words leave the finish open, and the albedo cannot
/// tell bare metal from grey paint, so the map carries the share of metal that such texels
/// had on the training assets, the least-squares estimate: chosen there by
/// leave-one-asset-out cross-validation over 0, 0.05, …, 1 (`matany eval --paint`, the
/// albedo-prompt variants; every fold picked 0.75–0.9), metallic RMSE with the prompt
/// 0.2924 at 0 (paint everywhere) against the constants' 0.2871, 0.2412 held out
/// (−16 %), relit 0.0487 → 0.0451. In sample 0.2384 at 0.85 and 0.2419 at 1: the
/// mixer's and the spray can's grey paint read as bare. Named metals (steel, chrome, gold, …) and
/// metal the words call painted are not hedged: steel is metal, "painted metal" is paint.
pub const PLAIN_METAL_METALLIC: f32 = 0.85;

/// The gate for a part of class `def` read with `modifiers`: named metals, and plain
/// "metal" whose finish the words left open; None for dielectrics and for paint.
fn metal_gate(def: &MaterialDef, modifiers: &Modifiers) -> Option<MetalGate> {
    let max_saturation = metal_saturation(def);
    if def.metallic > 0.5 {
        Some(MetalGate { max_saturation, metallic: def.metallic, named: true })
    } else if def.name == "painted metal" && !modifiers.painted {
        Some(MetalGate { max_saturation, metallic: PLAIN_METAL_METALLIC, named: false })
    } else {
        None
    }
}

/// Whether `albedo` (linear RGB) can be a bare metal of class `def`: not too dark, and no
/// more coloured than the class's own colour allows (gold, brass and copper are coloured).
pub fn bare_metal(albedo: [f32; 3], def: &MaterialDef) -> bool {
    within_metal(albedo, metal_saturation(def))
}

/// The most saturated albedo that can be a bare metal of class `def`.
fn metal_saturation(def: &MaterialDef) -> f32 {
    METAL_MAX_SATURATION + saturation(def.color.map(matany_mesh::color::srgb_to_linear))
}

/// [`bare_metal`] with the class's saturation bound worked out once.
fn within_metal(albedo: [f32; 3], max_saturation: f32) -> bool {
    matany_mesh::color::luminance(albedo) >= METAL_MIN_LUMINANCE && saturation(albedo) <= max_saturation
}

/// HSV saturation: (max − min) / max.
fn saturation(c: [f32; 3]) -> f32 {
    let (hi, lo) = (c[0].max(c[1]).max(c[2]), c[0].min(c[1]).min(c[2]));
    if hi <= 1e-4 { 0.0 } else { (hi - lo) / hi }
}

/// How far a textured part's roughness moves from the constants' toward its class's.
/// Chosen on the training assets by leave-one-asset-out cross-validation over 1, 0.75, 0.5
/// (`matany eval --paint`, albedo-only and albedo-prompt variants): every fold picked 0.5;
/// held-out roughness RMSE, with the prompt, 0.2204 at 1, 0.2132 at 0.75, 0.2091 at 0.5
/// against the constants' 0.2140. A class says less about one asset's finish than its
/// range suggests: a "wood" is varnished or raw, a "plastic" glossy or matte.
pub const ROUGHNESS_WEIGHT: f32 = 0.5;

/// A class's roughness and metalness on a textured part: the middle of its measured range,
/// moved as the prompt's condition words ask ("polished", "matte"), taken
/// [`ROUGHNESS_WEIGHT`] of the way from `prior` (the constants' roughness); metalness is
/// the class's own (a part is metal or not).
pub fn class_values(def: &MaterialDef, modifiers: &Modifiers, prior: f32) -> (f32, f32) {
    let (lo, hi) = def.roughness;
    let class = (0.5 * (lo + hi) + modifiers.roughness_shift).clamp(0.02, 1.0);
    (prior + ROUGHNESS_WEIGHT * (class - prior), def.metallic)
}

/// Reads the prompt, the names and the overrides for `mesh`'s parts. None when nothing
/// names a material for any part (the constants everywhere: the caller keeps its prior
/// path). `prior` is the constants' (roughness, metallic).
pub fn understand(mesh: &Mesh, prompt: &str, overrides: &[(String, String)], prior: (f32, f32)) -> Result<Option<Understood>, PipelineError> {
    let reading = read(prompt);
    let seg = segment(mesh);
    let mut chosen: Vec<Option<Choice>> = cues(mesh, &seg, &reading, overrides, Albedo::Kept)?;
    // Without a prompt, a name speaks for its part only when it names nothing but materials.
    let mut notes: Vec<Option<String>> = vec![None; chosen.len()];
    if reading.wanted.is_empty() {
        for (k, c) in chosen.iter_mut().enumerate() {
            let name = &seg.parts[k].name;
            if c.as_ref().is_some_and(|c| c.cue != Cue::Override) && !names_only_materials(name) {
                *c = None;
                notes[k] = Some(format!("\"{name}\" names an object, not its material, and no prompt says more: the constants"));
            }
        }
    }
    if chosen.iter().all(Option::is_none) {
        return Ok(None);
    }
    let metal: Vec<Option<MetalGate>> = chosen.iter().map(|c| c.as_ref().and_then(|c| metal_gate(&c.def, &c.modifiers))).collect();
    let parts = seg
        .parts
        .iter()
        .zip(&chosen)
        .zip(&metal)
        .zip(notes)
        .map(|(((p, c), gate), note)| {
            let (material, (roughness, metallic), cue, reason) = match c {
                Some(c) => {
                    let (roughness, metallic) = class_values(&c.def, &c.modifiers, prior.0);
                    // A part that may be bare metal reports the metalness of its bare texels.
                    let metallic = gate.map_or(metallic, |g| g.metallic);
                    (Some(c.def.name.to_string()), (roughness, metallic), c.cue, c.reason.clone())
                }
                None => (None, prior, Cue::Default, note.unwrap_or_else(|| "nothing names its material: the constants".to_string())),
            };
            PartMaterial {
                part: p.name.clone(),
                triangles: p.triangles,
                area_share: p.area_share,
                material,
                roughness,
                metallic,
                cue,
                reason,
                bare_metal_share: None,
            }
        })
        .collect();
    Ok(Some(Understood { part_of: seg.part_of, metal, prior, report: TexturedReport { segmentation: seg.method.to_string(), parts, reading } }))
}

/// Words of material slot names that say nothing about the part: tools' suffixes and the
/// words artists add to a material's name.
const NAME_FILLERS: &[&str] = &["m", "mat", "mtl", "material", "materials", "part", "parts", "surface", "shader", "default", "new"];

/// Whether every word of `name` is a material word of the library, a condition word, a
/// filler or a number ("Steel.001", "M_Gold", "RubberWoodMat", "LeatherPartsMat"), not an
/// object whose material is only an adjective ("wooden_table_02", "cardboard_box_01",
/// "yellow_bell_pepper"): on the training assets, object names read as materials cost
/// roughness on three of four (a cardboard box's "paper" 0.24 against the constants' 0.10).
fn names_only_materials(name: &str) -> bool {
    let material_word = crate::procedural::library::is_material_word;
    let words = crate::procedural::parts::name_words(name);
    words.iter().any(|w| material_word(w))
        && words.iter().all(|w| {
            material_word(w)
                || crate::procedural::CONDITION_WORDS.contains(&w.as_str())
                || NAME_FILLERS.contains(&w.as_str())
                || w.chars().all(|c| c.is_ascii_digit())
        })
}

impl Understood {
    /// Whether a part may be bare metal (and so [`Understood::rm_map`] reads the albedo).
    pub fn has_metal(&self) -> bool {
        self.metal.iter().any(Option::is_some)
    }

    /// The roughness-metallic map (R = 1, G roughness, B metallic) over `atlas`'s charts, and
    /// which texels it wrote. `albedo` is each texel's linear base colour (None outside the
    /// charts): a metal part is metal only where its albedo can be bare metal ([`bare_metal`]),
    /// and each metal part's share of such texels goes into the report.
    pub fn rm_map(&mut self, atlas: &UvAtlas, albedo: &[Option<[f32; 3]>]) -> (Image, Vec<bool>) {
        let size = atlas.size;
        let mut rm = Image::new(size, size, [1.0, 0.5, 0.0, 1.0]);
        let values: Vec<Option<(usize, [f32; 4], bool)>> = (0..atlas.len())
            .into_par_iter()
            .map(|i| {
                let k = *self.part_of.get(atlas.triangle[i] as usize)? as usize;
                let part = &self.report.parts[k];
                let gate = self.metal[k];
                let metal = gate.is_some_and(|g| albedo.get(i).copied().flatten().is_some_and(|c| within_metal(c, g.max_saturation)));
                // What is not bare metal on a named metal part (paint, dirt, rubber) is a
                // dielectric nothing names: the constants' roughness. On the training assets
                // with their prompts that took roughness from 0.2091 to 0.2072 against the
                // class's own.
                let (roughness, metallic) = match gate {
                    Some(g) if metal => (part.roughness, g.metallic),
                    Some(g) if g.named => (self.prior.0, 0.0),
                    Some(_) => (part.roughness, 0.0),
                    None => (part.roughness, part.metallic),
                };
                atlas.in_chart(i).then_some((k, [1.0, roughness, metallic, 1.0], metal))
            })
            .collect();
        let mut known = vec![false; values.len()];
        let mut counts = vec![(0usize, 0usize); self.report.parts.len()];
        for (i, v) in values.into_iter().enumerate() {
            if let Some((k, v, metal)) = v {
                rm.pixels[i] = v;
                known[i] = true;
                counts[k].0 += 1;
                counts[k].1 += usize::from(metal);
            }
        }
        for ((part, gate), (texels, metal)) in self.report.parts.iter_mut().zip(&self.metal).zip(counts) {
            if gate.is_some() && texels > 0 {
                part.bare_metal_share = Some(metal as f32 / texels as f32);
            }
        }
        (rm, known)
    }
}

#[cfg(test)]
mod tests {
    use super::names_only_materials;

    #[test]
    fn material_names_are_told_from_object_names() {
        for name in ["steel", "Steel.001", "M_Gold", "RubberWoodMat", "LeatherPartsMat", "glass_mat", "brushed_steel"] {
            assert!(names_only_materials(name), "{name}");
        }
        for name in ["wooden_table_02", "cardboard_box_01", "yellow_bell_pepper", "lambert1", "Material.001", "security_light"] {
            assert!(!names_only_materials(name), "{name}");
        }
    }
}
