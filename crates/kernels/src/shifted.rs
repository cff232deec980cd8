//! Convolutions computed directly over one zero-padded copy of the input, with no column
//! matrix: stride 1 forward and backward, stride 2 forward.
//!
//! With the input padded to rows of Wp = W + 2p and the outputs laid on that same padded
//! grid, the tap (i, j) of every output position q reads the padded input at q + i·Wp + j: one
//! shifted window of the padded image, where im2col writes (and gemm then reads) a k²× larger
//! column matrix and col2im folds its gradient back. The padded grid has k − 1 extra columns
//! per row, whose outputs are dropped (and whose gradients are zero).
//!
//! The kernel holds a register tile of outputs — 8 output channels × 48 grid positions with
//! AVX-512, 6 (or 4) × 16 with AVX2 — and sums into it over every input channel and tap
//! before storing it once: each step broadcasts 8 weights and loads 3 shifted input vectors
//! for 24 fused multiply-adds (AVX2: 6 and 2 for 12).
//! k² matrix products (one per tap, each summing over only C) read and wrote every output k²
//! times instead; on the compact models' 32-channel layers at 64² that ran at 32 % of the
//! CPU's peak, the tile at about 60 % (80 % inside the kernel).
//!
//! The grid is cut into blocks of whole output rows (or, for images of few rows, of output
//! channels), one rayon task each, about four per thread: one parallel region per layer.
//! Where the rows are a whole number of vectors wide the tiles store straight into the
//! output; otherwise into the padded grid, whose image columns are then copied out.
//!
//! Stride 2 (forward only) splits the padded input into its four phases (even and odd rows ×
//! even and odd columns): tap (i, j) of output (y, x) reads phase (i mod 2, j mod 2) at
//! (y + i / 2, x + j / 2), again one shifted window, so the same kernel runs on the phases.
//!
//! The input gradient is itself such a convolution: ∂y, padded by k − 1 − p, correlated with
//! the kernels flipped in space and transposed in channels. The weight gradient of each block
//! is Σ_q ∂y[o, q] · x[c, q + offset(tap)]: for 3×3 kernels and at least a vector of output
//! channels, with ∂y copied channels-last so that the output channels lie along the vector
//! lanes and x is broadcast, as in a matrix product over the positions; otherwise with the
//! positions along the lanes, for 3 output channels × 9 taps at a time.
//!
//! Hand-written because candle has no such kernel (its CPU conv2d is im2col + matmul) and gemm
//! has no convolution; the vectors come from `pulp`, so one binary runs AVX-512, AVX2 or NEON
//! tiles by what the CPU has.

use rayon::prelude::*;

use crate::bias_gradient;
use crate::simd::{lanes, lanes_of};

mod weight_grad;

/// One convolution of `images` images [C, H, W] with a k×k kernel, padding p ≤ k − 1 and
/// stride 1 or 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Shifted {
    pub images: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub k: usize,
    pub pad: usize,
    /// 1, or 2 (forward only): the padded input is then split into its four phases (even
    /// and odd rows × even and odd columns), each a quarter-size image on which a stride-2
    /// tap is again a shift.
    pub stride: usize,
}

/// Output rows `rows` of image `image`: one task's share of the grid.
#[derive(Debug, Clone)]
struct Block {
    image: usize,
    rows: std::ops::Range<usize>,
    /// The output channels it computes.
    channels: std::ops::Range<usize>,
    /// The channel groups those are (the register tiles' groups, [`ChannelTiles`]).
    groups: std::ops::Range<usize>,
}

impl Shifted {
    /// Rows and columns of each phase of the padded input: the padded image itself at
    /// stride 1, ⌈(H + 2p) / 2⌉ × ⌈(W + 2p) / 2⌉ at stride 2.
    fn phase_size(&self) -> (usize, usize) {
        ((self.h + 2 * self.pad).div_ceil(self.stride), (self.w + 2 * self.pad).div_ceil(self.stride))
    }
    /// Grid positions per output row: a phase's width.
    fn wp(&self) -> usize {
        self.phase_size().1
    }
    fn out_h(&self) -> usize {
        (self.h + 2 * self.pad - self.k) / self.stride + 1
    }
    fn out_w(&self) -> usize {
        (self.w + 2 * self.pad - self.k) / self.stride + 1
    }
    /// Floats per padded image: its phases (one, or four) and k of slack, so that the last
    /// tap's window of the last output row stays inside the image.
    fn plane(&self) -> usize {
        let (ph, pw) = self.phase_size();
        self.stride * self.stride * ph * pw + self.k
    }
    /// Where tap (i, j) reads, from an output's grid position: its phase (i mod s, j mod s),
    /// shifted by (i / s, j / s) within it.
    fn offset(&self, tap: usize) -> usize {
        let (ph, pw) = self.phase_size();
        let (i, j, s) = (tap / self.k, tap % self.k, self.stride);
        ((i % s) * s + j % s) * ph * pw + (i / s) * pw + j / s
    }

    /// About [`BLOCKS_PER_THREAD`] blocks per thread (so that an uneven one, or a thread the
    /// machine holds back for a moment, does not leave the others idle), each of whole output
    /// rows of one image and, where the images have too few rows for that, of a share of the
    /// output channels in whole groups (group g: channels `bounds[g]` to
    /// `bounds[g + 1]`). A block keeps at least [`MIN_BLOCK_POSITIONS`] grid positions where
    /// the image has them: short blocks waste their rounded-up last tile and reread every
    /// weight for each few pixels.
    fn blocks(&self, bounds: &[usize]) -> Vec<Block> {
        let (oh, target) = (self.out_h().max(1), BLOCKS_PER_THREAD * rayon::current_num_threads());
        let per_image = target.div_ceil(self.images).clamp(1, oh);
        let rows = oh.div_ceil(per_image).max(MIN_BLOCK_POSITIONS / self.wp()).clamp(1, oh);
        let row_blocks = self.images * oh.div_ceil(rows);
        let groups = bounds.len().saturating_sub(1);
        let parts = target.div_ceil(row_blocks).min(groups.max(1));
        let per_part = groups.div_ceil(parts).max(1);
        let mut blocks = Vec::new();
        for image in 0..self.images {
            for r in (0..self.out_h()).step_by(rows) {
                for g in (0..groups).step_by(per_part) {
                    let g_end = (g + per_part).min(groups);
                    blocks.push(Block { image, rows: r..(r + rows).min(self.out_h()), channels: bounds[g]..bounds[g_end], groups: g..g_end });
                }
            }
        }
        blocks
    }

    /// `x` [B, C, H, W] → padded [B, C, plane] (at stride 2, each plane its four phases).
    fn pad_input(&self, x: &[f32]) -> Vec<f32> {
        if self.stride == 1 {
            return self.pad_input_stride1(x);
        }
        let (plane, wp, hw) = (self.plane(), self.wp(), self.h * self.w);
        let phase = {
            let (ph, pw) = self.phase_size();
            ph * pw
        };
        // One pixel tile of slack after the last image: the last tile's dropped outputs read it.
        let mut xp = crate::zeros(self.images * self.c * plane + TILE_PIXELS);
        xp.par_chunks_mut(plane).zip(x.par_chunks(hw)).for_each(|(img, src)| {
            for (y, line) in src.chunks_exact(self.w).enumerate() {
                let yp = y + self.pad;
                // Input column x lands in the phase of the parity of x + p, at (x + p) / 2:
                // every other input column, contiguous in its phase.
                for first in 0..2.min(self.w) {
                    let xq = first + self.pad;
                    let at = ((yp % 2) * 2 + xq % 2) * phase + (yp / 2) * wp + xq / 2;
                    let n = (self.w - first).div_ceil(2);
                    for (d, &v) in img[at..at + n].iter_mut().zip(line[first..].iter().step_by(2)) {
                        *d = v;
                    }
                }
            }
        });
        xp
    }

    /// [`Shifted::pad_input`] at stride 1 in one pass: each value of the padded copy written
    /// once, a zero or an input value, where zeroing it all and then copying the image in
    /// went over it twice (the zeroing was 2 % of a training step's samples).
    #[allow(unsafe_code)]
    fn pad_input_stride1(&self, x: &[f32]) -> Vec<f32> {
        use std::mem::MaybeUninit;
        const ZERO: MaybeUninit<f32> = MaybeUninit::new(0.0);
        let (plane, wp, hw, p, w) = (self.plane(), self.wp(), self.h * self.w, self.pad, self.w);
        let images = self.images * self.c * plane;
        let n = images + TILE_PIXELS;
        let mut xp: Vec<f32> = Vec::with_capacity(n);
        // `set_len(n)` below relies on it (with_capacity may give more, never less).
        assert!(xp.capacity() >= n);
        let (planes, slack) = xp.spare_capacity_mut()[..n].split_at_mut(images);
        // One pixel tile of slack after the last image: the last tile's dropped outputs read it.
        slack.fill(ZERO);
        planes.par_chunks_mut(plane).zip(x.par_chunks(hw)).for_each(|(img, src)| {
            // p padding rows, then each image row between p zeros either side, then p more
            // rows and the plane's k values of slack.
            let (top, rest) = img.split_at_mut(p * wp);
            top.fill(ZERO);
            let (rows, bottom) = rest.split_at_mut(self.h * wp);
            for (row, line) in rows.chunks_exact_mut(wp).zip(src.chunks_exact(w)) {
                row[..p].fill(ZERO);
                // (`write_copy_of_slice` is newer than the workspace's Rust 1.89.)
                for (d, &v) in row[p..p + w].iter_mut().zip(line) {
                    d.write(v);
                }
                row[p + w..].fill(ZERO);
            }
            bottom.fill(ZERO);
        });
        // SAFETY: the first n values were all written above: the slack, and each plane's
        // top rows, image rows (wp values each: p + w + p) and the rest after them.
        unsafe { xp.set_len(n) };
        xp
    }

    /// W [co, C, k, k] → for each group of output channels (`tiles`), the `width` weights of
    /// every (input channel, tap) side by side, in the order the kernel reads them (zeros for
    /// a group's lanes past its channels).
    fn pack_weights(&self, w: &[f32], tiles: &ChannelTiles) -> Vec<f32> {
        let kk = self.k * self.k;
        let mut packed = vec![0f32; tiles.packed_len(self.c * kk)];
        for g in 0..tiles.len() {
            let (at, width) = (tiles.packed_at(g, self.c * kk), tiles.widths[g]);
            for (lane, filter) in w[tiles.bounds[g] * self.c * kk..tiles.bounds[g + 1] * self.c * kk].chunks_exact(self.c * kk).enumerate() {
                for (i, &v) in filter.iter().enumerate() {
                    packed[at + i * width + lane] = v;
                }
            }
        }
        packed
    }

    /// `y = W ⊛ x + b` for x [B, C, H, W], W [co, C, k, k], b [co] or [B, co]: [B, co, out_h,
    /// out_w].
    pub fn forward(&self, x: &[f32], w: &[f32], bias: &[f32], co: usize) -> Vec<f32> {
        self.forward_with_room(x, w, bias, co, 0)
    }

    /// [`Shifted::forward`] into a vector with capacity for `room` more values (the backward
    /// appends ∂W and ∂b to ∂x without copying it).
    fn forward_with_room(&self, x: &[f32], w: &[f32], bias: &[f32], co: usize, room: usize) -> Vec<f32> {
        let (plane, wp, c) = (self.plane(), self.wp(), self.c);
        let (oh, ow) = (self.out_h(), self.out_w());
        let xp = self.pad_input(x);
        let tiles = ChannelTiles::new(co);
        let packed = self.pack_weights(w, &tiles);
        let offsets: Vec<usize> = (0..self.k * self.k).map(|t| self.offset(t)).collect();
        let blocks = self.blocks(&tiles.bounds);
        let mut out = Vec::with_capacity(self.images * co * oh * ow + room);
        crate::extend_zeros(&mut out, self.images * co * oh * ow);
        let lanes = lanes();
        if ow % lanes == 0 {
            // Rows a whole number of vectors wide: every vector of outputs lies in one image
            // row, so the tiles store straight into the output, each block into its rows of
            // its channels (disjoint slices).
            let mut dst: Vec<Vec<&mut [f32]>> = blocks.iter().map(|b| Vec::with_capacity(b.channels.len())).collect();
            for (i, mut rest) in out.chunks_mut(oh * ow).enumerate() {
                let (image, o) = (i / co, i % co);
                for (b, d) in blocks.iter().zip(dst.iter_mut()).filter(|(b, _)| b.image == image && b.channels.contains(&o)) {
                    // The plane's blocks come in order of rows and cover them all.
                    let (head, tail) = std::mem::take(&mut rest).split_at_mut(b.rows.len() * ow);
                    d.push(head);
                    rest = tail;
                }
            }
            blocks.par_iter().zip(dst).for_each(|(b, out)| {
                let image = &xp[b.image * c * plane..];
                let vectors = b.rows.len() * ow / lanes;
                crate::simd::arch().dispatch(DirectConv {
                    x: image,
                    w: &packed,
                    bias: &bias[(b.image * co) % bias.len()..],
                    offsets: &offsets,
                    c,
                    tiles: &tiles,
                    groups: b.groups.clone(),
                    plane,
                    wp,
                    row0: b.rows.start,
                    width: ow,
                    vectors,
                    out,
                });
            });
            return out;
        }
        // Otherwise each block's outputs on the padded grid, [co, len] with len rounded up to
        // whole pixel tiles (the tail's outputs read the slack after the image), and then
        // only the image columns copied out.
        let results: Vec<(usize, Vec<f32>)> = blocks
            .par_iter()
            .map(|b| {
                let len = (b.rows.len() * wp).next_multiple_of(TILE_PIXELS);
                let mut yb = vec![0f32; b.channels.len() * len];
                let image = &xp[b.image * c * plane..];
                let out = yb.chunks_mut(len).collect();
                crate::simd::arch().dispatch(DirectConv {
                    x: image,
                    w: &packed,
                    bias: &bias[(b.image * co) % bias.len()..],
                    offsets: &offsets,
                    c,
                    tiles: &tiles,
                    groups: b.groups.clone(),
                    plane,
                    wp,
                    row0: b.rows.start,
                    width: wp,
                    vectors: len / lanes,
                    out,
                });
                (len, yb)
            })
            .collect();
        out.par_chunks_mut(oh * ow).enumerate().for_each(|(i, dst)| {
            let (image, o) = (i / co, i % co);
            for (b, (len, yb)) in blocks.iter().zip(&results).filter(|(b, _)| b.image == image && b.channels.contains(&o)) {
                let at = (o - b.channels.start) * len;
                for (r, oy) in b.rows.clone().enumerate() {
                    dst[oy * ow..(oy + 1) * ow].copy_from_slice(&yb[at + r * wp..][..ow]);
                }
            }
        });
        out
    }

    /// Gradients of [`Shifted::forward`] for the output gradient `dy`, as [∂x | ∂W | ∂b].
    /// Without `input_gradient`, [∂W | ∂b] only.
    pub fn backward(&self, dy: &[f32], x: &[f32], w: &[f32], (co, biases): (usize, usize), input_gradient: bool) -> Vec<f32> {
        let (c, k) = (self.c, self.k);
        let (oh, ow, kk) = (self.out_h(), self.out_w(), k * k);
        debug_assert_eq!(self.stride, 1, "the direct kernel differentiates stride-1 convolutions only");
        let room = co * c * kk + biases;
        let dx = if input_gradient {
            // ∂y correlated with W flipped in space and transposed in channels, [C, co, k, k].
            let mut flipped = vec![0f32; w.len()];
            for o in 0..co {
                for ch in 0..c {
                    for tap in 0..kk {
                        flipped[(ch * co + o) * kk + (kk - 1 - tap)] = w[(o * c + ch) * kk + tap];
                    }
                }
            }
            let adjoint = Shifted { images: self.images, c: co, h: oh, w: ow, k, pad: k - 1 - self.pad, stride: 1 };
            adjoint.forward_with_room(dy, &flipped, &vec![0f32; c], c, room)
        } else {
            Vec::with_capacity(room)
        };
        // ∂W = Σ over tasks of each task's Σ_q ∂y[o, q] · x_padded[c, q + offset(tap)].
        let xp = self.pad_input(x);
        let lanes = lanes();
        let partials: Vec<Vec<f32>> = if k == 3 && co >= lanes {
            // 3×3 kernels with at least a vector of output channels: ∂y channels-last, the
            // output channels along the vector lanes (see [`weight_grad::OuterWeightGrad`]).
            self.channels_last_weight_gradient_partials(dy, &xp, co, lanes)
        } else {
            self.weight_gradient_partials(dy, &xp, co)
        };
        let mut packed = dx;
        let dx_len = packed.len();
        packed.resize(dx_len + room, 0.0);
        let (dw, db) = packed[dx_len..].split_at_mut(co * c * kk);
        // The tasks' partial sums, added in task order, in spans on the pool's threads.
        dw.par_chunks_mut(4096).enumerate().for_each(|(i, span)| {
            for d in &partials {
                for (a, &v) in span.iter_mut().zip(&d[i * 4096..]) {
                    *a += v;
                }
            }
        });
        bias_gradient(dy, oh * ow, db);
        packed
    }
}

/// Tasks per pool thread of a layer's direct kernel and of its weight gradient. With two, a
/// thread that finished its share waited for the other's last block: 8.6 % of a training
/// step's samples were idle threads, mostly while the other ran these kernels. Four against
/// two (the benchmark's training step, alternated, best of 8 steps): faster in 6 of 6 pairs,
/// by 2 % on a quiet machine and 3–10 % with another process taking a third of one core;
/// eight was slower than four.
const BLOCKS_PER_THREAD: usize = 4;

/// Grid positions a block keeps where its image has them (8 tiles of 48).
const MIN_BLOCK_POSITIONS: usize = 384;

/// Every block's length on the padded grid is rounded up to a multiple of this, which is a
/// multiple of every register tile's width ([`DirectConv`]); the padded input has as much
/// slack after its last image, where the rounded-up tail's outputs (dropped) read.
const TILE_PIXELS: usize = 48;

/// The output channels' register-tile groups: group g computes channels `bounds[g]` to
/// `bounds[g + 1]` in a tile `widths[g]` channels wide. With AVX-512, tiles of 8 (8 × 3
/// vector accumulators, 24 of the 32 registers); with AVX2, of 6 (6 × 2 accumulators, 2
/// input vectors and a broadcast weight: 15 of 16) and, for what six do not divide, of 4
/// (two for a remainder of 2, one for 4), so that a layer computes its channels rounded up
/// to even only; with narrower vectors or at most 4 channels (the output heads), of 4.
///
/// With AVX2, 4 × 3 (12 accumulators, 3 inputs, 1 weight: all 16 registers) left LLVM one
/// short: it spilled an accumulator to the stack and rotated the others through ~20 register
/// moves per tap. The compact models' six kinds of 3×3 layer (batch 4), each variant
/// alternated in one process, best of 40: forward 40.2 → 29.6 ms (4 × 2) → 28.0 ms (6 × 2),
/// backward 85.2 → 75.6 → 72.9 ms (`examples/conv_time.rs` times them). Sixes alone had
/// a 32-channel layer compute 36 (the last tile two thirds zeros), 12 % of its multiply-adds.
#[derive(Debug, Clone)]
struct ChannelTiles {
    bounds: Vec<usize>,
    widths: Vec<usize>,
    /// The widths before each group, summed (group g's packed weights start at
    /// `lanes_before[g]` times the weights of one output channel).
    lanes_before: Vec<usize>,
}

impl ChannelTiles {
    fn new(co: usize) -> Self {
        Self::with_lanes(co, lanes())
    }

    fn with_lanes(co: usize, lanes: usize) -> Self {
        let widths: Vec<usize> = match (lanes, co > 4) {
            (16.., true) => vec![8; co.div_ceil(8)],
            (8, true) => {
                // co rounded up to even, as sixes and then as few fours as that takes.
                let even = co.next_multiple_of(2);
                let fours = [0, 2, 1][(even % 6) / 2];
                let mut w = vec![6; (even - 4 * fours) / 6];
                w.extend(std::iter::repeat_n(4, fours));
                w
            }
            _ => vec![4; co.div_ceil(4)],
        };
        let mut lanes_before = vec![0];
        for &w in &widths {
            lanes_before.push(lanes_before[lanes_before.len() - 1] + w);
        }
        let bounds = lanes_before.iter().map(|&l| l.min(co)).collect();
        Self { bounds, widths, lanes_before }
    }

    fn len(&self) -> usize {
        self.widths.len()
    }

    /// Where group g's packed weights start, for `per_channel` weights per output channel.
    fn packed_at(&self, g: usize, per_channel: usize) -> usize {
        self.lanes_before[g] * per_channel
    }

    fn packed_len(&self, per_channel: usize) -> usize {
        self.packed_at(self.len(), per_channel)
    }
}

/// One block of a direct convolution: one padded image [C, plane], the packed weights
/// ([`Shifted::pack_weights`], in the groups of `tiles`), the tap offsets on the padded grid,
/// and where the block's outputs go. Vector i of a channel's outputs starts at output
/// position p = i·lanes, which is row row0 + p / width, column p % width (every vector lies
/// in one row: width is a multiple of the lanes, or the padded rows run on into each other).
struct DirectConv<'a> {
    x: &'a [f32],
    w: &'a [f32],
    bias: &'a [f32],
    offsets: &'a [usize],
    c: usize,
    tiles: &'a ChannelTiles,
    /// The channel groups computed; `out` holds their channels from the first on.
    groups: std::ops::Range<usize>,
    plane: usize,
    wp: usize,
    /// The block's first output row.
    row0: usize,
    /// Outputs per row as `out` lays them: the image's columns, or the whole padded row.
    width: usize,
    /// Vectors of outputs per channel.
    vectors: usize,
    /// Each channel's outputs, `vectors` vectors from the block's first.
    out: Vec<&'a mut [f32]>,
}

impl pulp::WithSimd for DirectConv<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        // Three vectors for the 8-channel tiles, two for the narrower ones ([`ChannelTiles`]).
        if self.tiles.widths.first() == Some(&8) { self.tiles::<S, 3>(simd) } else { self.tiles::<S, 2>(simd) }
    }
}

impl DirectConv<'_> {
    /// Every register tile of the block, over [`CHANNEL_CHUNK`] input channels at a time:
    /// pixel tiles outer within a chunk, so a tile's input window (the chunk's channels ×
    /// about k padded rows, 23 KB at 64²) stays in L1 while every channel group reads it.
    /// (Over all of a 96-channel layer's inputs at once it did not, and every group reread it
    /// from L2.) Vectors left over from whole V-vector tiles take one-vector tiles.
    #[inline(always)]
    fn tiles<S: pulp::Simd, const V: usize>(mut self, simd: S) {
        let full = self.vectors / V * V;
        for c0 in (0..self.c).step_by(CHANNEL_CHUNK) {
            let chunk = c0..(c0 + CHANNEL_CHUNK).min(self.c);
            for i in (0..full).step_by(V) {
                for group in self.groups.clone() {
                    self.group_tile::<S, V>(simd, group, i, chunk.clone());
                }
            }
            for i in full..self.vectors {
                for group in self.groups.clone() {
                    self.group_tile::<S, 1>(simd, group, i, chunk.clone());
                }
            }
        }
    }

    /// [`DirectConv::tile`] at the width of `group`'s tile.
    #[inline(always)]
    fn group_tile<S: pulp::Simd, const V: usize>(&mut self, simd: S, group: usize, i0: usize, chunk: std::ops::Range<usize>) {
        match self.tiles.widths[group] {
            8 => self.tile::<S, 8, V>(simd, group, i0, chunk),
            6 => self.tile::<S, 6, V>(simd, group, i0, chunk),
            _ => self.tile::<S, 4, V>(simd, group, i0, chunk),
        }
    }

    /// `R` output channels × `V` vectors of outputs from vector `i0`, summed over the input
    /// channels `chunk` and every tap, on top of the bias (first chunk) or of the sums so far.
    /// Each step loads V vectors of input and broadcasts R weights for V·R fused
    /// multiply-adds; the tile is stored once per chunk, where k² separate products (each
    /// summing over only C) read and write the outputs k² times.
    #[inline(always)]
    fn tile<S: pulp::Simd, const R: usize, const V: usize>(&mut self, simd: S, group: usize, i0: usize, chunk: std::ops::Range<usize>) {
        let lanes = lanes_of::<S>();
        let taps = self.offsets.len();
        let (first, rows) = (self.tiles.bounds[group], self.tiles.bounds[group + 1] - self.tiles.bounds[group]);
        let local = first - self.tiles.bounds[self.groups.start];
        let at = i0 * lanes;
        // Where each vector's tap (0, 0) reads the padded image.
        let base: [usize; V] = std::array::from_fn(|v| {
            let p = (i0 + v) * lanes;
            (self.row0 + p / self.width) * self.wp + p % self.width
        });
        let mut acc = [[simd.splat_f32s(0.0); V]; R];
        for (r, a) in acc.iter_mut().enumerate().take(rows) {
            if chunk.start == 0 {
                *a = [simd.splat_f32s(self.bias[first + r]); V];
            } else {
                let sums = &self.out[local + r][at..at + V * lanes];
                *a = std::array::from_fn(|v| pulp::bytemuck::pod_read_unaligned(pulp::bytemuck::cast_slice(&sums[v * lanes..(v + 1) * lanes])));
            }
        }
        let at_group = self.tiles.packed_at(group, self.c * taps);
        let wg = &self.w[at_group + chunk.start * taps * R..at_group + chunk.end * taps * R];
        // Every tap reads within `reach` of a vector's base. Slicing each vector's window once
        // per channel leaves one bounds check per tap (the same for all V loads), where
        // checking each load's own range took 15 of the step's 54 instructions and made
        // instruction issue, not the multiply-adds, the limit.
        let reach = self.offsets.iter().max().map_or(0, |&m| m + lanes);
        for (ch, wc) in chunk.zip(wg.chunks_exact(taps * R)) {
            let xc = &self.x[ch * self.plane..];
            let windows: [&[f32]; V] = std::array::from_fn(|v| &xc[base[v]..base[v] + reach]);
            for (&off, wt) in self.offsets.iter().zip(wc.chunks_exact(R)) {
                let xv: [S::f32s; V] = std::array::from_fn(|v| pulp::bytemuck::pod_read_unaligned(pulp::bytemuck::cast_slice(&windows[v][off..off + lanes])));
                for (a, &wr) in acc.iter_mut().zip(wt) {
                    let wv = simd.splat_f32s(wr);
                    for (av, &x) in a.iter_mut().zip(&xv) {
                        *av = simd.mul_add_f32s(wv, x, *av);
                    }
                }
            }
        }
        for (r, a) in acc.iter().enumerate().take(rows) {
            self.out[local + r][at..at + V * lanes].copy_from_slice(pulp::bytemuck::cast_slice(a));
        }
    }
}

/// Input channels per pass of the direct kernel (see [`DirectConv::tiles`]).
const CHANNEL_CHUNK: usize = 32;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::direct_convolution;

    fn signal(n: usize, seed: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32 * 0.7548 + seed).sin() * 43758.547).fract() - 0.5).collect()
    }

    #[test]
    fn channel_tiles_cover_the_channels_in_order_with_tiles_the_kernel_has() {
        for co in 0..=200 {
            for lanes in [4, 8, 16] {
                let t = ChannelTiles::with_lanes(co, lanes);
                assert_eq!(t.bounds.len(), t.widths.len() + 1);
                assert_eq!((t.bounds[0], t.bounds[t.len()]), (0, co), "{co} at {lanes} lanes");
                for g in 0..t.len() {
                    let count = t.bounds[g + 1] - t.bounds[g];
                    // Every group has channels, and its tile holds them.
                    assert!(count >= 1 && count <= t.widths[g], "{co} at {lanes}: {t:?}");
                    assert_eq!(t.packed_at(g + 1, 5) - t.packed_at(g, 5), 5 * t.widths[g]);
                }
                let computed: usize = t.widths.iter().sum();
                match (lanes, co > 4) {
                    (16, true) => assert!(t.widths.iter().all(|&w| w == 8) && computed < co + 8),
                    // Sixes, then at most two fours: the channels rounded up to even.
                    (8, true) => {
                        assert_eq!(computed, co.next_multiple_of(2), "{co}: {t:?}");
                        assert!(t.widths.iter().filter(|&&w| w == 4).count() <= 2);
                        assert!(t.widths.windows(2).all(|p| p[0] >= p[1]) && t.widths.iter().all(|&w| w == 6 || w == 4));
                    }
                    _ => assert!(t.widths.iter().all(|&w| w == 4) && computed < co + 4),
                }
            }
        }
    }

    #[test]
    fn the_padded_copy_is_the_image_framed_by_zeros() {
        // Stride 1 and 2, pads 0–2, odd and even sizes, several images and channels: every
        // value of the copy is the input value the layout puts there or zero.
        for (images, c, h, w, k, pad, stride) in
            [(2, 3, 5, 7, 3, 1, 1), (1, 2, 4, 4, 3, 0, 1), (3, 1, 6, 5, 5, 2, 1), (1, 1, 1, 1, 3, 2, 1), (2, 2, 7, 6, 3, 1, 2), (1, 3, 8, 8, 3, 1, 2)]
        {
            let s = Shifted { images, c, h, w, k, pad, stride };
            let x: Vec<f32> = (0..images * c * h * w).map(|i| i as f32 + 1.0).collect();
            let (ph, pw) = s.phase_size();
            let mut want = vec![0f32; images * c * s.plane() + TILE_PIXELS];
            for plane in 0..images * c {
                for y in 0..h {
                    for xx in 0..w {
                        let (yp, xq) = (y + pad, xx + pad);
                        let at = ((yp % stride) * stride + xq % stride) * ph * pw + (yp / stride) * pw + xq / stride;
                        want[plane * s.plane() + at] = x[(plane * h + y) * w + xx];
                    }
                }
            }
            assert_eq!(s.pad_input(&x), want, "{images}×{c}×{h}×{w} k{k} p{pad} s{stride}");
        }
    }

    #[test]
    fn forward_and_gradients_match_the_definition() {
        // Odd and even sizes, one and several images, 3×3 and 5×5, "same" and "valid"; output
        // channels of one partial register tile (≤ 4), of whole 8-channel tiles, and of whole
        // tiles plus a partial one (11), over grids longer than one 48-pixel tile; blocks split
        // by channels (images of few rows) and by rows (the 40 × 40 image); input channels in
        // two chunks of the direct kernel (40, 48); and rows a whole number of vectors wide
        // (32 and 16 columns), which the tiles store straight into the output, one of them
        // with a block of vectors left over from whole tiles. With at least a vector of
        // output channels (16, 17, 32, 48) the weight gradient takes the channels-last kernel:
        // one and two vectors of them, a part-filled last vector, input channels past whole
        // groups of four (10, 5), and "valid" padding.
        for (images, c, h, w, co, k, pad) in [
            (1, 3, 5, 7, 4, 3, 1),
            (3, 5, 6, 4, 2, 3, 1),
            (2, 2, 7, 6, 3, 5, 2),
            (2, 4, 6, 5, 3, 3, 0),
            (1, 1, 1, 1, 2, 3, 1),
            (2, 17, 9, 10, 11, 3, 1),
            (1, 20, 12, 13, 16, 3, 1),
            (1, 40, 40, 40, 9, 3, 1),
            (2, 24, 11, 32, 11, 3, 1),
            (1, 48, 40, 16, 8, 3, 1),
            (2, 10, 12, 13, 48, 3, 1),
            (3, 6, 7, 9, 17, 3, 1),
            (2, 5, 9, 8, 32, 3, 0),
        ] {
            let s = Shifted { images, c, h, w, k, pad, stride: 1 };
            let x = signal(images * c * h * w, 0.1);
            let wt = signal(co * c * k * k, 0.2);
            let bias = signal(co, 0.3);
            let dy = signal(images * co * s.out_h() * s.out_w(), 0.4);
            let (y, dx, dw, db) = direct_convolution(&x, &wt, &bias, (c, h, w), co, (k, pad), &dy);
            let close = |name: &str, ours: &[f32], want: &[f64]| {
                assert_eq!(ours.len(), want.len(), "{name}");
                let d = ours.iter().zip(want).map(|(&a, &b)| (a as f64 - b).abs()).fold(0.0, f64::max);
                // Relative to the largest value: about 8 f32 ulps of it (sums of 150 terms
                // reach 50 here).
                let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                assert!(d < 1e-6 * scale, "{name} of {images}×{c}×{h}×{w} k{k} p{pad}: {d} (largest {scale})");
            };
            close("y", &s.forward(&x, &wt, &bias, co), &y);
            let packed = s.backward(&dy, &x, &wt, (co, co), true);
            let (gx, rest) = packed.split_at(x.len());
            let (gw, gb) = rest.split_at(wt.len());
            close("∂x", gx, &dx);
            close("∂W", gw, &dw);
            close("∂b", gb, &db);
        }
    }
}
