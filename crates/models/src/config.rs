//! Configs read from diffusers' `config.json`, with the JSON's own field names.

use std::path::Path;

use serde::Deserialize;

use crate::error::{ModelsError, Result};

/// An integer or one per block (diffusers accepts both for head counts).
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum PerBlock {
    /// The same for every block.
    One(usize),
    /// One entry per block.
    Each(Vec<usize>),
}

impl PerBlock {
    /// The value for block `i`.
    pub fn get(&self, i: usize) -> usize {
        match self {
            PerBlock::One(v) => *v,
            PerBlock::Each(v) => v.get(i).copied().unwrap_or_else(|| v.last().copied().unwrap_or(1)),
        }
    }
}

fn d_true() -> bool {
    true
}
fn d_one() -> usize {
    1
}
fn d_two() -> usize {
    2
}
fn d_four() -> usize {
    4
}
fn d_groups() -> usize {
    32
}
fn d_eps() -> f64 {
    1e-5
}
fn d_scale() -> f64 {
    1.0
}

/// A down block of diffusers' U-Net, by its class name; other classes are refused when the
/// config is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum DownBlock {
    /// `CrossAttnDownBlock2D`: resnets with transformers.
    #[serde(rename = "CrossAttnDownBlock2D")]
    CrossAttention,
    /// `DownBlock2D`: resnets alone.
    #[serde(rename = "DownBlock2D")]
    Plain,
}

/// An up block of diffusers' U-Net, by its class name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum UpBlock {
    /// `CrossAttnUpBlock2D`: resnets with transformers.
    #[serde(rename = "CrossAttnUpBlock2D")]
    CrossAttention,
    /// `UpBlock2D`: resnets alone.
    #[serde(rename = "UpBlock2D")]
    Plain,
}
/// `unet/config.json` of `UNet2DConditionModel` / the reference's `UNet2DConditionModelPBR`.
#[derive(Debug, Clone, Deserialize)]
pub struct UNetConfig {
    /// Class name, e.g. "UNet2DConditionModelPBR".
    #[serde(rename = "_class_name", default)]
    pub class_name: String,
    /// Input channels of each head's `conv_in` (13 estimator, 12 refiner).
    pub in_channels: usize,
    /// Output channels per head (4 for latent models, 3 for pixel-space models).
    #[serde(default = "d_four")]
    pub out_channels: usize,
    /// Channels per resolution level.
    pub block_out_channels: Vec<usize>,
    /// Down block types.
    pub down_block_types: Vec<DownBlock>,
    /// Up block types; absent in ControlNet configs.
    #[serde(default)]
    pub up_block_types: Vec<UpBlock>,
    /// Resnets per down block.
    #[serde(default = "d_two")]
    pub layers_per_block: usize,
    /// diffusers' quirk: in SD configs this is the number of heads, not their width.
    #[serde(default)]
    pub attention_head_dim: Option<PerBlock>,
    /// Number of heads, when given explicitly (takes precedence).
    #[serde(default)]
    pub num_attention_heads: Option<PerBlock>,
    /// Width of the text embedding.
    pub cross_attention_dim: usize,
    /// Linear (SD 2.x) or convolutional transformer projections.
    #[serde(default)]
    pub use_linear_projection: bool,
    /// Softmax in f32 (always done here).
    #[serde(default)]
    pub upcast_attention: bool,
    /// GroupNorm groups.
    #[serde(default = "d_groups")]
    pub norm_num_groups: usize,
    /// GroupNorm epsilon.
    #[serde(default = "d_eps")]
    pub norm_eps: f64,
    /// Timestep features as [cos, sin].
    #[serde(default = "d_true")]
    pub flip_sin_to_cos: bool,
    /// Timestep frequency shift.
    #[serde(default)]
    pub freq_shift: f64,
    /// Downsampler padding.
    #[serde(default = "d_one")]
    pub downsample_padding: usize,
    /// Mid block output scale.
    #[serde(default = "d_scale")]
    pub mid_block_scale_factor: f64,
    /// Transformer depth per attention.
    #[serde(default = "d_one")]
    pub transformer_layers_per_block: usize,
    /// The reference forces 12 here: the latent channels of the three heads.
    #[serde(default)]
    pub in_channels_no_cond: Option<usize>,
    /// Must be null (see official-pipeline.md §1).
    #[serde(default)]
    pub addition_embed_type: Option<String>,
    /// Must be null.
    #[serde(default)]
    pub class_embed_type: Option<String>,
}

impl UNetConfig {
    /// Reads and validates a config file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelsError::Io { path: path.to_path_buf(), source })?;
        let cfg: UNetConfig = serde_json::from_str(&text).map_err(|e| ModelsError::Config { path: path.to_path_buf(), message: e.to_string() })?;
        cfg.validate().map_err(|message| ModelsError::Config { path: path.to_path_buf(), message })?;
        Ok(cfg)
    }

    /// Checks what the implementation relies on.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let n = self.block_out_channels.len();
        if n < 2 {
            return Err("block_out_channels needs at least two levels".into());
        }
        if self.down_block_types.len() != n || self.up_block_types.len() != n {
            return Err(format!("{n} block_out_channels but {} down and {} up block types", self.down_block_types.len(), self.up_block_types.len()));
        }
        if self.addition_embed_type.is_some() || self.class_embed_type.is_some() {
            return Err("class and added embeddings are not supported (the reference's released config must have them null)".into());
        }
        if self.norm_num_groups == 0 {
            return Err("norm_num_groups is 0 (GroupNorm needs at least one group)".into());
        }
        if self.block_out_channels.iter().any(|c| c % self.norm_num_groups != 0) {
            return Err(format!("block_out_channels {:?} must be multiples of norm_num_groups {}", self.block_out_channels, self.norm_num_groups));
        }
        for i in 0..n {
            let heads = self.heads(i);
            if heads == 0 || !self.block_out_channels[i].is_multiple_of(heads) {
                return Err(format!("block {i}: {} channels cannot be split into {heads} heads", self.block_out_channels[i]));
            }
        }
        Ok(())
    }

    /// Attention heads at level `i` (diffusers: num_attention_heads or attention_head_dim).
    pub fn heads(&self, i: usize) -> usize {
        self.num_attention_heads.as_ref().or(self.attention_head_dim.as_ref()).map_or(8, |h| h.get(i))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_with_zero_groups_or_heads_is_refused_not_divided_by() {
        let base = serde_json::json!({
            "in_channels": 8, "out_channels": 4, "block_out_channels": [32, 64], "layers_per_block": 1,
            "down_block_types": ["DownBlock2D", "CrossAttnDownBlock2D"], "up_block_types": ["CrossAttnUpBlock2D", "UpBlock2D"],
            "cross_attention_dim": 16, "attention_head_dim": 4, "norm_num_groups": 8
        });
        let parse = |v: serde_json::Value| serde_json::from_value::<UNetConfig>(v).expect("parses");
        assert!(parse(base.clone()).validate().is_ok());
        let mut groups = base.clone();
        groups["norm_num_groups"] = serde_json::json!(0);
        assert!(parse(groups).validate().err().is_some_and(|e| e.contains("norm_num_groups")));
        let mut heads = base.clone();
        heads["attention_head_dim"] = serde_json::json!(0);
        assert!(parse(heads).validate().err().is_some_and(|e| e.contains("heads")));
        // Block classes are read as what they are: a down block in the up list, or a class
        // the U-Net does not build, is refused by name when the file is read.
        let blocks = parse(base.clone());
        assert_eq!((blocks.down_block_types[1], blocks.up_block_types[1]), (DownBlock::CrossAttention, UpBlock::Plain));
        for (key, list) in [
            ("up_block_types", serde_json::json!(["CrossAttnDownBlock2D", "UpBlock2D"])),
            ("down_block_types", serde_json::json!(["AttnDownBlock2D", "DownBlock2D"])),
        ] {
            let mut bad = base.clone();
            bad[key] = list;
            let e = serde_json::from_value::<UNetConfig>(bad).err().map(|e| e.to_string()).unwrap_or_default();
            assert!(e.contains("unknown variant") && e.contains("DownBlock2D"), "{key}: {e}");
        }
    }
}
