//! The compact models' text input: a fixed word vocabulary of material and shape words, so
//! that "gold", "wooden" or "rusty iron" can steer generation for texture-less meshes.

/// Words per prompt (longer prompts keep their first words).
pub const MAX_WORDS: usize = 8;

const WORDS: &[&str] = &[
    "<pad>",
    "<unk>",
    "a",
    "an",
    "the",
    "with",
    "and",
    "of",
    "made",
    "wooden",
    "wood",
    "painted",
    "gold",
    "golden",
    "brushed",
    "steel",
    "rusty",
    "iron",
    "rust",
    "copper",
    "stone",
    "ceramic",
    "plastic",
    "rubber",
    "fabric",
    "cloth",
    "leather",
    "organic",
    "metal",
    "metallic",
    "shiny",
    "rough",
    "matte",
    "glossy",
    "barrel",
    "table",
    "mug",
    "lamp",
    "bottle",
    "vase",
    "rock",
    "star",
    "object",
    "bands",
    "legs",
    "handle",
    "shade",
    "cap",
    "parts",
    "red",
    "green",
    "blue",
    "yellow",
    "white",
    "black",
    "brown",
    "grey",
    "gray",
    "silver",
    "bronze",
    "marble",
    "clay",
    "porcelain",
    "velvet",
    "chair",
    "box",
];

/// Word ↔ id.
#[derive(Clone, Debug)]
pub struct Vocabulary {
    words: Vec<String>,
}

impl Default for Vocabulary {
    fn default() -> Self {
        Vocabulary { words: WORDS.iter().map(|w| w.to_string()).collect() }
    }
}

impl Vocabulary {
    /// Number of words (ids are below this).
    pub fn len(&self) -> usize {
        self.words.len()
    }

    /// Whether the vocabulary is empty.
    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    /// The words, in id order.
    pub fn words(&self) -> &[String] {
        &self.words
    }

    /// Lower-cased words to ids (unknown words → `<unk>`), padded to [`MAX_WORDS`].
    pub fn encode(&self, text: &str) -> Vec<u32> {
        let mut ids: Vec<u32> = text
            .split(|c: char| !c.is_alphanumeric())
            .filter(|w| !w.is_empty())
            .map(|w| {
                let w = w.to_lowercase();
                self.words.iter().position(|v| *v == w).unwrap_or(1) as u32
            })
            .take(MAX_WORDS)
            .collect();
        ids.resize(MAX_WORDS, 0);
        ids
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn captions_encode_to_known_ids() {
        let v = Vocabulary::default();
        let ids = v.encode("A Wooden barrel, RUSTY iron bands; sparkles");
        assert_eq!(ids.len(), MAX_WORDS);
        assert_eq!(v.words()[ids[1] as usize], "wooden");
        assert_eq!(v.words()[ids[3] as usize], "rusty");
        assert_eq!(ids[6], 1, "'sparkles' is unknown");
        assert_eq!(ids[7], 0, "short prompts are padded");
        let long = v.encode("a b c d e f g h i j gold");
        assert_eq!(long.len(), MAX_WORDS, "long prompts keep their first words");
        assert!(!long.contains(&(v.words().iter().position(|w| w == "gold").unwrap() as u32)));
        assert_eq!(v.encode(""), vec![0; MAX_WORDS]);
    }
}
