//! Attention, BasicTransformerBlock and Transformer2DModel as diffusers 0.28 defines them
//! (`attention_processor.py` with AttnProcessor2_0, `attention.py`, `transformer_2d.py`).
//!
//! Attention is memory-efficient: queries are processed in chunks so that at most
//! `max_score_elements` scores exist at once, and softmax always runs in f32 (diffusers'
//! `upcast_attention`/`upcast_softmax`). At 768² an SD-2.1 self-attention over 9216 tokens
//! would otherwise hold 9216² scores per head and batch.

use candle_core::{D, DType, Module, Result, Tensor};
use candle_nn::VarBuilder;

use matany_kernels::fused_attention;
use matany_kernels::linear::{Linear, linear, linear_no_bias};
use matany_kernels::norm::{GroupNorm, LayerNorm, group_norm, layer_norm};
use matany_kernels::ops::{geglu, on_cpu_kernels, softmax_last_dim, swap_last_two};

/// Most attention scores held at once (elements, f32): 2²⁴ = 64 MiB.
pub const DEFAULT_MAX_SCORE_ELEMENTS: usize = 1 << 24;

/// Multi-head attention (`to_q`, `to_k`, `to_v`, `to_out.0`).
#[derive(Debug, Clone)]
pub struct Attention {
    to_q: Linear,
    to_k: Linear,
    to_v: Linear,
    to_out: Linear,
    heads: usize,
    scale: f64,
    max_score_elements: usize,
}

impl Attention {
    /// `query_dim` → `heads × dim_head`, keys and values from `context_dim` (self-attention
    /// when None).
    pub fn new(vb: VarBuilder, query_dim: usize, context_dim: Option<usize>, heads: usize, dim_head: usize) -> Result<Self> {
        let inner = heads * dim_head;
        let ctx = context_dim.unwrap_or(query_dim);
        Ok(Self {
            to_q: linear_no_bias(query_dim, inner, vb.pp("to_q"))?,
            to_k: linear_no_bias(ctx, inner, vb.pp("to_k"))?,
            to_v: linear_no_bias(ctx, inner, vb.pp("to_v"))?,
            to_out: linear(inner, query_dim, vb.pp("to_out").pp("0"))?,
            heads,
            scale: 1.0 / (dim_head as f64).sqrt(),
            max_score_elements: DEFAULT_MAX_SCORE_ELEMENTS,
        })
    }

    /// Caps the number of scores materialised at once.
    pub fn set_max_score_elements(&mut self, n: usize) {
        self.max_score_elements = n.max(1);
    }

    /// `xs` [B, L, C]; `context` [B, Lk, Ck].
    pub fn forward(&self, xs: &Tensor, context: Option<&Tensor>) -> Result<Tensor> {
        let (b, l, _) = xs.dims3()?;
        let ctx = context.unwrap_or(xs);
        let lk = ctx.dim(1)?;
        // [B, n, heads·d] → [B·heads, n, d].
        let split = |t: Tensor, n: usize| -> Result<Tensor> {
            let c = t.dim(2)?;
            t.reshape((b, n, self.heads, c / self.heads))?.transpose(1, 2)?.contiguous()?.reshape((b * self.heads, n, c / self.heads))
        };
        let q = split(self.to_q.forward(xs)?, l)?;
        let k = split(self.to_k.forward(ctx)?, lk)?;
        let v = split(self.to_v.forward(ctx)?, lk)?;
        let out = scaled_dot_product_attention(&q, &k, &v, self.scale, self.max_score_elements)?;
        let out = out.reshape((b, self.heads, l, ()))?.transpose(1, 2)?.reshape((b, l, ()))?;
        self.to_out.forward(&out)
    }
}

/// softmax(q · kᵀ · scale) · v for q [N, L, D], k and v [N, Lk, D], the softmax in f32
/// whatever the input dtype; at most `max_score_elements` scores exist at once. On the CPU
/// this is [`fused_attention::attention`]; elsewhere candle's ops over query chunks.
pub fn scaled_dot_product_attention(q: &Tensor, k: &Tensor, v: &Tensor, scale: f64, max_score_elements: usize) -> Result<Tensor> {
    let in_dtype = q.dtype();
    let (q, k, v) = (q.to_dtype(DType::F32)?, k.to_dtype(DType::F32)?, v.to_dtype(DType::F32)?);
    let out = if q.device().is_cpu() {
        fused_attention::attention(&q, &k, &v, scale, max_score_elements)?
    } else {
        chunked_attention(&q, &k, &v, scale, max_score_elements)?
    };
    out.to_dtype(in_dtype)
}

/// Attention through candle's ops, `max_score_elements` scores at a time (for devices other
/// than the CPU).
fn chunked_attention(q: &Tensor, k: &Tensor, v: &Tensor, scale: f64, max_score_elements: usize) -> Result<Tensor> {
    let (n, l, _) = q.dims3()?;
    let lk = k.dim(1)?;
    let kt = (k.transpose(1, 2)?.contiguous()? * scale)?;
    let chunk = (max_score_elements / (n * lk).max(1)).clamp(1, l);
    let mut parts = Vec::with_capacity(l.div_ceil(chunk));
    let mut start = 0;
    while start < l {
        let c = chunk.min(l - start);
        parts.push(softmax_last_dim(&q.narrow(1, start, c)?.matmul(&kt)?)?.matmul(v)?);
        start += c;
    }
    Tensor::cat(&parts, 1)
}

/// GEGLU feed-forward: `net.2(h · gelu(g))` with `[h, g] = net.0.proj(x)`.
#[derive(Debug, Clone)]
struct FeedForward {
    proj: Linear,
    out: Linear,
}

impl FeedForward {
    fn new(vb: VarBuilder, dim: usize) -> Result<Self> {
        let inner = 4 * dim;
        Ok(Self { proj: linear(dim, 2 * inner, vb.pp("net").pp("0").pp("proj"))?, out: linear(inner, dim, vb.pp("net").pp("2"))? })
    }

    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let hg = self.proj.forward(xs)?;
        // diffusers' GEGLU uses the exact (erf) GELU.
        let gated = if on_cpu_kernels(&hg) {
            geglu(&hg)?
        } else {
            let parts = hg.chunk(2, D::Minus1)?;
            (&parts[0] * parts[1].gelu_erf()?)?
        };
        self.out.forward(&gated)
    }
}

/// Self-attention, cross-attention and feed-forward, each pre-normed and residual.
#[derive(Debug, Clone)]
pub struct BasicTransformerBlock {
    norm1: LayerNorm,
    attn1: Attention,
    norm2: LayerNorm,
    attn2: Attention,
    norm3: LayerNorm,
    ff: FeedForward,
}

impl BasicTransformerBlock {
    fn new(vb: VarBuilder, dim: usize, heads: usize, context_dim: usize) -> Result<Self> {
        let dim_head = dim / heads;
        Ok(Self {
            norm1: layer_norm(dim, 1e-5, vb.pp("norm1"))?,
            attn1: Attention::new(vb.pp("attn1"), dim, None, heads, dim_head)?,
            norm2: layer_norm(dim, 1e-5, vb.pp("norm2"))?,
            attn2: Attention::new(vb.pp("attn2"), dim, Some(context_dim), heads, dim_head)?,
            norm3: layer_norm(dim, 1e-5, vb.pp("norm3"))?,
            ff: FeedForward::new(vb.pp("ff"), dim)?,
        })
    }

    fn forward(&self, xs: &Tensor, context: &Tensor) -> Result<Tensor> {
        let xs = (self.attn1.forward(&self.norm1.forward(xs)?, None)? + xs)?;
        let xs = (self.attn2.forward(&self.norm2.forward(&xs)?, Some(context))? + xs)?;
        self.ff.forward(&self.norm3.forward(&xs)?)? + xs
    }
}

/// Projection in and out of a token sequence: linear (SD 2.x) or 1×1 convolution (SD 1.x).
#[derive(Debug, Clone)]
enum Proj {
    Linear(Linear),
    Conv(matany_kernels::conv::Conv2d),
}

/// The spatial transformer (`Transformer2DModel`): GroupNorm, project to tokens, transformer
/// blocks, project back, residual.
#[derive(Debug, Clone)]
pub struct Transformer2D {
    norm: GroupNorm,
    proj_in: Proj,
    blocks: Vec<BasicTransformerBlock>,
    proj_out: Proj,
}

/// Settings for [`Transformer2D`].
#[derive(Debug, Clone, Copy)]
pub struct TransformerConfig {
    /// Attention heads.
    pub heads: usize,
    /// Width of the text context.
    pub context_dim: usize,
    /// GroupNorm groups.
    pub groups: usize,
    /// Linear (true, SD 2.x) or 1×1 convolution projections.
    pub linear_projection: bool,
    /// Number of transformer blocks.
    pub depth: usize,
}

impl Transformer2D {
    /// A spatial transformer over `channels` channels.
    pub fn new(vb: VarBuilder, channels: usize, cfg: TransformerConfig) -> Result<Self> {
        let proj = |name: &str| -> Result<Proj> {
            if cfg.linear_projection {
                Ok(Proj::Linear(linear(channels, channels, vb.pp(name))?))
            } else {
                Ok(Proj::Conv(matany_kernels::conv::conv2d(channels, channels, 1, Default::default(), vb.pp(name))?))
            }
        };
        let blocks = (0..cfg.depth)
            .map(|i| BasicTransformerBlock::new(vb.pp("transformer_blocks").pp(i.to_string()), channels, cfg.heads, cfg.context_dim))
            .collect::<Result<Vec<_>>>()?;
        // diffusers builds this GroupNorm with eps 1e-6.
        Ok(Self { norm: group_norm(cfg.groups, channels, 1e-6, vb.pp("norm"))?, proj_in: proj("proj_in")?, blocks, proj_out: proj("proj_out")? })
    }

    /// Caps attention memory in every block.
    pub fn set_max_score_elements(&mut self, n: usize) {
        for b in &mut self.blocks {
            b.attn1.set_max_score_elements(n);
            b.attn2.set_max_score_elements(n);
        }
    }

    /// `xs` [B, C, H, W], `context` [B, L, D].
    pub fn forward(&self, xs: &Tensor, context: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = xs.dims4()?;
        let residual = xs;
        let x = self.norm.forward(xs)?;
        let to_tokens = |x: Tensor| swap_last_two(&x.reshape((b, c, h * w))?);
        let mut x = match &self.proj_in {
            Proj::Linear(l) => l.forward(&to_tokens(x)?)?,
            Proj::Conv(cv) => to_tokens(cv.forward(&x)?)?,
        };
        for block in &self.blocks {
            x = block.forward(&x, context)?;
        }
        let to_image = |x: Tensor| swap_last_two(&x)?.reshape((b, c, h, w));
        let x = match &self.proj_out {
            Proj::Linear(l) => to_image(l.forward(&x)?)?,
            Proj::Conv(cv) => cv.forward(&to_image(x)?)?,
        };
        x + residual
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use matany_kernels::max_diff;

    #[test]
    fn chunked_attention_equals_the_fused_kernel() {
        // 257 queries so chunks are uneven; 77 keys as a text context.
        let dev = Device::Cpu;
        let q = crate::seeded::randn(0f32, 1.0, (8, 257, 8), &dev).unwrap();
        let k = crate::seeded::randn(0f32, 1.0, (8, 77, 8), &dev).unwrap();
        let v = crate::seeded::randn(0f32, 1.0, (8, 77, 8), &dev).unwrap();
        let fused = scaled_dot_product_attention(&q, &k, &v, 0.35, DEFAULT_MAX_SCORE_ELEMENTS).unwrap();
        // At most 8 · 10 · 77 scores at once: chunks of 10 queries.
        let chunked = chunked_attention(&q, &k, &v, 0.35, 8 * 10 * 77).unwrap();
        assert!(max_diff(&fused, &chunked) < 1e-5, "{}", max_diff(&fused, &chunked));
    }
}
