//! 2D convolution on the CPU as banded im2col + matrix multiplication, forward and backward.
//!
//! The output rows are taken in bands whose column matrix (im2col) stays within a few MiB;
//! gemm multiplies each band straight into its place in the output, over the bias. The
//! backward rebuilds each band's column matrix and gives ∂W = ∂y · colsᵀ, ∂x = col2im(Wᵀ · ∂y)
//! and ∂b in the same pass, so no column matrix lives from the forward to the backward pass.
//! Two other kernels take the layers they suit better: stride-1 and stride-2 layers over
//! enough pixels, with weights that fit in cache, run as a direct register-tiled convolution
//! over a padded copy of the batch, forward and (stride 1) backward (`shifted.rs`), and 3×3 "same" layers of 128
//! or more channels over enough tiles run forward as Winograd F(2×2, 3×3) (`winograd.rs`).
//! Other devices and dtypes use candle's `conv2d`.

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Module, Result, Shape, Tensor};
use candle_nn::VarBuilder;
use rayon::prelude::*;

use crate::matmul::{Mat, MatMut, matmul_into};
use crate::shifted::Shifted;
use crate::winograd;
use crate::{bias_gradient, contiguous_f32, transpose_window_into, transpose_window_par, unpack_gradients};

/// Geometry of one convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Geometry {
    c: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    pad: usize,
}

impl Geometry {
    fn out_h(&self) -> usize {
        (self.h + 2 * self.pad - self.k) / self.stride + 1
    }
    fn out_w(&self) -> usize {
        (self.w + 2 * self.pad - self.k) / self.stride + 1
    }

    /// The k·k rows of the column matrix of one input channel `src` (H × W), restricted to
    /// the output rows `oys`, into `dst` (k·k rows of `oys.len() · out_w` values). Each output
    /// row is a zero margin, one contiguous (or strided) span of input, a zero margin.
    fn im2col_band(&self, src: &[f32], oys: std::ops::Range<usize>, dst: &mut [f32]) {
        let ow = self.out_w();
        let band = oys.len() * ow;
        for ki in 0..self.k {
            for kj in 0..self.k {
                let (lo, hi) = self.valid_columns(kj);
                let row = &mut dst[(ki * self.k + kj) * band..(ki * self.k + kj + 1) * band];
                for (oy, line) in oys.clone().zip(row.chunks_exact_mut(ow)) {
                    let iy = (oy * self.stride + ki) as isize - self.pad as isize;
                    if iy < 0 || iy >= self.h as isize || lo == hi {
                        line.fill(0.0);
                        continue;
                    }
                    line[..lo].fill(0.0);
                    line[hi..].fill(0.0);
                    let srow = &src[iy as usize * self.w..(iy as usize + 1) * self.w];
                    let first = lo * self.stride + kj - self.pad;
                    match self.stride {
                        1 => line[lo..hi].copy_from_slice(&srow[first..first + hi - lo]),
                        2 => {
                            // The first of each pair: LLVM vectorizes this, where `step_by`
                            // stayed scalar (a stride-2 layer's im2col and col2im were 40 % of
                            // its backward).
                            let (src, n) = (&srow[first..], hi - lo);
                            let full = (src.len() / 2).min(n);
                            for (d, pair) in line[lo..lo + full].iter_mut().zip(src.chunks_exact(2)) {
                                *d = pair[0];
                            }
                            for j in full..n {
                                line[lo + j] = src[2 * j];
                            }
                        }
                        _ => {
                            for (d, &v) in line[lo..hi].iter_mut().zip(srow[first..].iter().step_by(self.stride)) {
                                *d = v;
                            }
                        }
                    }
                }
            }
        }
    }

    /// For kernel column `kj`: the output columns `lo..hi` whose input column
    /// `ox·stride + kj − pad` lies inside the image (the others read padding).
    fn valid_columns(&self, kj: usize) -> (usize, usize) {
        let ow = self.out_w();
        // ox·stride + kj ≥ pad  and  ox·stride + kj < w + pad.
        let lo = self.pad.saturating_sub(kj).div_ceil(self.stride).min(ow);
        let hi = if self.w + self.pad > kj { (self.w + self.pad - kj).div_ceil(self.stride).min(ow) } else { 0 };
        (lo, hi.max(lo))
    }
}

/// Below this many input or output channels, im2col's one product over 9·C terms beats
/// Winograd's 16 products over C terms each.
const WINOGRAD_MIN_CHANNELS: usize = 128;
/// Below this many output tiles per call, transforming the weights outweighs the saving.
const WINOGRAD_MIN_TILES: usize = 256;

/// Below this many grid positions per call (output rows × padded row width / stride), the
/// direct kernel's blocks are too short (each is rounded up to whole 48-pixel tiles) and
/// im2col wins: a 32² image (1,088 positions) runs 1.7× faster direct, a 16² one (288) or
/// four 8² ones (320) slower.
const SHIFTED_MIN_SPAN: usize = 1024;
/// Above this many weights, the direct kernel, which rereads every weight for each pixel
/// tile, runs out of cache (a 1280-channel layer over 8² ran 8× slower than im2col); the
/// compact models' largest layer has 295 K.
const SHIFTED_MAX_WEIGHTS: usize = 1 << 19;

/// Pixels per task of the backward's ∂y transpose.
const TRANSPOSE_SPAN: usize = 256;

/// Output channels per task of the final ∂W transpose.
const DW_TRANSPOSE_SPAN: usize = 16;

/// Floats of column matrix per band (8 MiB).
const BAND_ELEMENTS: usize = 1 << 21;

impl Geometry {
    fn pointwise(&self) -> bool {
        self.k == 1 && self.stride == 1 && self.pad == 0
    }

    /// Whether [`winograd::conv3x3`] computes this convolution of `images` images to `co`
    /// channels: a 3×3 "same" convolution wide enough that its 16 products (each summing over
    /// only `c` input channels) stay efficient, with enough 2×2 output tiles that transforming
    /// the weights (one pass over them per call) costs little beside the products.
    fn winograd(&self, images: usize, co: usize) -> bool {
        let tiles = images * self.h.div_ceil(2) * self.w.div_ceil(2);
        self.k == 3 && self.stride == 1 && self.pad == 1 && self.c >= WINOGRAD_MIN_CHANNELS && co >= WINOGRAD_MIN_CHANNELS && tiles >= WINOGRAD_MIN_TILES
    }

    /// The direct kernel ([`Shifted`]) for this convolution of `images` images into `co`
    /// channels, when it is a stride-1 or stride-2 one with enough output positions, and few
    /// enough weights, for that kernel to beat im2col.
    fn shifted(&self, images: usize, co: usize) -> Option<Shifted> {
        let s = Shifted { images, c: self.c, h: self.h, w: self.w, k: self.k, pad: self.pad, stride: self.stride };
        let positions = images * self.out_h() * (self.w + 2 * self.pad).div_ceil(self.stride);
        let weights = self.c * co * self.k * self.k;
        (matches!(self.stride, 1 | 2) && self.k > 1 && self.pad < self.k && positions >= SHIFTED_MIN_SPAN && weights <= SHIFTED_MAX_WEIGHTS).then_some(s)
    }

    /// Output rows per band: the band's column matrix stays within [`BAND_ELEMENTS`].
    fn band_rows(&self) -> usize {
        if self.pointwise() { self.out_h() } else { (BAND_ELEMENTS / (self.c * self.k * self.k * self.out_w()).max(1)).clamp(1, self.out_h()) }
    }

    /// Whether a batch of `images` runs one image per task, each image's product on one
    /// thread: when every image is one band and there are images enough to go round the pool.
    /// Otherwise the bands run one after another, each product split over the pool, whose
    /// threads then meet at the end of every small product (an 8² layer's is a few hundred
    /// microseconds).
    fn one_image_per_task(&self, images: usize) -> bool {
        images >= rayon::current_num_threads() && self.band_rows() == self.out_h()
    }

    /// The bands of output rows.
    fn bands(&self) -> impl Iterator<Item = std::ops::Range<usize>> + '_ {
        let (oh, rows) = (self.out_h(), self.band_rows());
        (0..oh).step_by(rows).map(move |oy0| oy0..(oy0 + rows).min(oh))
    }

    /// The adjoint of [`Geometry::im2col_band`]: adds the k·k column rows `src` of one channel
    /// (band `oys`) into that channel's input plane `dst`.
    fn col2im_band(&self, src: &[f32], oys: std::ops::Range<usize>, dst: &mut [f32]) {
        let ow = self.out_w();
        let band = oys.len() * ow;
        for ki in 0..self.k {
            for kj in 0..self.k {
                let (lo, hi) = self.valid_columns(kj);
                let row = &src[(ki * self.k + kj) * band..(ki * self.k + kj + 1) * band];
                for (oy, line) in oys.clone().zip(row.chunks_exact(ow)) {
                    let iy = (oy * self.stride + ki) as isize - self.pad as isize;
                    if iy < 0 || iy >= self.h as isize || lo == hi {
                        continue;
                    }
                    let drow = &mut dst[iy as usize * self.w..(iy as usize + 1) * self.w];
                    let first = lo * self.stride + kj - self.pad;
                    // A plain zip vectorizes, and so do pairs at stride 2; `step_by` keeps
                    // the loop scalar.
                    match self.stride {
                        1 => {
                            for (d, &v) in drow[first..first + hi - lo].iter_mut().zip(&line[lo..hi]) {
                                *d += v;
                            }
                        }
                        2 => {
                            let (dst, n) = (&mut drow[first..], hi - lo);
                            let full = (dst.len() / 2).min(n);
                            for (pair, &v) in dst.chunks_exact_mut(2).zip(&line[lo..lo + full]) {
                                pair[0] += v;
                            }
                            for j in full..n {
                                dst[2 * j] += line[lo + j];
                            }
                        }
                        _ => {
                            for (d, &v) in drow[first..].iter_mut().step_by(self.stride).zip(&line[lo..hi]) {
                                *d += v;
                            }
                        }
                    }
                }
            }
        }
    }

    /// The column matrix [C·k·k, pixels] of band `oys` of one image `xb` [C, H, W], in `cols`
    /// (or `xb` itself for a pointwise convolution).
    fn band_columns<'a>(&self, xb: &'a [f32], oys: std::ops::Range<usize>, cols: &'a mut Vec<f32>) -> Mat<'a> {
        let plane = self.out_h() * self.out_w();
        let pixels = oys.len() * self.out_w();
        if self.pointwise() {
            return Mat { data: &xb[oys.start * self.out_w()..], rows: self.c, cols: pixels, row_stride: plane, col_stride: 1 };
        }
        let kk = self.c * self.k * self.k;
        cols.resize(kk * pixels, 0.0);
        cols.par_chunks_mut(self.k * self.k * pixels).zip(xb.par_chunks(self.h * self.w)).for_each(|(dst, src)| self.im2col_band(src, oys.clone(), dst));
        Mat::row_major(cols, kk, pixels)
    }

    /// `y = W ⊛ x + b` for x [B, C, H, W] and W [co, C, k, k]: band by band, gemm writing each
    /// band's product straight into its place in the output, on top of the bias.
    fn forward(&self, x: &[f32], w: &[f32], bias: &[f32], co: usize) -> Vec<f32> {
        let images = x.len() / (self.c * self.h * self.w);
        if self.winograd(images, co) {
            return winograd::conv3x3(x, w, bias, (self.c, self.h, self.w), co, winograd::BAND_ELEMENTS);
        }
        if let Some(s) = self.shifted(images, co) {
            return s.forward(x, w, bias, co);
        }
        let plane = self.out_h() * self.out_w();
        let kk = self.c * self.k * self.k;
        let mut out = crate::zeros(images * co * plane);
        // One bias per channel, or per (image, channel).
        out.par_chunks_mut(plane).enumerate().for_each(|(i, p)| p.fill(bias[i % bias.len()]));
        let weights = Mat::row_major(w, co, kk);
        if self.one_image_per_task(images) {
            x.par_chunks_exact(self.c * self.h * self.w).zip(out.par_chunks_exact_mut(co * plane)).for_each(|(xb, yb)| {
                let mut cols = Vec::new();
                let rhs = self.band_columns(xb, 0..self.out_h(), &mut cols);
                matmul_into(MatMut { data: yb, rows: co, cols: plane, row_stride: plane, col_stride: 1 }, weights, rhs, true, 1);
            });
            return out;
        }
        let threads = rayon::current_num_threads();
        let mut cols = Vec::new();
        for (xb, yb) in x.chunks_exact(self.c * self.h * self.w).zip(out.chunks_exact_mut(co * plane)) {
            for oys in self.bands() {
                let pixels = oys.len() * self.out_w();
                let start = oys.start * self.out_w();
                let rhs = self.band_columns(xb, oys, &mut cols);
                let dst = MatMut { data: &mut yb[start..], rows: co, cols: pixels, row_stride: plane, col_stride: 1 };
                matmul_into(dst, weights, rhs, true, threads);
            }
        }
        out
    }

    /// Gradients of [`Geometry::forward`] for the output gradient `dy`: (∂x, ∂W, ∂b). Each
    /// band's column matrix is rebuilt rather than kept from the forward pass, so training
    /// holds no column matrices between the passes.
    ///
    /// The three are written into one buffer, [∂x | ∂W | ∂b], the output of [`ConvolutionGrad`].
    fn backward(&self, dy: &[f32], x: &[f32], w: &[f32], (co, biases): (usize, usize), input_gradient: bool) -> Vec<f32> {
        // The input gradient is a direct convolution over the co output channels.
        if let Some(s) = self.shifted(x.len() / (self.c * self.h * self.w), co).filter(|s| s.stride == 1) {
            return s.backward(dy, x, w, (co, biases), input_gradient);
        }
        let plane = self.out_h() * self.out_w();
        let kk = self.c * self.k * self.k;
        let image = self.c * self.h * self.w;
        let threads = rayon::current_num_threads();
        let mut packed = crate::zeros(if input_gradient { x.len() } else { 0 } + co * kk + biases);
        let (dx, rest) = packed.split_at_mut(if input_gradient { x.len() } else { 0 });
        let (dw, db) = rest.split_at_mut(co * kk);
        bias_gradient(dy, plane, db);
        // Wᵀ, [kk, co].
        let wt = Mat { data: w, rows: kk, cols: co, row_stride: 1, col_stride: kk };
        // ∂W accumulates transposed, [kk, co] (see the band loop).
        let mut dwt = vec![0f32; kk * co];
        if self.one_image_per_task(x.len() / image) {
            self.backward_per_image(dy, x, wt, input_gradient.then_some(dx), &mut dwt);
            transpose_window_par(&dwt, kk, co, co, dw, DW_TRANSPOSE_SPAN);
            return packed;
        }
        let mut scratch = BandScratch::default();
        for (i, (xb, dyb)) in x.chunks_exact(image).zip(dy.chunks_exact(co * plane)).enumerate() {
            for oys in self.bands() {
                let dxb = if input_gradient { Some(&mut dx[i * image..(i + 1) * image]) } else { None };
                self.band_backward(xb, dyb, oys, wt, dxb, &mut dwt, &mut scratch, threads);
            }
        }
        // Tiled and on the pool: element by element, each write landed on a cache line of
        // its own, and a 1152 × 128 ∂W took a tenth of an 8² layer's backward.
        transpose_window_par(&dwt, kk, co, co, dw, DW_TRANSPOSE_SPAN);
        packed
    }

    /// One band `oys` of one image's backward (`xb` its input, `dyb` its output gradient):
    /// ∂Wᵀ += (∂y · colsᵀ)ᵀ into `dwt` [kk, co], and where `dxb` is given ∂x from
    /// ∂cols = Wᵀ · ∂y folded back onto the input; products on `threads` threads.
    #[allow(clippy::too_many_arguments)]
    fn band_backward(
        &self,
        xb: &[f32],
        dyb: &[f32],
        oys: std::ops::Range<usize>,
        wt: Mat<'_>,
        dxb: Option<&mut [f32]>,
        dwt: &mut [f32],
        scratch: &mut BandScratch,
        threads: usize,
    ) {
        let (plane, kk, co) = (self.out_h() * self.out_w(), self.c * self.k * self.k, wt.cols);
        let pixels = oys.len() * self.out_w();
        let start = oys.start * self.out_w();
        let c = self.band_columns(xb, oys.clone(), &mut scratch.cols);
        // ∂W += ∂y · colsᵀ. Both factors are contiguous along the pixels the product sums
        // over, and gemm wants its left factor contiguous along its rows, so one factor has
        // to be transposed: ∂y (co × pixels) is 9× smaller than the column matrix, which gemm
        // would otherwise transpose while packing it.
        scratch.dyt.resize(co * pixels, 0.0);
        if threads == 1 {
            transpose_window_into(&dyb[start..], co, pixels, plane, &mut scratch.dyt, co);
        } else {
            transpose_window_par(&dyb[start..], co, pixels, plane, &mut scratch.dyt, TRANSPOSE_SPAN);
        }
        let dyt_view = Mat { data: &scratch.dyt, rows: co, cols: pixels, row_stride: 1, col_stride: co };
        let ct = Mat { data: c.data, rows: pixels, cols: kk, row_stride: c.col_stride, col_stride: c.row_stride };
        matmul_into(MatMut { data: dwt, rows: co, cols: kk, row_stride: 1, col_stride: co }, dyt_view, ct, true, threads);
        let Some(dxb) = dxb else { return };
        let dyv = Mat { data: &dyb[start..], rows: co, cols: pixels, row_stride: plane, col_stride: 1 };
        if self.pointwise() {
            matmul_into(MatMut { data: &mut dxb[start..], rows: kk, cols: pixels, row_stride: plane, col_stride: 1 }, wt, dyv, false, threads);
            return;
        }
        scratch.dcols.resize(kk * pixels, 0.0);
        matmul_into(MatMut { data: &mut scratch.dcols, rows: kk, cols: pixels, row_stride: pixels, col_stride: 1 }, wt, dyv, false, threads);
        let taps = self.k * self.k * pixels;
        if threads == 1 {
            dxb.chunks_mut(self.h * self.w).zip(scratch.dcols.chunks(taps)).for_each(|(dst, src)| self.col2im_band(src, oys.clone(), dst));
        } else {
            dxb.par_chunks_mut(self.h * self.w).zip(scratch.dcols.par_chunks(taps)).for_each(|(dst, src)| self.col2im_band(src, oys.clone(), dst));
        }
    }

    /// [`Geometry::backward`] with one image per task ([`Geometry::one_image_per_task`]):
    /// each image's ∂x, and its share of ∂Wᵀ ([kk, co]), added into `dwt` in image order
    /// whatever the pool's size.
    fn backward_per_image(&self, dy: &[f32], x: &[f32], wt: Mat<'_>, dx: Option<&mut [f32]>, dwt: &mut [f32]) {
        let (plane, image, co) = (self.out_h() * self.out_w(), self.c * self.h * self.w, wt.cols);
        let images = x.len() / image;
        let dxs: Vec<Option<&mut [f32]>> = match dx {
            Some(dx) => dx.chunks_exact_mut(image).map(Some).collect(),
            None => (0..images).map(|_| None).collect(),
        };
        let shares: Vec<Vec<f32>> = x
            .par_chunks_exact(image)
            .zip(dy.par_chunks_exact(co * plane))
            .zip(dxs)
            .map(|((xb, dyb), dxb)| {
                let mut share = vec![0f32; dwt.len()];
                self.band_backward(xb, dyb, 0..self.out_h(), wt, dxb, &mut share, &mut BandScratch::default(), 1);
                share
            })
            .collect();
        for share in &shares {
            for (a, &v) in dwt.iter_mut().zip(share) {
                *a += v;
            }
        }
    }
}

/// The buffers one band of the backward reuses from band to band: its column matrix, ∂y
/// transposed, and ∂cols.
#[derive(Default)]
struct BandScratch {
    cols: Vec<f32>,
    dyt: Vec<f32>,
    dcols: Vec<f32>,
}

/// The convolution as one operation (x, W, b) → y: the banded forward, and a backward that
/// gives all three gradients from one pass over the bands ([`Geometry::backward`]).
///
/// Written here because candle's CPU backward for `conv2d` runs a naive transposed
/// convolution (a dot product per output element) and treats the whole gradient map as a
/// kernel for the weight gradient; an im2col + matmul graph instead keeps every layer's full
/// column matrix alive until the backward pass (hundreds of MiB a step, zeroed afresh each
/// time).
struct Convolution {
    g: Geometry,
}

impl CustomOp3 for Convolution {
    fn name(&self) -> &'static str {
        "conv2d"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, w, b) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let co = l2.dims()[0];
        let out = self.g.forward(x, w, b, co);
        Ok((CpuStorage::F32(out), Shape::from((l1.dims()[0], co, self.g.out_h(), self.g.out_w()))))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, b: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // An input no gradient flows to (the network's input image) needs no ∂x.
        let input_gradient = x.track_op();
        let packed =
            grad.contiguous()?.apply_op3_no_bwd(&x.contiguous()?, &w.contiguous()?, &ConvolutionGrad { g: self.g, input_gradient, biases: b.elem_count() })?;
        unpack_gradients(&packed, [input_gradient.then_some(x), Some(w), Some(b)])
    }
}

/// (∂y, x, W) → [∂x | ∂W | ∂b] flattened into one tensor (a custom op has one output), or
/// [∂W | ∂b] without `input_gradient`.
struct ConvolutionGrad {
    g: Geometry,
    input_gradient: bool,
    /// Biases: one per output channel, or one per (image, output channel).
    biases: usize,
}

impl CustomOp3 for ConvolutionGrad {
    fn name(&self) -> &'static str {
        "conv2d-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (dy, x, w) = (contiguous_f32(self.name(), s1, l1)?, contiguous_f32(self.name(), s2, l2)?, contiguous_f32(self.name(), s3, l3)?);
        let packed = self.g.backward(dy, x, w, (l3.dims()[0], self.biases), self.input_gradient);
        let n = packed.len();
        Ok((CpuStorage::F32(packed), Shape::from(n)))
    }
}

/// Settings of a [`Conv2d`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvConfig {
    /// Zero padding on every side.
    pub padding: usize,
    /// Stride.
    pub stride: usize,
}

impl Default for ConvConfig {
    fn default() -> Self {
        ConvConfig { padding: 0, stride: 1 }
    }
}

/// A square-kernel 2D convolution with bias (keys `weight` [C_out, C_in, k, k], `bias`).
#[derive(Debug, Clone)]
pub struct Conv2d {
    weight: Tensor,
    bias: Option<Tensor>,
    cfg: ConvConfig,
}

impl Conv2d {
    /// Wraps existing weights.
    pub fn from_weights(weight: Tensor, bias: Option<Tensor>, cfg: ConvConfig) -> Result<Self> {
        let (_, _, k, k2) = weight.dims4()?;
        if k != k2 {
            candle_core::bail!("only square kernels are supported, got {k}×{k2}");
        }
        Ok(Self { weight, bias, cfg })
    }

    /// The weights.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    fn geometry(&self, x: &Tensor) -> Result<Geometry> {
        let (_, c, h, w) = x.dims4()?;
        let (_, ci, k, _) = self.weight.dims4()?;
        if ci != c {
            candle_core::bail!("conv2d: input has {c} channels, the weights expect {ci}");
        }
        let g = Geometry { c, h, w, k, stride: self.cfg.stride, pad: self.cfg.padding };
        if h + 2 * g.pad < k || w + 2 * g.pad < k {
            candle_core::bail!("conv2d: a {h}×{w} input is smaller than the {k}×{k} kernel");
        }
        Ok(g)
    }

    /// The CPU kernel, over the bias or, with `per_image` [B, co], over bias + per_image
    /// (one value per image and channel); candle records it for the backward pass only when
    /// an input tracks gradients.
    fn forward_cpu(&self, x: &Tensor, per_image: Option<&Tensor>) -> Result<Tensor> {
        let g = self.geometry(x)?;
        let mut b = match &self.bias {
            Some(b) => b.to_dtype(DType::F32)?,
            None => Tensor::zeros(self.weight.dim(0)?, DType::F32, self.weight.device())?,
        };
        if let Some(t) = per_image {
            b = t.to_dtype(DType::F32)?.broadcast_add(&b)?;
        }
        x.contiguous()?.apply_op3(&self.weight.contiguous()?, &b.contiguous()?, Convolution { g })
    }

    /// The convolution plus `per_image` [B, co] broadcast over each image's pixels (a ResNet
    /// block's time embedding): added inside the kernel as a per-image bias, which saves the
    /// separate broadcast addition and, in training, its backward.
    pub fn forward_plus(&self, x: &Tensor, per_image: &Tensor) -> Result<Tensor> {
        let (b, co) = (x.dim(0)?, self.weight.dim(0)?);
        if per_image.dims() != [b, co] {
            candle_core::bail!("conv2d: per-image bias {:?} does not match {b} images × {co} channels", per_image.dims());
        }
        if x.device().is_cpu() && x.dtype() == DType::F32 && self.weight.dtype() == DType::F32 {
            return self.forward_cpu(x, Some(per_image));
        }
        self.forward(x)?.broadcast_add(&per_image.reshape((b, co, 1, 1))?)
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 && self.weight.dtype() == DType::F32 {
            return self.forward_cpu(x, None);
        }
        // Accelerators and other dtypes: the backend's own convolution.
        let y = x.conv2d(&self.weight, self.cfg.padding, self.cfg.stride, 1, 1)?;
        match &self.bias {
            Some(b) => y.broadcast_add(&b.reshape((1, (), 1, 1))?),
            None => Ok(y),
        }
    }
}

/// A convolution from `vb` (`weight`, `bias`).
pub fn conv2d(c_in: usize, c_out: usize, k: usize, cfg: ConvConfig, vb: VarBuilder) -> Result<Conv2d> {
    let init = candle_nn::init::DEFAULT_KAIMING_NORMAL;
    let weight = vb.get_with_hints((c_out, c_in, k, k), "weight", init)?;
    let bound = 1.0 / ((c_in * k * k) as f64).sqrt();
    let bias = vb.get_with_hints(c_out, "bias", candle_nn::Init::Uniform { lo: -bound, up: bound })?;
    Conv2d::from_weights(weight, Some(bias), cfg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::max_diff;
    use candle_core::{Device, Var};

    #[test]
    fn forward_and_gradients_match_candle_s_convolution() {
        let dev = Device::Cpu;
        for (k, stride, pad) in [(3, 1, 1), (3, 2, 1), (1, 1, 0), (3, 2, 0), (5, 1, 2)] {
            let x = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (2, 3, 9, 8), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (4, 3, k, k), &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, 4, &dev).unwrap()).unwrap();
            let ours = Conv2d::from_weights(w.as_tensor().clone(), Some(b.as_tensor().clone()), ConvConfig { padding: pad, stride }).unwrap();
            let y = ours.forward(x.as_tensor()).unwrap();
            let reference =
                x.as_tensor().conv2d(w.as_tensor(), pad, stride, 1, 1).unwrap().broadcast_add(&b.as_tensor().reshape((1, 4, 1, 1)).unwrap()).unwrap();
            assert!(max_diff(&y, &reference) < 1e-4, "forward k{k} s{stride} p{pad}");
            // candle's own conv2d backward mis-sizes the input gradient for strided
            // convolutions of odd-sized inputs; strided gradients are checked against finite
            // differences below instead.
            if stride != 1 {
                continue;
            }
            // A loss that weights every output differently.
            let wts = crate::seeded::randn(0f32, 1.0, y.dims(), &dev).unwrap();
            let g1 = (y * &wts).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (reference * &wts).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &w, &b] {
                let (a, c) = (g1.get(v.as_tensor()).unwrap(), g2.get(v.as_tensor()).unwrap());
                assert!(max_diff(a, c) < 1e-3, "gradient k{k} s{stride} p{pad}: {}", max_diff(a, c));
            }
        }
    }

    #[test]
    fn inference_kernel_matches_candle_s_convolution() {
        let dev = Device::Cpu;
        // Plain tensors. The last four take the direct kernel: 64 channels and no bias, and
        // at stride 2 rows a whole number of vectors wide (32 outputs), odd sizes, and no
        // padding.
        for (b, c, h, w, co, k, stride, pad, bias) in [
            (2, 3, 9, 8, 4, 3, 1, 1, true),
            (1, 3, 9, 8, 4, 3, 2, 1, true),
            (2, 5, 7, 6, 3, 1, 1, 0, true),
            (1, 3, 9, 8, 4, 3, 2, 0, true),
            (1, 2, 6, 7, 3, 5, 1, 2, true),
            (1, 64, 64, 64, 8, 3, 1, 1, false),
            (1, 16, 64, 64, 8, 3, 2, 1, true),
            (3, 12, 45, 39, 5, 3, 2, 1, true),
            (2, 8, 50, 47, 4, 3, 2, 0, true),
        ] {
            let g = Geometry { c, h, w, k, stride, pad };
            assert_eq!(g.shifted(b, co).is_some(), c >= 8, "b{b} c{c} {h}×{w} s{stride}: direct kernel or not");
            let x = crate::seeded::randn(0f32, 1.0, (b, c, h, w), &dev).unwrap();
            // Weights scaled by 1/√(C·k²), as a trained layer's are: outputs stay near 1, so
            // 1e-4 bounds the relative error too (with unit weights the 576-term sums of the
            // last case reach ±100, where f32 rounding alone is about 1e-4).
            let wt = (crate::seeded::randn(0f32, 1.0, (co, c, k, k), &dev).unwrap() / ((c * k * k) as f64).sqrt()).unwrap();
            let bs = bias.then(|| crate::seeded::randn(0f32, 1.0, co, &dev).unwrap());
            let ours = Conv2d::from_weights(wt.clone(), bs.clone(), ConvConfig { padding: pad, stride }).unwrap().forward(&x).unwrap();
            let mut reference = x.conv2d(&wt, pad, stride, 1, 1).unwrap();
            if let Some(bs) = &bs {
                reference = reference.broadcast_add(&bs.reshape((1, co, 1, 1)).unwrap()).unwrap();
            }
            assert_eq!(ours.dims(), reference.dims());
            let d = max_diff(&ours, &reference);
            assert!(d < 1e-4, "b{b} c{c} {h}×{w} k{k} s{stride} p{pad}: {d}");
        }
    }

    #[test]
    fn wide_3x3_layers_take_winograd_and_match_candle_s_convolution() {
        let dev = Device::Cpu;
        // 128 → 128 channels over 32 × 31 pixels: 16 × 16 = 256 tiles, an odd width. Weights
        // scaled by 1/√(9·C) keep outputs near 1, where 1e-4 is a relative bound too.
        let (c, h, w) = (128, 32, 31);
        let x = crate::seeded::randn(0f32, 1.0, (1, c, h, w), &dev).unwrap();
        let wt = crate::seeded::randn(0f32, 1.0 / (9.0 * c as f32).sqrt(), (c, c, 3, 3), &dev).unwrap();
        let bs = crate::seeded::randn(0f32, 1.0, c, &dev).unwrap();
        let conv = Conv2d::from_weights(wt.clone(), Some(bs.clone()), ConvConfig { padding: 1, stride: 1 }).unwrap();
        assert!(conv.geometry(&x).unwrap().winograd(1, c), "this layer should take the Winograd path");
        let ours = conv.forward(&x).unwrap();
        let reference = x.conv2d(&wt, 1, 1, 1, 1).unwrap().broadcast_add(&bs.reshape((1, c, 1, 1)).unwrap()).unwrap();
        let d = max_diff(&ours, &reference);
        assert!(d < 1e-4, "{d}");
    }

    /// Forward and all three gradients of one layer through `Conv2d`, against candle's own
    /// convolution (relative to the largest reference gradient).
    fn check_against_candle(x: (usize, usize, usize, usize), co: usize, pad: usize) {
        let dev = Device::Cpu;
        let (b, c, h, w) = x;
        let x = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (b, c, h, w), &dev).unwrap()).unwrap();
        let w = Var::from_tensor(&(crate::seeded::randn(0f32, 1.0, (co, c, 3, 3), &dev).unwrap() * 0.1).unwrap()).unwrap();
        let bias = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, co, &dev).unwrap()).unwrap();
        let ours = Conv2d::from_weights(w.as_tensor().clone(), Some(bias.as_tensor().clone()), ConvConfig { padding: pad, stride: 1 }).unwrap();
        let y = ours.forward(x.as_tensor()).unwrap();
        let reference = x.as_tensor().conv2d(w.as_tensor(), pad, 1, 1, 1).unwrap().broadcast_add(&bias.as_tensor().reshape((1, co, 1, 1)).unwrap()).unwrap();
        assert!(max_diff(&y, &reference) < 1e-4);
        let wts = crate::seeded::randn(0f32, 1.0, y.dims(), &dev).unwrap();
        let g1 = (y * &wts).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (reference * &wts).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in [("x", &x), ("w", &w), ("b", &bias)] {
            let (a, c) = (g1.get(v.as_tensor()).unwrap(), g2.get(v.as_tensor()).unwrap());
            let scale = c.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap().max(1.0);
            assert!(max_diff(a, c) / scale < 1e-4, "∂{name}: {} (scale {scale})", max_diff(a, c));
        }
    }

    #[test]
    fn one_image_per_task_gives_the_banded_loop_s_outputs_and_gradients() {
        // Two images take one image per task in a pool of one or two threads and the band
        // loop in a pool of four; both must be the convolution and its gradients.
        let dev = Device::Cpu;
        for (c, h, co, k, stride, pad) in [(8, 8, 24, 3, 1, 1), (12, 16, 8, 1, 1, 0), (6, 9, 5, 3, 2, 1)] {
            let g = Geometry { c, h, w: h, k, stride, pad };
            assert!(g.shifted(2, co).is_none() && g.band_rows() == g.out_h(), "c{c} h{h} k{k} s{stride} should run on im2col in one band");
            let x = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (2, c, h, h), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (co, c, k, k), &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, co, &dev).unwrap()).unwrap();
            let conv = Conv2d::from_weights(w.as_tensor().clone(), Some(b.as_tensor().clone()), ConvConfig { padding: pad, stride }).unwrap();
            let oh = g.out_h();
            let wts = crate::seeded::randn(0f32, 1.0, (2, co, oh, oh), &dev).unwrap();
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                pool.install(|| {
                    assert_eq!(g.one_image_per_task(2), threads <= 2);
                    let y = conv.forward(x.as_tensor()).unwrap();
                    let grads = (&y * &wts).unwrap().sum_all().unwrap().backward().unwrap();
                    let [gx, gw, gb] = [&x, &w, &b].map(|v| grads.get(v.as_tensor()).unwrap().clone());
                    (y, gx, gw, gb)
                })
            };
            let (per_image, banded) = (run(1), run(4));
            assert_eq!(max_diff(&per_image.0, &run(2).0), 0.0, "the same outputs in pools of one and two");
            assert!(max_diff(&per_image.0, &banded.0) < 1e-5, "forward c{c} k{k} s{stride}");
            for (name, a, e) in [("x", &per_image.1, &banded.1), ("w", &per_image.2, &banded.2), ("b", &per_image.3, &banded.3)] {
                assert!(max_diff(a, e) < 1e-3, "∂{name} c{c} k{k} s{stride}: {}", max_diff(a, e));
            }
            let reference =
                x.as_tensor().conv2d(w.as_tensor(), pad, stride, 1, 1).unwrap().broadcast_add(&b.as_tensor().reshape((1, co, 1, 1)).unwrap()).unwrap();
            assert!(max_diff(&per_image.0, &reference) < 1e-4, "candle's forward c{c} k{k} s{stride}");
        }
    }

    #[test]
    fn weight_gradients_of_more_output_channels_than_one_transpose_task_match_candle_s() {
        // im2col's ∂W is transposed DW_TRANSPOSE_SPAN output channels per task: 40 take three.
        let g = Geometry { c: 8, h: 6, w: 6, k: 3, stride: 1, pad: 1 };
        assert!(g.shifted(2, 40).is_none() && 40 > 2 * DW_TRANSPOSE_SPAN);
        check_against_candle((2, 8, 6, 6), 40, 1);
    }

    #[test]
    fn gradients_over_several_bands_match_candle_s() {
        // One 29² image (961 padded positions, too few for the shifted kernel) of 512 channels
        // × 9 taps × 29 columns per output row: 15 rows per band of 2²¹ column values, so 29
        // rows take two bands.
        let g = Geometry { c: 512, h: 29, w: 29, k: 3, stride: 1, pad: 1 };
        assert!(g.shifted(1, 4).is_none() && g.bands().count() == 2);
        check_against_candle((1, 512, 29, 29), 4, 1);
        // And a layer of 1280 channels over enough pixels stays off it too (too many weights).
        assert!(Geometry { c: 1280, h: 32, w: 32, k: 3, stride: 1, pad: 1 }.shifted(1, 1280).is_none());
    }

    #[test]
    fn stride_1_layers_take_the_direct_kernel_and_match_candle_s() {
        // Two 32 × 33 images of 16 channels, "same" and "valid" (2 · 32 · 33 positions).
        for pad in [1, 0] {
            let g = Geometry { c: 16, h: 32, w: 33, k: 3, stride: 1, pad };
            assert!(g.shifted(2, 5).is_some(), "pad {pad}: this layer should take the shifted kernel");
            check_against_candle((2, 16, 32, 33), 5, pad);
        }
    }

    #[test]
    fn a_per_image_bias_matches_adding_it_after_the_convolution() {
        let dev = Device::Cpu;
        // im2col, the direct kernel, and Winograd's forward (128 channels over 256 tiles).
        for (b, c, h, co) in [(2, 3, 9, 4), (2, 16, 32, 8), (1, 128, 32, 128)] {
            let x = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (b, c, h, h), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&(crate::seeded::randn(0f32, 1.0, (co, c, 3, 3), &dev).unwrap() / ((9 * c) as f64).sqrt()).unwrap()).unwrap();
            let bias = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, co, &dev).unwrap()).unwrap();
            let t = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (b, co), &dev).unwrap()).unwrap();
            let conv = Conv2d::from_weights(w.as_tensor().clone(), Some(bias.as_tensor().clone()), ConvConfig { padding: 1, stride: 1 }).unwrap();
            let fused = conv.forward_plus(x.as_tensor(), t.as_tensor()).unwrap();
            let composed = conv.forward(x.as_tensor()).unwrap().broadcast_add(&t.as_tensor().reshape((b, co, 1, 1)).unwrap()).unwrap();
            assert!(max_diff(&fused, &composed) < 1e-5, "b{b} c{c}: {}", max_diff(&fused, &composed));
            let wts = crate::seeded::randn(0f32, 1.0, fused.dims(), &dev).unwrap();
            let g1 = (fused * &wts).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (composed * &wts).unwrap().sum_all().unwrap().backward().unwrap();
            for (name, v) in [("x", &x), ("w", &w), ("b", &bias), ("per-image", &t)] {
                let (a, e) = (g1.get(v.as_tensor()).unwrap(), g2.get(v.as_tensor()).unwrap());
                assert!(max_diff(a, e) < 1e-4, "∂{name} of b{b} c{c}: {}", max_diff(a, e));
            }
        }
        let conv = Conv2d::from_weights(Tensor::zeros((4, 3, 3, 3), DType::F32, &dev).unwrap(), None, ConvConfig { padding: 1, stride: 1 }).unwrap();
        let x = Tensor::zeros((2, 3, 8, 8), DType::F32, &dev).unwrap();
        assert!(conv.forward_plus(&x, &Tensor::zeros((2, 5), DType::F32, &dev).unwrap()).is_err(), "a bias of the wrong shape is an error");
    }

    #[test]
    fn an_input_without_gradient_gets_none_and_the_same_weight_gradients() {
        let dev = Device::Cpu;
        // The direct kernel (10 channels over 34 × 34 padded positions) and im2col (a small image).
        for (b, c, h, co, direct) in [(1, 10, 32, 6, true), (2, 3, 9, 4, false)] {
            assert_eq!(Geometry { c, h, w: h, k: 3, stride: 1, pad: 1 }.shifted(b, co).is_some(), direct);
            let x = crate::seeded::randn(0f32, 1.0, (b, c, h, h), &dev).unwrap();
            let w = Var::from_tensor(&(crate::seeded::randn(0f32, 1.0, (co, c, 3, 3), &dev).unwrap() * 0.1).unwrap()).unwrap();
            let bias = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, co, &dev).unwrap()).unwrap();
            let conv = Conv2d::from_weights(w.as_tensor().clone(), Some(bias.as_tensor().clone()), ConvConfig { padding: 1, stride: 1 }).unwrap();
            let wts = crate::seeded::randn(0f32, 1.0, (b, co, h, h), &dev).unwrap();
            let loss = |x: &Tensor| (conv.forward(x).unwrap() * &wts).unwrap().sum_all().unwrap();
            let plain = loss(&x).backward().unwrap();
            let xv = Var::from_tensor(&x).unwrap();
            let tracked = loss(xv.as_tensor()).backward().unwrap();
            assert!(plain.get(&x).is_none(), "no gradient for an input that does not need one");
            assert!(tracked.get(xv.as_tensor()).is_some());
            for v in [&w, &bias] {
                let (a, c) = (plain.get(v.as_tensor()).unwrap(), tracked.get(v.as_tensor()).unwrap());
                assert_eq!(max_diff(a, c), 0.0, "the weight gradients do not depend on ∂x");
            }
        }
    }

    #[test]
    fn weight_gradients_hold_only_their_own_values() {
        // The gradient store keeps a weight's gradient until the optimizer step: a view into
        // the backward's packed [∂x | ∂W | ∂b] would keep ∂x alive with it.
        let dev = Device::Cpu;
        let x = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (2, 3, 9, 8), &dev).unwrap()).unwrap();
        let w = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, (4, 3, 3, 3), &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&crate::seeded::randn(0f32, 1.0, 4, &dev).unwrap()).unwrap();
        let conv = Conv2d::from_weights(w.as_tensor().clone(), Some(b.as_tensor().clone()), ConvConfig { padding: 1, stride: 1 }).unwrap();
        let grads = conv.forward(x.as_tensor()).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let reference = x
            .as_tensor()
            .conv2d(w.as_tensor(), 1, 1, 1, 1)
            .unwrap()
            .broadcast_add(&b.as_tensor().reshape((1, 4, 1, 1)).unwrap())
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for v in [&w, &b] {
            let g = grads.get(v.as_tensor()).unwrap();
            let (storage, _) = g.storage_and_layout();
            let held = match &*storage {
                candle_core::Storage::Cpu(CpuStorage::F32(data)) => data.len(),
                _ => unreachable!("a CPU f32 gradient"),
            };
            assert_eq!(held, v.elem_count(), "the gradient's storage holds its own values only");
            assert!(max_diff(g, reference.get(v.as_tensor()).unwrap()) < 1e-3);
        }
        assert!(grads.get(x.as_tensor()).is_some());
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let x0 = crate::seeded::randn(0f32, 1.0, (1, 2, 5, 5), &dev).unwrap();
        let w = crate::seeded::randn(0f32, 1.0, (3, 2, 3, 3), &dev).unwrap();
        let conv = Conv2d::from_weights(w, None, ConvConfig { padding: 1, stride: 2 }).unwrap();
        let xv = Var::from_tensor(&x0).unwrap();
        let f = |x: &Tensor| conv.forward(x).unwrap().sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() as f64;
        let grads = conv.forward(xv.as_tensor()).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let g = grads.get(xv.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let base = x0.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for i in [0usize, 7, 12, 24, 33, 49] {
            let h = 1e-2f32;
            let mut plus = base.clone();
            plus[i] += h;
            let mut minus = base.clone();
            minus[i] -= h;
            let tp = Tensor::from_vec(plus, (1, 2, 5, 5), &dev).unwrap();
            let tm = Tensor::from_vec(minus, (1, 2, 5, 5), &dev).unwrap();
            let fd = (f(&tp) - f(&tm)) / (2.0 * h as f64);
            assert!((fd - g[i] as f64).abs() < 1e-2 * (1.0 + fd.abs()), "element {i}: {fd} vs {}", g[i]);
        }
    }
}
