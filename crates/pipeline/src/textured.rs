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
use crate::procedural::{Choice, cues};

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
    /// Its metalness.
    pub metallic: f32,
    /// Where the class came from.
    pub cue: Cue,
    /// Why, in words.
    pub reason: String,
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
    let mut chosen: Vec<Option<Choice>> = cues(mesh, &seg, &reading, overrides)?;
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
    let parts = seg
        .parts
        .iter()
        .zip(&chosen)
        .zip(notes)
        .map(|((p, c), note)| {
            let (material, (roughness, metallic), cue, reason) = match c {
                Some(c) => (Some(c.def.name.to_string()), class_values(&c.def, &c.modifiers, prior.0), c.cue, c.reason.clone()),
                None => (None, prior, Cue::Default, note.unwrap_or_else(|| "nothing names its material: the constants".to_string())),
            };
            PartMaterial { part: p.name.clone(), triangles: p.triangles, area_share: p.area_share, material, roughness, metallic, cue, reason }
        })
        .collect();
    Ok(Some(Understood { part_of: seg.part_of, report: TexturedReport { segmentation: seg.method.to_string(), parts, reading } }))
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
    /// The roughness-metallic map (R = 1, G roughness, B metallic) over `atlas`'s charts, and
    /// which texels it wrote.
    pub fn rm_map(&self, atlas: &UvAtlas) -> (Image, Vec<bool>) {
        let size = atlas.size;
        let mut rm = Image::new(size, size, [1.0, 0.5, 0.0, 1.0]);
        let values: Vec<Option<[f32; 4]>> = (0..atlas.len())
            .into_par_iter()
            .map(|i| {
                let part = &self.report.parts[*self.part_of.get(atlas.triangle[i] as usize)? as usize];
                atlas.in_chart(i).then_some([1.0, part.roughness, part.metallic, 1.0])
            })
            .collect();
        let mut known = vec![false; values.len()];
        for (i, v) in values.into_iter().enumerate() {
            if let Some(v) = v {
                rm.pixels[i] = v;
                known[i] = true;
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
