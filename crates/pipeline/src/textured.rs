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

use crate::PipelineError;
use crate::procedural::library::{MaterialDef, Modifiers};
use crate::procedural::parts::segment;
use crate::procedural::prompt::{Reading, read};
use crate::procedural::{Choice, cues};

/// Where a part's material came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Cue {
    /// A word of the prompt.
    Prompt,
    /// The part's material slot name.
    SlotName,
    /// The part's node (or OBJ object) name.
    NodeName,
    /// `--part-material`.
    Override,
    /// Nothing: the constants.
    Default,
}

impl Cue {
    /// The cue behind a [`Choice`]'s reason.
    fn of(reason: &str) -> Cue {
        if reason.starts_with("chosen with --part-material") {
            Cue::Override
        } else if reason.starts_with("slot") {
            Cue::SlotName
        } else if reason.starts_with("node") {
            Cue::NodeName
        } else {
            Cue::Prompt
        }
    }
}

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

/// A class's roughness and metalness on a textured part: the middle of its measured range,
/// moved as the prompt's condition words ask ("polished", "matte").
pub fn class_values(def: &MaterialDef, modifiers: &Modifiers) -> (f32, f32) {
    let (lo, hi) = def.roughness;
    ((0.5 * (lo + hi) + modifiers.roughness_shift).clamp(0.02, 1.0), def.metallic)
}

/// Reads the prompt, the names and the overrides for `mesh`'s parts. None when nothing
/// names a material for any part (the constants everywhere: the caller keeps its prior
/// path). `prior` is the constants' (roughness, metallic).
pub fn understand(mesh: &Mesh, prompt: &str, overrides: &[(String, String)], prior: (f32, f32)) -> Result<Option<Understood>, PipelineError> {
    let reading = read(prompt);
    let seg = segment(mesh);
    let chosen: Vec<Option<Choice>> = cues(mesh, &seg, &reading, overrides)?;
    if chosen.iter().all(Option::is_none) {
        return Ok(None);
    }
    let parts = seg
        .parts
        .iter()
        .zip(&chosen)
        .map(|(p, c)| {
            let (material, (roughness, metallic), cue, reason) = match c {
                Some((d, m, why)) => (Some(d.name.to_string()), class_values(d, m), Cue::of(why), why.clone()),
                None => (None, prior, Cue::Default, "nothing names its material: the constants".to_string()),
            };
            PartMaterial { part: p.name.clone(), triangles: p.triangles, area_share: p.area_share, material, roughness, metallic, cue, reason }
        })
        .collect();
    Ok(Some(Understood { part_of: seg.part_of, report: TexturedReport { segmentation: seg.method.to_string(), parts, reading } }))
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

