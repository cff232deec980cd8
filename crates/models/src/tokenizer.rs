//! The CLIP tokenizer, built from the `vocab.json` + `merges.txt` that SD-2.x repositories ship
//! (they have no `tokenizer.json`), with Hugging Face's CLIP normalization, pre-tokenization
//! and byte-level BPE (`</w>` end-of-word suffix), through the `tokenizers` crate.

use std::path::Path;

use serde_json::json;
use tokenizers::Tokenizer;

use crate::error::{ModelsError, Result};

/// CLIP's word pattern (OpenAI `simple_tokenizer.py`, as in HF's CLIPTokenizerFast).
const PATTERN: &str = r"'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+";

/// A CLIP tokenizer padding to a fixed length.
pub struct ClipTokenizer {
    tokenizer: Tokenizer,
    bos: u32,
    eos: u32,
    pad: u32,
    /// Sequence length (77).
    pub max_len: usize,
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> ModelsError + '_ {
    move |source| ModelsError::Io { path: path.to_path_buf(), source }
}

impl ClipTokenizer {
    /// Reads `vocab.json`, `merges.txt` and (if present) `tokenizer_config.json` from `dir`.
    /// The padding token comes from the config (SD-2.x: "!"), else end-of-text (SD-1.x).
    pub fn load(dir: &Path) -> Result<Self> {
        let vocab_path = dir.join("vocab.json");
        let merges_path = dir.join("merges.txt");
        let vocab: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&std::fs::read_to_string(&vocab_path).map_err(io(&vocab_path))?)
            .map_err(|e| ModelsError::Config { path: vocab_path.clone(), message: e.to_string() })?;
        let merges_text = std::fs::read_to_string(&merges_path).map_err(io(&merges_path))?;
        let merges: Vec<String> = merges_text.lines().filter(|l| !l.starts_with("#version") && !l.trim().is_empty()).map(str::to_string).collect();
        let cfg_path = dir.join("tokenizer_config.json");
        let pad_token = std::fs::read_to_string(&cfg_path).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok()).and_then(|v| {
            let p = &v["pad_token"];
            p.as_str().map(str::to_string).or_else(|| p["content"].as_str().map(str::to_string))
        });
        let max_len = std::fs::read_to_string(&cfg_path)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["model_max_length"].as_u64())
            .filter(|&n| n > 2 && n <= 4096)
            .unwrap_or(77) as usize;
        Self::from_parts(vocab, merges, pad_token.as_deref(), max_len).map_err(|message| ModelsError::Config { path: vocab_path, message })
    }

    /// Builds the tokenizer from a vocabulary and merge list.
    pub fn from_parts(
        vocab: serde_json::Map<String, serde_json::Value>,
        merges: Vec<String>,
        pad_token: Option<&str>,
        max_len: usize,
    ) -> std::result::Result<Self, String> {
        let id = |t: &str| vocab.get(t).and_then(|v| v.as_u64()).map(|v| v as u32);
        let bos = id("<|startoftext|>").ok_or("vocabulary lacks <|startoftext|>")?;
        let eos = id("<|endoftext|>").ok_or("vocabulary lacks <|endoftext|>")?;
        let pad = match pad_token {
            Some(p) => id(p).ok_or_else(|| format!("padding token {p:?} is not in the vocabulary"))?,
            None => eos,
        };
        let spec = json!({
            "version": "1.0",
            "truncation": null,
            "padding": null,
            "added_tokens": [
                { "id": bos, "content": "<|startoftext|>", "single_word": false, "lstrip": false, "rstrip": false, "normalized": true, "special": true },
                { "id": eos, "content": "<|endoftext|>", "single_word": false, "lstrip": false, "rstrip": false, "normalized": true, "special": true }
            ],
            "normalizer": { "type": "Sequence", "normalizers": [
                { "type": "NFC" },
                { "type": "Replace", "pattern": { "Regex": "\\s+" }, "content": " " },
                { "type": "Lowercase" }
            ]},
            "pre_tokenizer": { "type": "Sequence", "pretokenizers": [
                { "type": "Split", "pattern": { "Regex": PATTERN }, "behavior": "Removed", "invert": true },
                { "type": "ByteLevel", "add_prefix_space": false, "trim_offsets": true, "use_regex": false }
            ]},
            "post_processor": null,
            "decoder": { "type": "ByteLevel", "add_prefix_space": true, "trim_offsets": true, "use_regex": true },
            "model": {
                "type": "BPE", "dropout": null, "unk_token": "<|endoftext|>", "continuing_subword_prefix": "",
                "end_of_word_suffix": "</w>", "fuse_unk": false, "byte_fallback": false,
                "vocab": vocab, "merges": merges
            }
        });
        let tokenizer: Tokenizer = spec.to_string().parse().map_err(|e| format!("cannot build the tokenizer: {e}"))?;
        Ok(Self { tokenizer, bos, eos, pad, max_len })
    }

    /// `[BOS, tokens…, EOS, PAD…]`, truncated and padded to `max_len`, as SD pipelines do.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        let enc = self.tokenizer.encode(text, false).map_err(|e| ModelsError::Invalid(format!("cannot tokenize {text:?}: {e}")))?;
        let mut ids = Vec::with_capacity(self.max_len);
        ids.push(self.bos);
        ids.extend(enc.get_ids().iter().take(self.max_len - 2));
        ids.push(self.eos);
        ids.resize(self.max_len, self.pad);
        Ok(ids)
    }

    /// The padding token id.
    pub fn pad_id(&self) -> u32 {
        self.pad
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> ClipTokenizer {
        // Byte-level symbols for "a", "b", "!" and a merge that makes "ab</w>".
        let vocab: serde_json::Map<String, serde_json::Value> =
            [("!", 0), ("a", 1), ("b", 2), ("a</w>", 3), ("b</w>", 4), ("ab</w>", 5), ("!</w>", 6), ("<|startoftext|>", 7), ("<|endoftext|>", 8)]
                .into_iter()
                .map(|(k, v)| (k.to_string(), json!(v)))
                .collect();
        ClipTokenizer::from_parts(vocab, vec!["a b</w>".into()], Some("!"), 8).unwrap()
    }

    #[test]
    fn empty_prompt_is_bos_eos_then_padding() {
        assert_eq!(tiny().encode("").unwrap(), [7, 8, 0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn words_are_lowercased_merged_and_truncated() {
        let t = tiny();
        // "AB" → lowercase "ab" → merged into one token; "b" stays alone; punctuation splits.
        assert_eq!(t.encode("AB  b!").unwrap(), [7, 5, 4, 6, 8, 0, 0, 0]);
        // Truncation keeps BOS and EOS.
        let long = t.encode("a a a a a a a a a").unwrap();
        assert_eq!(long.len(), 8);
        assert_eq!((long[0], long[7]), (7, 8));
    }
}
