//! A library of procedural PBR materials: named, with the words a prompt uses for them, each
//! a solid texture of the surface point (position, normal, the part's axis, its occlusion and
//! curvature) with albedo, roughness, metallic and height drawn from measured real-world
//! ranges. Metals' albedo is their measured specular colour (F0, linear; Naty Hoffman's
//! "Physics and Math of Shading" tables as used in real-time engines); dielectrics' albedo
//! is their diffuse colour, within the 0.03–0.8 linear range charts of real materials give.

use matany_mesh::color::srgb_to_linear;
use matany_mesh::rng::Rng;
use matany_render::math::{Vec3, dot, normalize_or, sub};
use matany_render::noise::{cellular, fbm, value};

/// How a material's surface varies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pattern {
    /// Growth rings around the part's axis and grain along it.
    Wood,
    /// Opaque paint over wood: the paint's colour, the grain only in the relief.
    PaintedWood,
    /// Nearly uniform with fine mottling (plastics, ceramics, rubber, paint).
    Smooth,
    /// Streaks along the part's axis (brushed metal).
    Brushed,
    /// Dark veins through a pale body.
    Marble,
    /// Grains and cells (stone, granite, concrete).
    Stone,
    /// A running bond of bricks with mortar joints.
    Brick,
    /// A woven thread pattern.
    Weave,
    /// Pebbled cells (leather).
    Leather,
    /// Soft patches and speckles (fruit, vegetables, leaves).
    Organic,
    /// Pressed fibres (paper, cardboard).
    Fibre,
}

/// A library entry.
#[derive(Clone, Copy, Debug)]
pub struct MaterialDef {
    /// Its name in reports and for `--part-material`.
    pub name: &'static str,
    /// Words (or two-word phrases) that name it in a prompt, most specific first.
    pub words: &'static [&'static str],
    /// Base colour, sRGB (the colour a prompt's colour word replaces for dielectrics).
    pub color: [f32; 3],
    /// Second colour of the pattern (rings, veins, mortar, weave), sRGB.
    pub color2: [f32; 3],
    /// Roughness range.
    pub roughness: (f32, f32),
    /// Metalness.
    pub metallic: f32,
    /// The pattern.
    pub pattern: Pattern,
    /// Pattern frequency per unit length of the normalized object.
    pub frequency: f32,
    /// Bump amplitude (height units per unit length).
    pub bump: f32,
}

#[allow(clippy::too_many_arguments)] // one row of the table below
const fn def(
    name: &'static str,
    words: &'static [&'static str],
    color: [f32; 3],
    color2: [f32; 3],
    roughness: (f32, f32),
    metallic: f32,
    pattern: Pattern,
    frequency: f32,
    bump: f32,
) -> MaterialDef {
    MaterialDef { name, words, color, color2, roughness, metallic, pattern, frequency, bump }
}

use Pattern::*;

/// Every material, in the order prompts are matched (multi-word names first).
///
/// Calibrated on real assets: `matany eval --paint` over the 29 training assets made
/// texture-less (docs/real-assets.md) measures each library material against the truth
/// under the parts it was painted on. Where a material was painted on at least two of those
/// assets, its roughness range (and for plain wood, its colour in CIELAB) moved toward the
/// truth's mean over them by n / (n + 2) of the gap, the measured ranges above counting as
/// two assets' worth: wood (11 assets: roughness −0.05, L* −13.6, a* −5.4, b* −14.8),
/// painted metal (13: +0.08), plastic (6: −0.05), rubber (2: −0.16), fabric (2: −0.15).
/// Materials seen on one asset or none keep their ranges: one asset is not a measurement of
/// a material. Only wood's colour moved: the other materials measured on several assets
/// (plastic, paint, fabric, rubber) take whatever colour the object has, so their mean over
/// a few assets says little about the next one.
pub const LIBRARY: &[MaterialDef] = &[
    def(
        "rusty iron",
        &["rusty iron", "rusty metal", "rusted iron", "rusted metal", "rusty steel"],
        [0.6, 0.6, 0.61],
        [0.5, 0.5, 0.51],
        (0.45, 0.6),
        1.0,
        Smooth,
        5.0,
        0.004,
    ),
    def(
        "brushed metal",
        &["brushed metal", "brushed steel", "brushed aluminium", "brushed aluminum"],
        [0.86, 0.86, 0.87],
        [0.8, 0.8, 0.81],
        (0.3, 0.42),
        1.0,
        Brushed,
        60.0,
        0.002,
    ),
    def("polished metal", &["polished metal", "polished steel", "mirror"], [0.88, 0.88, 0.89], [0.86, 0.86, 0.87], (0.05, 0.12), 1.0, Smooth, 4.0, 0.0),
    def("stainless steel", &["stainless steel", "stainless"], [0.77, 0.77, 0.78], [0.74, 0.74, 0.75], (0.2, 0.32), 1.0, Brushed, 40.0, 0.001),
    // Plain "metal" (and "tin") is read as painted or coated metal: on the training assets a
    // prompt or slot that says only "metal" (a toy car, a spray can, an oil can, a flashlight,
    // a lamp) had a metallic map of mostly paint — 12–50 % metal by area — so bare metal cost
    // more than paint on nearly every one. Named metals (steel, iron, chrome, …) stay bare.
    // A textured input's albedo says more: there plain "metal" is mostly metal where the
    // albedo can be bare (`textured::PLAIN_METAL_METALLIC`), unless the words say paint.
    def(
        "painted metal",
        &["painted metal", "painted steel", "sci-fi metal", "scifi metal", "metal", "tin"],
        [0.35, 0.38, 0.4],
        [0.55, 0.56, 0.58],
        (0.43, 0.58),
        0.0,
        Smooth,
        6.0,
        0.004,
    ),
    def("painted wood", &["painted wood", "painted wooden"], [0.78, 0.76, 0.7], [0.74, 0.72, 0.66], (0.45, 0.6), 0.0, PaintedWood, 10.0, 0.004),
    def(
        "weathered wood",
        &["weathered wood", "driftwood", "old wood", "barn wood"],
        [0.55, 0.52, 0.47],
        [0.38, 0.35, 0.31],
        (0.7, 0.85),
        0.0,
        Wood,
        9.0,
        0.012,
    ),
    def("terracotta", &["terracotta", "terra cotta", "clay", "earthenware"], [0.7, 0.4, 0.26], [0.6, 0.33, 0.22], (0.7, 0.88), 0.0, Stone, 9.0, 0.006),
    def("porcelain", &["porcelain", "china"], [0.93, 0.92, 0.9], [0.86, 0.87, 0.9], (0.04, 0.1), 0.0, Smooth, 3.0, 0.0),
    def("ceramic", &["ceramic", "glazed", "pottery", "stoneware"], [0.86, 0.84, 0.8], [0.78, 0.76, 0.72], (0.06, 0.16), 0.0, Smooth, 3.0, 0.001),
    def("marble", &["marble"], [0.9, 0.89, 0.87], [0.45, 0.45, 0.47], (0.12, 0.25), 0.0, Marble, 2.5, 0.001),
    def("granite", &["granite"], [0.55, 0.53, 0.52], [0.2, 0.19, 0.19], (0.35, 0.5), 0.0, Stone, 40.0, 0.002),
    def("concrete", &["concrete", "cement"], [0.6, 0.59, 0.57], [0.48, 0.47, 0.46], (0.75, 0.9), 0.0, Stone, 14.0, 0.008),
    def("brick", &["brick", "bricks"], [0.6, 0.28, 0.2], [0.72, 0.7, 0.66], (0.8, 0.92), 0.0, Brick, 8.0, 0.01),
    def("stone", &["stone", "rock", "sandstone", "limestone"], [0.62, 0.58, 0.52], [0.42, 0.4, 0.37], (0.65, 0.85), 0.0, Stone, 8.0, 0.015),
    def("gold", &["gold", "golden", "gilded", "gilt"], [1.0, 0.89, 0.61], [0.95, 0.84, 0.55], (0.15, 0.3), 1.0, Smooth, 4.0, 0.001),
    def("silver", &["silver", "silvery"], [0.99, 0.98, 0.96], [0.95, 0.94, 0.92], (0.12, 0.28), 1.0, Smooth, 4.0, 0.001),
    def("brass", &["brass"], [0.96, 0.9, 0.68], [0.86, 0.78, 0.55], (0.2, 0.38), 1.0, Smooth, 4.0, 0.001),
    def("bronze", &["bronze"], [0.91, 0.74, 0.58], [0.55, 0.62, 0.5], (0.3, 0.48), 1.0, Smooth, 4.0, 0.003),
    def("copper", &["copper"], [0.98, 0.82, 0.76], [0.6, 0.75, 0.65], (0.2, 0.38), 1.0, Smooth, 4.0, 0.002),
    def("aluminium", &["aluminium", "aluminum", "alloy"], [0.96, 0.96, 0.97], [0.93, 0.93, 0.94], (0.25, 0.4), 1.0, Smooth, 5.0, 0.001),
    def("chrome", &["chrome", "chromed", "nickel"], [0.78, 0.78, 0.78], [0.76, 0.76, 0.76], (0.03, 0.08), 1.0, Smooth, 4.0, 0.0),
    def("iron", &["iron", "cast iron", "wrought iron"], [0.77, 0.78, 0.78], [0.7, 0.71, 0.71], (0.4, 0.55), 1.0, Smooth, 6.0, 0.004),
    def("steel", &["steel", "metallic"], [0.77, 0.78, 0.78], [0.72, 0.73, 0.73], (0.28, 0.42), 1.0, Smooth, 6.0, 0.002),
    def("walnut", &["walnut", "dark wood", "ebony"], [0.36, 0.23, 0.15], [0.2, 0.12, 0.08], (0.5, 0.7), 0.0, Wood, 12.0, 0.006),
    def("mahogany", &["mahogany", "cherry", "teak", "rosewood"], [0.52, 0.27, 0.18], [0.33, 0.16, 0.1], (0.45, 0.65), 0.0, Wood, 12.0, 0.006),
    def("pine", &["pine", "birch", "light wood", "maple", "plywood", "bamboo"], [0.85, 0.7, 0.5], [0.68, 0.5, 0.32], (0.55, 0.75), 0.0, Wood, 10.0, 0.006),
    def("wood", &["wood", "wooden", "oak", "timber", "plank", "planks"], [0.47, 0.35, 0.27], [0.27, 0.19, 0.155], (0.5, 0.7), 0.0, Wood, 11.0, 0.008),
    def("rubber", &["rubber", "tyre", "tire", "silicone", "hose"], [0.12, 0.12, 0.12], [0.1, 0.1, 0.1], (0.55, 0.73), 0.0, Smooth, 20.0, 0.003),
    def("matte plastic", &["matte plastic", "abs"], [0.45, 0.45, 0.45], [0.42, 0.42, 0.42], (0.55, 0.7), 0.0, Smooth, 8.0, 0.001),
    def("plastic", &["plastic", "glossy plastic", "vinyl", "acrylic"], [0.5, 0.5, 0.5], [0.47, 0.47, 0.47], (0.25, 0.45), 0.0, Smooth, 5.0, 0.0005),
    def("leather", &["leather", "suede"], [0.42, 0.25, 0.15], [0.3, 0.18, 0.1], (0.45, 0.65), 0.0, Leather, 30.0, 0.004),
    def("velvet", &["velvet", "plush"], [0.5, 0.12, 0.14], [0.35, 0.08, 0.1], (0.7, 0.9), 0.0, Weave, 80.0, 0.002),
    def(
        "fabric",
        &["fabric", "cloth", "cotton", "linen", "canvas", "textile", "wool", "denim", "upholstery", "fur", "felt"],
        [0.62, 0.58, 0.52],
        [0.5, 0.46, 0.41],
        (0.5, 0.7),
        0.0,
        Weave,
        70.0,
        0.003,
    ),
    def("paper", &["paper", "cardboard", "carton"], [0.72, 0.6, 0.44], [0.65, 0.53, 0.38], (0.7, 0.88), 0.0, Fibre, 30.0, 0.002),
    // Carbon fibre under its clear coat: a fine black twill, glossy (no training asset has it,
    // so the range is the measured one).
    def("carbon fibre", &["carbon fiber", "carbon fibre", "carbon"], [0.04, 0.04, 0.045], [0.1, 0.1, 0.11], (0.2, 0.35), 0.0, Weave, 120.0, 0.001),
    def("glass", &["glass", "crystal", "lens", "lenses"], [0.06, 0.07, 0.07], [0.05, 0.05, 0.05], (0.02, 0.06), 0.0, Smooth, 3.0, 0.0),
    def(
        "fruit",
        &["fruit", "apple", "pear", "peach", "tomato", "cherry fruit", "orange fruit", "plum", "lemon", "lime", "grape", "pepper", "vegetable"],
        [0.68, 0.1, 0.08],
        [0.85, 0.6, 0.2],
        (0.3, 0.45),
        0.0,
        Organic,
        4.0,
        0.002,
    ),
    def("leaf", &["leaf", "leaves", "plant", "grass", "moss"], [0.25, 0.42, 0.15], [0.35, 0.5, 0.2], (0.5, 0.7), 0.0, Organic, 8.0, 0.003),
    def("bread", &["bread", "cake", "cookie", "pastry"], [0.72, 0.46, 0.24], [0.85, 0.7, 0.45], (0.7, 0.85), 0.0, Organic, 10.0, 0.006),
];

/// Where a prompt names nothing the library knows: a mid grey, moderately rough
/// dielectric (the middle of real libraries' roughness, no metal).
pub const NEUTRAL: MaterialDef = def("neutral", &[], [0.5, 0.5, 0.5], [0.47, 0.47, 0.47], (0.5, 0.6), 0.0, Smooth, 5.0, 0.001);

/// Whether `word` is a word of some entry's name or phrases ("iron", "rusty", "fibre").
pub fn is_material_word(word: &str) -> bool {
    LIBRARY.iter().any(|d| std::iter::once(d.name).chain(d.words.iter().copied()).flat_map(|w| w.split(' ')).any(|w| w == word))
}

/// The library entry called `name` (or one of whose words it is).
pub fn find(name: &str) -> Option<&'static MaterialDef> {
    let n = name.trim().to_ascii_lowercase();
    LIBRARY.iter().find(|d| d.name == n).or_else(|| LIBRARY.iter().find(|d| d.words.contains(&n.as_str())))
}

/// How an instance departs from its definition: what a prompt's adjectives ask for.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Modifiers {
    /// A colour that replaces the definition's (sRGB), as in "red plastic".
    pub color: Option<[f32; 3]>,
    /// Rust over metal, 0–1.
    pub rust: f32,
    /// Wear: chipped paint and bright edges, 0–1.
    pub wear: f32,
    /// Dirt in cavities, 0–1.
    pub dirt: f32,
    /// Added to roughness ("polished" −, "matte" +).
    pub roughness_shift: f32,
    /// The words said paint ("painted metal", "a red metal box"): a metal under it is not
    /// bare. Plain "metal" leaves the finish open, and a textured part's albedo decides.
    pub painted: bool,
}

/// One part's material: a definition, its modifiers and the random draws of this instance.
#[derive(Clone, Debug)]
pub struct Instance {
    /// The definition.
    pub def: MaterialDef,
    /// The modifiers.
    pub modifiers: Modifiers,
    seed: u32,
    color: Vec3,
    color2: Vec3,
    roughness: f32,
    /// A unit direction for veins and streak variation.
    swirl: Vec3,
}

/// What the material varies with at a surface point.
#[derive(Clone, Copy, Debug)]
pub struct Point {
    /// Object-space position.
    pub position: Vec3,
    /// Unit normal.
    pub normal: Vec3,
    /// The part's unit principal axis (wood grain and brushing run along it).
    pub axis: Vec3,
    /// The part's centre (wood rings are around the axis through it).
    pub centre: Vec3,
    /// Sky visibility, 0 (enclosed) to 1 (open): cavities collect dirt.
    pub openness: f32,
    /// Convexity: positive on edges and ridges, where paint wears first.
    pub convexity: f32,
    /// The width of the map's texel here, in object units (0: a point, nothing filtered).
    /// Pattern detail finer than the texel is faded to its mean rather than sampled.
    pub footprint: f32,
}

/// A material at one point: linear albedo, roughness, metalness and a height for bumps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Linear albedo (for metals, the specular colour).
    pub albedo: Vec3,
    /// Perceptual roughness.
    pub roughness: f32,
    /// Metalness.
    pub metallic: f32,
    /// Height in object units.
    pub height: f32,
}

fn lin(c: [f32; 3]) -> Vec3 {
    c.map(srgb_to_linear)
}

fn mix(a: Vec3, b: Vec3, t: f32) -> Vec3 {
    std::array::from_fn(|k| a[k] + (b[k] - a[k]) * t)
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// How much of a pattern's contrast a map whose texels are `footprint` wide can hold, for a
/// pattern that changes `rate` times per unit (lattice cells of value noise, half periods of
/// a sine): all of it up to 0.8 changes per texel, none from 1.6 on (0.4 and 0.8 periods, about
/// the Nyquist limit of 0.5). Point-sampling finer detail aliases into per-texel noise, which
/// a relit view shows as glitter on a wooden table top.
fn keep(rate: f32, footprint: f32) -> f32 {
    1.0 - smoothstep(0.8, 1.6, rate * footprint)
}

/// How fast a coordinate `dot(p, g)` changes along the surface with normal `n`: the length
/// of `g` in the tangent plane.
fn across_surface(g: Vec3, n: Vec3) -> f32 {
    let along_n = dot(g, n);
    (dot(g, g) - along_n * along_n).max(0.0).sqrt()
}

/// A pattern value `x` around `mean`, with the contrast [`keep`] allows at `rate`.
fn band(x: f32, mean: f32, rate: f32, footprint: f32) -> f32 {
    let k = keep(rate, footprint);
    if k >= 1.0 { x } else { mean + (x - mean) * k }
}

/// [`fbm`] of `p` scaled by `freq`, each octave kept as far as [`keep`] allows and the rest
/// replaced by its mean: the same values as `fbm` where the map is fine enough.
fn fbm_band(seed: u32, p: Vec3, freq: f32, octaves: u32, footprint: f32) -> f32 {
    let (mut sum, mut amp, mut norm, mut scale) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        let k = keep(freq * scale, footprint);
        let v = if k > 0.0 { value(seed.wrapping_add(o * 1013), p.map(|c| c * freq * scale)) } else { 0.5 };
        sum += amp * if k >= 1.0 { v } else { 0.5 + (v - 0.5) * k };
        norm += amp;
        amp *= 0.5;
        scale *= 2.0;
    }
    sum / norm
}

/// Brightness of a colour (mean of channels), for keeping a pattern's contrast when a
/// prompt's colour replaces the definition's.
fn mean(c: Vec3) -> f32 {
    (c[0] + c[1] + c[2]) / 3.0
}

impl Instance {
    /// An instance of `def` with `modifiers`, its small random variations drawn from `rng`
    /// (hue and value within a few per cent, roughness within the definition's range).
    pub fn new(def: &MaterialDef, modifiers: Modifiers, rng: &mut Rng) -> Instance {
        let jitter = |c: Vec3, rng: &mut Rng| -> Vec3 {
            let g = 1.0 + 0.08 * (2.0 * rng.unit() - 1.0);
            let tint: Vec3 = std::array::from_fn(|_| 1.0 + 0.03 * (2.0 * rng.unit() - 1.0));
            std::array::from_fn(|k| (c[k] * g * tint[k]).clamp(0.0, 1.0))
        };
        let (base, second) = match modifiers.color {
            // A colour word recolours the body; the pattern's second colour follows it at
            // the definition's relative brightness.
            Some(c) if def.metallic < 0.5 => {
                let body = lin(c);
                let ratio = mean(lin(def.color2)) / mean(lin(def.color)).max(1e-3);
                (body, body.map(|v| (v * ratio).clamp(0.0, 1.0)))
            }
            _ => (lin(def.color), lin(def.color2)),
        };
        let (lo, hi) = def.roughness;
        let roughness = (lo + (hi - lo) * rng.unit() + modifiers.roughness_shift).clamp(0.02, 1.0);
        let swirl = normalize_or([rng.normal(), rng.normal(), rng.normal()], [0.3, 0.8, 0.5]);
        Instance { def: *def, modifiers, seed: rng.next_u64() as u32, color: jitter(base, rng), color2: jitter(second, rng), roughness, swirl }
    }

    /// The base pattern of the definition at `pt`.
    fn base(&self, pt: &Point) -> Sample {
        let d = &self.def;
        let s = self.seed;
        let f = d.frequency;
        let p = pt.position;
        let q = p.map(|c| c * f);
        let fp = pt.footprint;
        let n1 = fbm_band(s, p, f, 4, fp);
        let r = self.roughness;
        let (albedo, roughness, height) = match d.pattern {
            Wood => {
                // Distance from the axis through the part's centre: rings; along the axis:
                // grain (value noise stretched along it).
                let rel: Vec3 = std::array::from_fn(|k| p[k] - pt.centre[k]);
                let along = dot(rel, pt.axis);
                let radial = (dot(rel, rel) - along * along).max(0.0).sqrt();
                let warp = 1.5 * fbm(s ^ 5, p.map(|c| c * 3.0), 3);
                // How fast `along` and `radial` change across the surface here: on a face
                // tangent to the rings the radial distance barely changes, and its detail
                // stays; across the rings (end grain) it changes fully.
                let out = if radial > 1e-6 { sub(rel, pt.axis.map(|c| c * along)).map(|c| c / radial) } else { [0.0; 3] };
                let (ga, gr) = (across_surface(pt.axis, pt.normal), across_surface(out, pt.normal));
                let rate = |ka: f32, kr: f32| ((ka * ga).powi(2) + (kr * gr).powi(2)).sqrt();
                let rings = band(((radial * f + warp) * std::f32::consts::TAU).sin() * 0.5 + 0.5, 0.5, rate(0.0, 2.0 * f), fp);
                let grain = band(value(s ^ 7, [along * 3.0, radial * f * 6.0, (radial * 40.0).sin()]), 0.5, rate(3.0, 6.0 * f), fp);
                let fine = band(value(s ^ 9, [along * 12.0, radial * f * 30.0, 0.0]), 0.5, rate(12.0, 30.0 * f), fp);
                let t = (0.55 * rings + 0.3 * grain + 0.15 * fine).clamp(0.0, 1.0);
                (mix(self.color, self.color2, t), r + 0.08 * (grain - 0.5), d.bump * (0.6 * grain + 0.4 * fine))
            }
            Smooth => (mix(self.color, self.color2, 0.3 * n1), r + 0.05 * (n1 - 0.5), d.bump * n1),
            PaintedWood => {
                // Grain under the paint: streaks along the axis, felt in the relief only.
                let rel = sub(p, pt.centre);
                let rate = ((3.0 * across_surface(pt.axis, pt.normal)).powi(2) + (6.0 * f * across_surface(self.swirl, pt.normal)).powi(2)).sqrt();
                let grain = band(value(s ^ 7, [dot(rel, pt.axis) * 3.0, dot(rel, self.swirl) * f * 6.0, 0.0]), 0.5, rate, fp);
                (mix(self.color, self.color2, 0.4 * n1), r + 0.04 * (n1 - 0.5), d.bump * grain)
            }
            Brushed => {
                let along = dot(p, pt.axis);
                let across: Vec3 = std::array::from_fn(|k| p[k] - pt.axis[k] * along);
                let streak = band(value(s, [across[0] * f, across[1] * f, across[2] * f + along * 0.5]), 0.5, f, fp);
                (mix(self.color, self.color2, 0.5 * streak), r + 0.12 * (streak - 0.5), d.bump * streak)
            }
            Marble => {
                // Veins: thin level sets of a strongly turbulent field, fading in and out,
                // with a finer second family across them.
                let turb = fbm_band(s, p, 2.2, 6, fp);
                let warp = fbm_band(s ^ 21, p, 5.0, 4, fp);
                let v = ((dot(p, self.swirl) * f + 3.5 * turb + 0.6 * warp) * std::f32::consts::PI).sin().abs();
                let strength = smoothstep(0.35, 0.7, fbm(s ^ 17, p.map(|c| c * 1.7), 3));
                let vein = (1.0 - v).powi(14) * strength;
                let fine =
                    (1.0 - ((dot(p, [self.swirl[2], self.swirl[0], self.swirl[1]]) * f * 3.0 + 4.0 * warp) * std::f32::consts::PI).sin().abs()).powi(30) * 0.5;
                let soft = fbm(s ^ 3, p.map(|c| c * 6.0), 3);
                let t = (vein + fine).min(1.0);
                (mix(mix(self.color, self.color2, 0.12 * soft), self.color2, t), r + 0.08 * t, d.bump * t)
            }
            Stone => {
                let cell = band(cellular(s, q), 0.5, f, fp);
                let speck = band(value(s ^ 11, q.map(|c| c * 4.0)), 0.5, 4.0 * f, fp);
                let t = (0.55 * n1 + 0.25 * cell + 0.2 * speck).clamp(0.0, 1.0);
                (mix(self.color, self.color2, t), r + 0.06 * (speck - 0.5), d.bump * (0.6 * n1 + 0.4 * cell))
            }
            Brick => {
                // Project on the plane the normal faces most (tri-planar by the dominant axis).
                let a = pt.normal.map(f32::abs);
                let (u, v) = if a[0] >= a[1] && a[0] >= a[2] {
                    (p[2], p[1])
                } else if a[1] >= a[2] {
                    (p[0], p[2])
                } else {
                    (p[0], p[1])
                };
                let (bu, bv) = (u * f, v * f * 2.0);
                let row = bv.floor();
                let bu = bu + 0.5 * (row as i32).rem_euclid(2) as f32;
                let (fu, fv) = (bu - bu.floor(), bv - row);
                let joint = fu.min(1.0 - fu) * 2.0 < 0.08 || fv.min(1.0 - fv) < 0.08;
                let brick = value(s, [bu.floor(), row, 0.0]);
                if joint { (self.color2, 0.95, 0.0) } else { (mix(self.color, self.color.map(|c| c * 0.7), 0.6 * brick + 0.4 * n1), r, d.bump) }
            }
            Weave => {
                let u = (q[0] + q[2]) * std::f32::consts::PI;
                let v = (q[1] - q[2]) * std::f32::consts::PI;
                // sin(π(x + z)f) changes sign up to √2 f times per unit.
                let w = band(0.5 + 0.25 * (u.sin() + v.sin()), 0.5, 1.4 * f, fp);
                (mix(self.color, self.color2, (0.5 * w + 0.3 * n1).clamp(0.0, 1.0)), r, d.bump * w)
            }
            Leather => {
                let cell = band(cellular(s, q), 0.5, f, fp);
                (mix(self.color, self.color2, (0.6 * cell + 0.4 * n1).clamp(0.0, 1.0)), r + 0.08 * cell, d.bump * (1.0 - cell))
            }
            Organic => {
                let patch = fbm_band(s, p, f, 4, fp);
                let speck = (value(s ^ 13, p.map(|c| c * 60.0)) > 0.93) as u8 as f32 * keep(60.0, fp);
                (mix(mix(self.color, self.color2, smoothstep(0.45, 0.8, patch) * 0.6), self.color2, 0.5 * speck), r + 0.06 * (patch - 0.5), d.bump * patch)
            }
            Fibre => {
                let fibre = band(value(s, q.map(|c| c * 3.0)), 0.5, 3.0 * f, fp);
                (mix(self.color, self.color2, 0.4 * fibre + 0.3 * n1), r, d.bump * fibre)
            }
        };
        Sample { albedo, roughness, metallic: d.metallic, height }
    }

    /// The material at `pt`: the pattern, then rust, worn paint and dirt as the modifiers
    /// ask (rust and dirt gather in cavities; wear takes edges first).
    pub fn sample(&self, pt: &Point) -> Sample {
        let mut out = self.base(pt);
        let m = &self.modifiers;
        let s = self.seed;
        let p = pt.position;
        let cavity = (1.0 - pt.openness).clamp(0.0, 1.0);
        let fp = pt.footprint;
        if m.rust > 0.0 {
            // Rust: patches of noise grown toward cavities, a dielectric orange-brown with
            // a rough, raised surface.
            // fbm is about 0.5 ± 0.12: asking for rust 0.7 covers about a third of the open
            // surface, more in cavities, less on edges.
            let field = fbm_band(s ^ 0x5157, p, 7.0, 5, fp) + 0.3 * (cavity - 0.3) - 0.1 * pt.convexity;
            let threshold = 0.63 - 0.15 * m.rust;
            let rust = smoothstep(threshold - 0.03, threshold + 0.03, field);
            if rust > 0.0 {
                let tone = fbm_band(s ^ 0x77, p, 25.0, 3, fp);
                let colour = mix(lin([0.45, 0.2, 0.08]), lin([0.62, 0.33, 0.13]), tone);
                out.albedo = mix(out.albedo, colour, rust);
                out.metallic *= 1.0 - rust;
                out.roughness = out.roughness + (0.88 - out.roughness) * rust;
                out.height += 0.012 * rust * tone;
            }
        }
        if m.wear > 0.0 && self.def.name.starts_with("painted") {
            // Chipped paint shows what is under it: bare metal, or the wood.
            let chip = smoothstep(0.55, 0.62, fbm_band(s ^ 0xc4, p, 14.0, 4, fp) + 0.35 * pt.convexity.max(0.0) + 0.25 * m.wear - 0.2);
            if chip > 0.0 {
                let under = find(if self.def.name == "painted metal" { "steel" } else { "wood" }).copied().unwrap_or(NEUTRAL);
                let inner = Instance {
                    def: under,
                    modifiers: Modifiers::default(),
                    seed: s ^ 0xc5,
                    color: lin(under.color),
                    color2: lin(under.color2),
                    roughness: under.roughness.0,
                    swirl: self.swirl,
                }
                .base(pt);
                out.albedo = mix(out.albedo, inner.albedo, chip);
                out.metallic = out.metallic + (inner.metallic - out.metallic) * chip;
                out.roughness = out.roughness + (inner.roughness - out.roughness) * chip;
                out.height -= 0.004 * chip;
            }
        }
        if m.wear > 0.0 {
            // Worn edges: the surface lightens and polishes where edges rub.
            let edge = smoothstep(0.1, 0.6, pt.convexity + 0.3 * fbm_band(s ^ 0x3a, p, 20.0, 3, fp) - 0.15) * m.wear;
            out.albedo = out.albedo.map(|c| (c * (1.0 + 0.5 * edge)).min(1.0));
            out.roughness -= 0.15 * edge * out.metallic;
            // And scratches.
            let scratch = (value(s ^ 0x99, [p[0] * 90.0, p[1] * 4.0, p[2] * 90.0]) > 0.965) as u8 as f32 * m.wear * keep(90.0, fp);
            out.albedo = mix(out.albedo, out.albedo.map(|c| (c * 1.4).min(1.0)), 0.5 * scratch);
        }
        let amount = (m.dirt + 0.25 * m.wear).min(1.0);
        let dirt = if amount > 0.0 { amount * smoothstep(0.15, 0.7, cavity + 0.2 * fbm_band(s ^ 0xd1, p, 9.0, 3, fp)) } else { 0.0 };
        if dirt > 0.0 {
            out.albedo = out.albedo.map(|c| c * (1.0 - 0.45 * dirt));
            out.roughness += (0.9 - out.roughness).max(0.0) * 0.5 * dirt;
        }
        out.albedo = out.albedo.map(|c| c.clamp(0.0, 1.0));
        out.roughness = out.roughness.clamp(0.02, 1.0);
        out.metallic = out.metallic.clamp(0.0, 1.0);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(p: Vec3) -> Point {
        Point { position: p, normal: [0.0, 0.0, 1.0], axis: [0.0, 1.0, 0.0], centre: [0.0; 3], openness: 1.0, convexity: 0.0, footprint: 0.0 }
    }

    #[test]
    fn every_entry_is_physically_plausible_and_found_by_its_words() {
        for d in LIBRARY {
            assert!(d.roughness.0 <= d.roughness.1 && d.roughness.0 >= 0.0 && d.roughness.1 <= 1.0, "{}", d.name);
            assert!(d.metallic == 0.0 || d.metallic == 1.0, "{}: metalness is 0 or 1 in real materials", d.name);
            let albedo = lin(d.color);
            if d.metallic == 0.0 {
                // Dielectric albedo stays inside real charts (coal 0.03 … fresh snow 0.9).
                assert!(albedo.iter().all(|&c| (0.0..=0.9).contains(&c)), "{}: {albedo:?}", d.name);
            } else if d.name != "rusty iron" {
                // Metals reflect at least half the light (F0 ≥ 0.5 in some channel); old
                // iron's oxidised metal is darker.
                assert!(albedo.iter().any(|&c| c >= 0.5), "{}: {albedo:?}", d.name);
            }
            for w in d.words {
                let found = find(w).map(|f| f.name);
                assert!(found.is_some(), "{w}");
            }
            assert_eq!(find(d.name).map(|f| f.name), Some(d.name));
        }
    }

    #[test]
    fn instances_vary_with_the_seed_and_keep_their_class() {
        let gold = find("gold").copied().unwrap_or(NEUTRAL);
        let a = Instance::new(&gold, Modifiers::default(), &mut Rng::new(1));
        let b = Instance::new(&gold, Modifiers::default(), &mut Rng::new(2));
        let pa = a.sample(&point([0.1, 0.2, 0.3]));
        let pb = b.sample(&point([0.1, 0.2, 0.3]));
        assert_ne!(pa, pb);
        assert_eq!((pa.metallic, pb.metallic), (1.0, 1.0));
        assert!(pa.albedo[0] > pa.albedo[2] * 1.3, "gold is yellow: {:?}", pa.albedo);
        // Rust takes metal away where it grows, and roughens.
        let rusty = Instance::new(&gold, Modifiers { rust: 1.0, ..Modifiers::default() }, &mut Rng::new(1));
        let samples: Vec<Sample> = (0..400).map(|i| rusty.sample(&Point { openness: 0.7, ..point([i as f32 * 0.01 - 2.0, 0.3, 0.1]) })).collect();
        let rusted: Vec<&Sample> = samples.iter().filter(|s| s.metallic < 0.5).collect();
        assert!(!rusted.is_empty() && rusted.len() < samples.len(), "rust covers some, not all: {}", rusted.len());
        let bare: Vec<&Sample> = samples.iter().filter(|s| s.metallic >= 0.5).collect();
        let mean = |v: &[&Sample]| v.iter().map(|s| s.roughness).sum::<f32>() / v.len().max(1) as f32;
        assert!(mean(&rusted) > mean(&bare) + 0.2, "rust {} vs bare {}", mean(&rusted), mean(&bare));
    }

    #[test]
    fn a_coarse_map_holds_the_detail_it_can_and_no_finer_detail_that_would_glitter() {
        // Maps of a plane whose texels are coarser than a material's finest detail: wood's
        // fine grain at 128 texels across the object, the threads, fibres and streaks of the
        // others at 16. A viewer shows the interpolation of two neighbouring texels between
        // them; detail finer than the texels is not that, so the height halfway between
        // texel centres differs at random from the mean of the two: glitter in the normal
        // map. Filtered by the footprint, that difference is at most half as large; the
        // detail the map can hold (the mean of the surface under each texel) stays; a map
        // fine enough for every detail is unchanged.
        for (name, across) in
            [("wood", 128.0), ("fabric", 16.0), ("velvet", 16.0), ("carbon fibre", 16.0), ("paper", 16.0), ("brushed metal", 16.0), ("granite", 16.0)]
        {
            let inst = Instance::new(find(name).unwrap_or(&NEUTRAL), Modifiers::default(), &mut Rng::new(9));
            let h = |x: f32, y: f32, footprint: f32| inst.sample(&Point { footprint, ..point([x, y, 0.31]) }).height as f64;
            let fp = 1.0 / across;
            let (mut point_gap, mut filtered_gap) = (0.0f64, 0.0f64);
            let (mut area, mut filtered) = (Vec::new(), Vec::new());
            for ty in 0..16 {
                for tx in 0..16 {
                    let (x, y) = (0.1 + tx as f32 * fp, 0.2 + ty as f32 * fp);
                    let gap = |footprint: f32| h(x + 0.5 * fp, y, footprint) - 0.5 * (h(x, y, footprint) + h(x + fp, y, footprint));
                    point_gap += gap(0.0).powi(2);
                    filtered_gap += gap(fp).powi(2);
                    let mean = (0..64).map(|k| h(x + ((k % 8) as f32 - 3.5) * fp / 8.0, y + ((k / 8) as f32 - 3.5) * fp / 8.0, 0.0)).sum::<f64>() / 64.0;
                    area.push(mean);
                    filtered.push(h(x, y, fp));
                }
            }
            assert!(filtered_gap < 0.5 * point_gap, "{name}: between texels {filtered_gap:.3e} filtered vs {point_gap:.3e} point-sampled");
            if name == "wood" {
                let var = |v: &[f64]| {
                    let m = v.iter().sum::<f64>() / v.len() as f64;
                    v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
                };
                assert!(var(&filtered) > 0.5 * var(&area), "{name}: filtered texels vary {:.3e}, the surface under them {:.3e}", var(&filtered), var(&area));
            }
            assert_eq!(h(0.4, 0.3, 1.0 / 16384.0), h(0.4, 0.3, 0.0), "{name}");
        }
    }

    #[test]
    fn a_colour_word_recolours_a_dielectric_but_not_a_metal() {
        let red = Modifiers { color: Some([0.8, 0.1, 0.1]), ..Modifiers::default() };
        let plastic = Instance::new(find("plastic").unwrap_or(&NEUTRAL), red, &mut Rng::new(3)).sample(&point([0.0; 3]));
        assert!(plastic.albedo[0] > 3.0 * plastic.albedo[1], "{:?}", plastic.albedo);
        let steel = Instance::new(find("steel").unwrap_or(&NEUTRAL), red, &mut Rng::new(3)).sample(&point([0.0; 3]));
        assert!((steel.albedo[0] - steel.albedo[1]).abs() < 0.1, "{:?}", steel.albedo);
    }
}
