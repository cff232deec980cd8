//! Reading a prompt the way a user means it: "a wooden barrel with rusty iron bands" is a
//! main material (wood) for the body and a second one (rusty iron) for the parts the word
//! after it names (bands). Colour words recolour the material they precede, condition
//! words ("rusty", "worn", "polished", "dirty") modify it, and object nouns stand in for a
//! material when none is named ("a red apple", "a bookshelf").

use super::library::{LIBRARY, MaterialDef, Modifiers, find};

/// One material the prompt asks for.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Wanted {
    /// The library entry's name.
    pub material: &'static str,
    /// Its modifiers.
    pub modifiers: Modifiers,
    /// The part word that follows it ("bands", "handles", "legs"), if any.
    pub role: Option<String>,
    /// The words it was read from.
    pub words: String,
    /// Named after "with" ("a racquet with a rubber grip"): a material for some parts, not
    /// the body.
    pub secondary: bool,
}

/// What the prompt says.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Reading {
    /// The main material (the body), then secondary ones with their part words.
    pub wanted: Vec<Wanted>,
    /// Words the library does not know that looked like materials or objects (noted to the
    /// user).
    pub unknown: Vec<String>,
}

/// Colour words, sRGB.
const COLOURS: &[(&str, [f32; 3])] = &[
    ("red", [0.72, 0.1, 0.08]),
    ("crimson", [0.62, 0.06, 0.1]),
    ("orange", [0.9, 0.45, 0.1]),
    ("yellow", [0.92, 0.78, 0.15]),
    ("green", [0.2, 0.5, 0.18]),
    ("olive", [0.42, 0.42, 0.18]),
    ("teal", [0.1, 0.45, 0.45]),
    ("blue", [0.12, 0.25, 0.65]),
    ("navy", [0.08, 0.12, 0.35]),
    ("purple", [0.42, 0.18, 0.55]),
    ("violet", [0.5, 0.25, 0.65]),
    ("pink", [0.92, 0.55, 0.65]),
    ("brown", [0.42, 0.26, 0.14]),
    ("tan", [0.75, 0.6, 0.42]),
    ("beige", [0.85, 0.78, 0.65]),
    ("cream", [0.93, 0.9, 0.8]),
    ("ivory", [0.95, 0.93, 0.85]),
    ("white", [0.92, 0.92, 0.9]),
    ("grey", [0.5, 0.5, 0.5]),
    ("gray", [0.5, 0.5, 0.5]),
    ("black", [0.05, 0.05, 0.05]),
    ("dark", [0.18, 0.18, 0.18]),
];

/// The colour a noun implies when no colour word is given, sRGB: the fruit entry alone would
/// paint a lemon apple-red.
const NOUN_COLOURS: &[(&str, [f32; 3])] = &[
    ("banana", [0.93, 0.8, 0.25]),
    ("lemon", [0.95, 0.85, 0.2]),
    ("orange", [0.93, 0.5, 0.1]),
    ("orange fruit", [0.93, 0.5, 0.1]),
    ("pear", [0.72, 0.74, 0.28]),
    ("lime", [0.45, 0.68, 0.2]),
    ("peach", [0.95, 0.62, 0.42]),
    ("plum", [0.36, 0.12, 0.3]),
    ("grape", [0.4, 0.15, 0.35]),
    ("avocado", [0.2, 0.3, 0.1]),
];

/// The colour `noun` (a library word or an [`OBJECTS`] noun, as matched) implies, if any.
fn noun_colour(noun: &str) -> Option<[f32; 3]> {
    NOUN_COLOURS.iter().find(|(n, _)| *n == noun).map(|(_, c)| *c)
}

/// Object nouns and the material they are usually made of, when the prompt names none.
const OBJECTS: &[(&str, &str)] = &[
    ("barrel", "wood"),
    ("crate", "pine"),
    ("bookshelf", "wood"),
    ("shelf", "wood"),
    ("table", "wood"),
    ("chair", "wood"),
    ("stool", "wood"),
    ("cabinet", "wood"),
    ("desk", "wood"),
    ("bench", "wood"),
    ("door", "wood"),
    ("statue", "stone"),
    ("sculpture", "stone"),
    ("bust", "stone"),
    ("rock", "stone"),
    ("boulder", "stone"),
    ("wall", "brick"),
    ("vase", "ceramic"),
    ("pot", "terracotta"),
    ("mug", "ceramic"),
    ("cup", "porcelain"),
    ("teapot", "porcelain"),
    ("tea set", "porcelain"),
    ("plate", "porcelain"),
    ("bowl", "ceramic"),
    ("apple", "fruit"),
    ("pear", "fruit"),
    ("tomato", "fruit"),
    ("pepper", "fruit"),
    ("banana", "fruit"),
    ("orange", "fruit"),
    ("lemon", "fruit"),
    ("lime", "fruit"),
    ("grape", "fruit"),
    ("avocado", "fruit"),
    ("log", "weathered wood"),
    ("stump", "weathered wood"),
    ("trunk", "weathered wood"),
    ("branch", "weathered wood"),
    ("bread", "bread"),
    ("helmet", "painted metal"),
    ("armor", "steel"),
    ("armour", "steel"),
    ("sword", "steel"),
    ("knife", "steel"),
    ("axe", "steel"),
    ("hammer", "steel"),
    ("wrench", "steel"),
    ("pipe", "steel"),
    ("can", "aluminium"),
    ("coin", "gold"),
    ("ring", "gold"),
    ("crown", "gold"),
    ("trophy", "gold"),
    ("bell", "bronze"),
    ("tyre", "rubber"),
    ("tire", "rubber"),
    ("ball", "rubber"),
    ("sofa", "fabric"),
    ("couch", "fabric"),
    ("cushion", "fabric"),
    ("pillow", "fabric"),
    ("bag", "leather"),
    ("shoe", "leather"),
    ("boot", "leather"),
    ("wallet", "leather"),
    ("box", "paper"),
    ("book", "paper"),
    ("bottle", "glass"),
    ("toy", "plastic"),
    ("phone", "plastic"),
    ("cow", "leather"),
    ("fox", "fabric"),
    ("dog", "fabric"),
    ("cat", "fabric"),
    ("bear", "fabric"),
    ("animal", "fabric"),
    ("boombox", "plastic"),
    ("radio", "plastic"),
    ("speaker", "plastic"),
    ("flashlight", "aluminium"),
    ("lamp", "steel"),
    ("bunny", "stone"),
];

/// Words that name parts, for "X with Y <part>".
pub const PART_WORDS: &[&str] = &[
    "band", "bands", "hoop", "hoops", "ring", "rings", "strap", "straps", "handle", "handles", "leg", "legs", "feet", "foot", "base", "trim", "trims", "edge",
    "edges", "rim", "frame", "frames", "lid", "lids", "cap", "caps", "top", "knob", "knobs", "hinge", "hinges", "rivet", "rivets", "details", "accents",
    "parts", "stand", "seat", "blade", "spout", "buttons", "wheels", "cushions", "grip", "grips", "sole", "soles", "strings", "sails",
];

fn tokens(prompt: &str) -> Vec<String> {
    prompt
        .to_ascii_lowercase()
        .split(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
        .filter(|w| !w.is_empty())
        .flat_map(|w| {
            // "battle-worn" is two words for us; "sci-fi" is one.
            if w == "sci-fi" { vec![w.to_string()] } else { w.split('-').filter(|p| !p.is_empty()).map(String::from).collect::<Vec<_>>() }
        })
        .collect()
}

/// The longest library phrase starting at `i`: (entry, words used).
fn material_at(words: &[String], i: usize) -> Option<(&'static MaterialDef, usize)> {
    let mut best: Option<(&'static MaterialDef, usize)> = None;
    for d in LIBRARY {
        for w in d.words.iter().chain(std::iter::once(&d.name)) {
            let parts: Vec<&str> = w.split(' ').collect();
            if i + parts.len() <= words.len() && parts.iter().enumerate().all(|(k, p)| words[i + k] == *p) && best.is_none_or(|(_, n)| parts.len() > n) {
                best = Some((d, parts.len()));
            }
        }
    }
    best
}

/// The longest object noun (singular or plural) starting at `i`: (its material, the noun,
/// words used).
fn object_at(words: &[String], i: usize) -> Option<(&'static str, &'static str, usize)> {
    let mut best: Option<(&'static str, &'static str, usize)> = None;
    for (noun, mat) in OBJECTS {
        let parts: Vec<&str> = noun.split(' ').collect();
        let plural = |w: &str, p: &str| w == p || w.strip_suffix('s') == Some(p) || w.strip_suffix("es") == Some(p);
        if i + parts.len() <= words.len() && parts.iter().enumerate().all(|(k, p)| plural(&words[i + k], p)) && best.is_none_or(|(_, _, n)| parts.len() > n) {
            best = Some((mat, noun, parts.len()));
        }
    }
    best
}

/// Reads `prompt`.
pub fn read(prompt: &str) -> Reading {
    let words = tokens(prompt);
    let mut reader = Reader::new(&words);
    let mut i = 0;
    while i < words.len() {
        reader.seen_with |= words[i] == "with";
        i = if let Some(next) = reader.material(i) {
            next
        } else if reader.modifier(i) {
            i + 1
        } else if let Some(next) = reader.object(i) {
            next
        } else {
            i + 1
        };
    }
    let Reader { mut out, pending, object_material, .. } = reader;
    // Modifiers left over apply to the main material ("a wooden barrel, worn").
    if let Some(first) = out.wanted.first_mut() {
        add_modifiers(&mut first.modifiers, &pending);
    }
    match object_material {
        // No material named for the body: the object's usual one, with the object's
        // adjectives ("a bookshelf with brass handles": wood, then brass for the handles).
        Some((mat, m, w)) if out.wanted.first().is_none_or(|f| f.secondary) => {
            let d = find(mat).map_or(mat, |d| d.name);
            out.wanted.insert(0, Wanted { material: d, modifiers: m, role: None, words: w, secondary: false });
        }
        // A material named after the object's adjectives ("a worn bookshelf of oak"):
        // those adjectives belong to the main material.
        Some((_, m, _)) => {
            if let Some(first) = out.wanted.first_mut() {
                add_modifiers(&mut first.modifiers, &m);
            }
        }
        None => {}
    }
    if out.wanted.is_empty() {
        out.unknown = words.into_iter().filter(|w| w.len() > 2 && !matches!(w.as_str(), "the" | "and" | "with" | "made" | "for" | "from")).collect();
    }
    out
}

/// `m` added to `into`: the stronger rust, wear and dirt, the roughness shifts summed, and
/// `m`'s colour where `into` has none.
fn add_modifiers(into: &mut Modifiers, m: &Modifiers) {
    into.rust = into.rust.max(m.rust);
    into.wear = into.wear.max(m.wear);
    into.dirt = into.dirt.max(m.dirt);
    into.roughness_shift += m.roughness_shift;
    if into.color.is_none() {
        into.color = m.color;
    }
}

/// A prompt read word by word: the materials so far, and the modifiers (with their words)
/// waiting for the material or object noun they precede.
struct Reader<'a> {
    words: &'a [String],
    out: Reading,
    pending: Modifiers,
    pending_words: Vec<String>,
    /// The first object noun's material, modifiers and words.
    object_material: Option<(&'static str, Modifiers, String)>,
    /// Whether "with" came before: materials from here on are for parts.
    seen_with: bool,
}

impl<'a> Reader<'a> {
    fn new(words: &'a [String]) -> Self {
        Reader { words, out: Reading::default(), pending: Modifiers::default(), pending_words: Vec::new(), object_material: None, seen_with: false }
    }

    /// The material (and a part word right after it) at `i`, taken with the pending
    /// modifiers: where the next word is, if there is one.
    fn material(&mut self, i: usize) -> Option<usize> {
        let (d, n) = material_at(self.words, i)?;
        let w = self.words[i].as_str();
        let material = self.material_name(d, n, w);
        let pending = &mut self.pending;
        pending.painted = material == "painted metal" && (pending.color.is_some() || self.words[i..i + n].iter().any(|x| x == "painted"));
        if material == "rusty iron" {
            pending.rust = pending.rust.max(0.6);
        }
        if pending.color.is_none() {
            pending.color = noun_colour(&self.words[i..i + n].join(" "));
        }
        self.pending_words.extend(self.words[i..i + n].iter().cloned());
        // A part word right after the material names where it goes.
        let role = self.words.get(i + n).filter(|r| PART_WORDS.contains(&r.as_str())).cloned();
        self.out.wanted.push(Wanted { material, modifiers: self.pending, role: role.clone(), words: self.pending_words.join(" "), secondary: self.seen_with });
        self.pending = Modifiers::default();
        self.pending_words.clear();
        Some(i + n + role.is_some() as usize)
    }

    /// The library entry a material phrase (`d`, `n` words from the word `w`) stands for
    /// after the pending modifiers.
    fn material_name(&self, d: &'static MaterialDef, n: usize, w: &str) -> &'static str {
        let pending = &self.pending;
        // A colour word before a metal means paint over it ("a red metal box").
        let mut material = d.name;
        if d.metallic > 0.5 && pending.color.is_some() && !matches!(d.name, "gold" | "silver" | "copper" | "brass" | "bronze") {
            material = "painted metal";
        }
        // Plain "metal" for parts ("with metal details", "and metal legs") is bare: small
        // metal parts are plated or bare far more often than painted, while a body said
        // to be metal is mostly paint (the library's note on "painted metal").
        if d.name == "painted metal" && self.seen_with && n == 1 && w == "metal" && pending.color.is_none() {
            material = "steel";
        }
        // Rust asked for on iron or steel is the rusty iron entry.
        if pending.rust > 0.0 && (matches!(d.name, "iron" | "steel") || w == "metal") {
            material = "rusty iron";
        }
        material
    }

    /// A condition or colour word at `i`, taken into the pending modifiers: whether it was one.
    fn modifier(&mut self, i: usize) -> bool {
        let w = self.words[i].as_str();
        let pending = &mut self.pending;
        let mut used = true;
        match w {
            "rusty" | "rusted" | "corroded" => pending.rust = pending.rust.max(0.7),
            "worn" | "weathered" | "old" | "used" | "aged" | "antique" | "battered" | "scratched" => pending.wear = pending.wear.max(0.6),
            "battle" => pending.wear = pending.wear.max(0.8),
            "dirty" | "grimy" | "dusty" => pending.dirt = pending.dirt.max(0.7),
            "polished" | "shiny" | "glossy" | "lacquered" | "varnished" => pending.roughness_shift -= 0.15,
            "matte" | "rough" | "raw" => pending.roughness_shift += 0.15,
            _ => used = false,
        }
        // "an orange" is the fruit; "an orange cat" or "an orange plastic toy" the colour.
        let words = self.words;
        let names_what_follows = |k: usize| k < words.len() && (material_at(words, k).is_some() || object_at(words, k).is_some());
        let colour_is_the_object = object_at(words, i).is_some() && !names_what_follows(i + 1);
        if !used
            && !colour_is_the_object
            && let Some((_, c)) = COLOURS.iter().find(|(n, _)| *n == w)
        {
            self.pending.color = Some(*c);
            used = true;
        }
        if used {
            self.pending_words.push(w.to_string());
        }
        used
    }

    /// The object noun at `i`, taking the pending modifiers (kept with the first object's
    /// material): where the next word is, if there is one.
    fn object(&mut self, i: usize) -> Option<usize> {
        let (mat, noun, n) = object_at(self.words, i)?;
        if self.object_material.is_none() {
            if self.pending.color.is_none() {
                self.pending.color = noun_colour(noun);
            }
            let mut words_used = self.pending_words.clone();
            words_used.extend(self.words[i..i + n].iter().cloned());
            self.object_material = Some((mat, self.pending, words_used.join(" ")));
        }
        // Modifiers before an object noun stay with it, not with a later material.
        self.pending = Modifiers::default();
        self.pending_words.clear();
        Some(i + n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn main_material_and_parts_are_read_as_meant() {
        let r = read("a wooden barrel with rusty iron bands");
        assert_eq!(r.wanted.len(), 2, "{r:?}");
        assert_eq!(r.wanted[0].material, "wood");
        assert_eq!((r.wanted[1].material, r.wanted[1].role.as_deref()), ("rusty iron", Some("bands")));
        assert!(r.wanted[1].modifiers.rust > 0.5);
        let g = read("a gold barrel");
        assert_eq!(g.wanted.iter().map(|w| w.material).collect::<Vec<_>>(), vec!["gold"]);
    }

    #[test]
    fn colours_conditions_and_objects_stand_in_for_materials() {
        let apple = read("a red apple");
        assert_eq!(apple.wanted[0].material, "fruit");
        assert!(apple.wanted[0].modifiers.color.is_some_and(|c| c[0] > 0.5 && c[1] < 0.2));
        let shelf = read("a worn wooden bookshelf");
        assert_eq!(shelf.wanted[0].material, "wood");
        assert!(shelf.wanted[0].modifiers.wear > 0.0);
        let tea = read("a white porcelain tea set");
        assert_eq!(tea.wanted[0].material, "porcelain");
        assert!(tea.wanted[0].modifiers.color.is_some());
        let helmet = read("a battle-worn sci-fi metal helmet");
        assert_eq!(helmet.wanted[0].material, "painted metal");
        assert!(helmet.wanted[0].modifiers.wear >= 0.8);
        let statue = read("a marble statue");
        assert_eq!(statue.wanted[0].material, "marble");
        assert_eq!(read("a red metal box").wanted[0].material, "painted metal");
    }

    #[test]
    fn a_material_after_with_is_for_parts_and_the_object_keeps_the_body() {
        let shelf = read("a bookshelf with brass handles");
        assert_eq!(shelf.wanted.iter().map(|w| (w.material, w.secondary)).collect::<Vec<_>>(), vec![("wood", false), ("brass", true)]);
        assert_eq!(shelf.wanted[1].role.as_deref(), Some("handles"));
        let racquet = read("a tennis racquet with a rubber grip");
        assert_eq!(racquet.wanted.len(), 1);
        assert!(racquet.wanted[0].secondary && racquet.wanted[0].role.as_deref() == Some("grip"));
        // Named before "with", a material is the body's.
        let barrel = read("a wooden barrel with rusty iron bands");
        assert!(!barrel.wanted[0].secondary && barrel.wanted[1].secondary);
    }

    #[test]
    fn plain_metal_is_paint_and_named_metals_are_bare() {
        // "toy" is the object, not a second material: the car's body is the metal.
        assert_eq!(read("a metal toy car").wanted.iter().map(|w| w.material).collect::<Vec<_>>(), ["painted metal"]);
        assert_eq!(read("a toy car").wanted.iter().map(|w| w.material).collect::<Vec<_>>(), ["plastic"]);
        // Words that say paint are told from plain "metal", whose finish the albedo decides.
        let painted = |p: &str| read(p).wanted[0].modifiers.painted;
        assert!(painted("a painted metal box") && painted("a red metal box") && !painted("a metal box") && !painted("a tin can"));
        assert_eq!(read("a small tin oil can").wanted[0].material, "painted metal");
        assert_eq!(read("a rusty old metal bucket").wanted[0].material, "rusty iron");
        assert_eq!(read("a steel knife").wanted[0].material, "steel");
        assert_eq!(read("a chrome lamp").wanted[0].material, "chrome");
        assert_eq!(read("a wooden barrel with iron bands").wanted[1].material, "iron");
        // Metal for parts is bare, unless painted or coloured.
        assert_eq!(read("a plastic boombox with metal details").wanted[1].material, "steel");
        assert_eq!(read("a wicker chair with a fabric cushion and metal legs").wanted[2].material, "steel");
        assert_eq!(read("a wooden chair with red metal legs").wanted[1].material, "painted metal");
        assert_eq!(read("a metal and plastic kitchen mixer").wanted[0].material, "painted metal");
    }

    #[test]
    fn fruit_takes_its_own_colour_unless_one_is_given() {
        let yellowish = |c: Option<[f32; 3]>| c.is_some_and(|c| c[0] > 0.8 && c[1] > 0.7 && c[2] < 0.35);
        for p in ["a banana", "a lemon", "two ripe bananas"] {
            let r = read(p);
            assert_eq!(r.wanted[0].material, "fruit", "{p}");
            assert!(yellowish(r.wanted[0].modifiers.color), "{p}: {:?}", r.wanted[0].modifiers.color);
        }
        let orange = read("an orange");
        assert_eq!(orange.wanted[0].material, "fruit");
        assert!(orange.wanted[0].modifiers.color.is_some_and(|c| c[0] > 0.8 && c[1] > 0.35 && c[1] < 0.6 && c[2] < 0.2));
        // The colour word before a thing is still a colour.
        let cat = read("an orange plastic toy");
        assert_eq!(cat.wanted[0].material, "plastic");
        assert!(cat.wanted[0].modifiers.color.is_some());
        // A given colour wins over the fruit's own.
        let green = read("a green banana");
        assert!(green.wanted[0].modifiers.color.is_some_and(|c| c[1] > c[0]));
        // No noun colour where the noun has none: an apple keeps the fruit entry's red.
        assert!(read("an apple").wanted[0].modifiers.color.is_none());
        assert_eq!(read("a tree stump").wanted[0].material, "weathered wood");
        assert_eq!(read("a carbon fiber bike frame").wanted[0].material, "carbon fibre");
    }

    #[test]
    fn unknown_words_are_reported_and_nothing_is_invented() {
        let r = read("a flumph");
        assert!(r.wanted.is_empty());
        assert_eq!(r.unknown, vec!["flumph".to_string()]);
        assert!(read("").wanted.is_empty());
    }
}
