//! Keeping a scan's colour detail while its light comes out.
//!
//! Dividing a texel by its shading brightens it, and CIELAB's a*, b* grow with lightness
//! (by the cube root of the gain): the texture's fine colour variation, and the 8-bit steps
//! of its dark texels, come out stronger than the scan had them — colour noise the input did
//! not show. So the de-lit texture takes its lightness from the division and its colour
//! from the scan, moved by the division's local mean change: the broad colour of the de-lit
//! surface, the scan's own fine chroma.

use rayon::prelude::*;

use matany_mesh::color::{lab_to_linear, linear_to_lab};
use matany_render::math::Vec3;

/// The box radius, as a share of the texture's larger side, over which the change in colour
/// is averaged (two passes: a tent about a 32nd of the texture wide). Chosen on the training
/// assets' scans (`matany eval --paint`, 21 de-lit, grey light): as a 128th, 64th and 32nd of the side,
/// and none (the scan's own a*, b*), the painted high-frequency chroma sits at a median
/// 0.95, 0.89, 0.87 and 0.70 of the truth's (1.08 per texel, without this pass) while the
/// albedo error is 0.1337, 0.1338, 0.1340 and 0.1395 (0.1337): past a 64th the change is
/// smeared across charts for little less chroma. (Taking the texel's departure from the
/// local mean from the division, over the lightness gain, instead of from the scan: albedo
/// 0.1329 against 0.1330 with the per-channel light, but the gain is the cube root's only
/// above CIELAB's linear toe, and a dark scan's 8-bit steps came back: BoomBox 0.22 against
/// the scan's 0.09.)
const RADIUS_SHARE: u32 = 64;

/// De-lit colours with the scan's fine chroma: for texel i, L* of `delit(i)` (the division;
/// `None` where no light was fitted) and a*, b* of the scan's `lit[i]` plus the local mean
/// of their change. The texels are computed on demand (twice: for the mean, then for
/// [`ChromaKept::colour`]) rather than stored: a 4096² texture's would be 200 MB held.
pub struct ChromaKept<'a> {
    lit: &'a [Vec3],
    delit: &'a (dyn Fn(usize) -> Option<Vec3> + Sync),
    mean: Mean<'a>,
}

/// How the samples lie, which decides what "local" means.
pub enum Layout<'a> {
    /// A row-major texture this many texels wide.
    Texture { width: usize },
    /// Points on the surface (object space; `None`: on no triangle), as vertex colours are.
    Points(&'a [Option<Vec3>]),
}

enum Mean<'a> {
    Texture { width: usize, mean: LocalMean },
    Points { positions: &'a [Option<Vec3>], mean: SpaceMean },
}

impl<'a> ChromaKept<'a> {
    /// Over samples laid out as `layout` whose scan colours (linear) are `lit`.
    pub fn new(lit: &'a [Vec3], layout: Layout<'a>, delit: &'a (dyn Fn(usize) -> Option<Vec3> + Sync)) -> ChromaKept<'a> {
        let change = |i: usize| Self::change(lit, delit, i).map(|(_, d)| d);
        let mean = match layout {
            Layout::Texture { width } => {
                let width = width.max(1);
                let height = lit.len() / width;
                Mean::Texture { width, mean: LocalMean::of(&change, width, height, (width.max(height) / RADIUS_SHARE as usize).max(2)) }
            }
            Layout::Points(positions) => Mean::Points { positions, mean: SpaceMean::of(&change, positions) },
        };
        ChromaKept { lit, delit, mean }
    }

    /// The scan's Lab at texel `i` and the de-lit (L*, Δa*, Δb*), where de-lit.
    fn change(lit: &[Vec3], delit: &(dyn Fn(usize) -> Option<Vec3> + Sync), i: usize) -> Option<(Vec3, Vec3)> {
        delit(i).map(|d| {
            let (l, d) = (linear_to_lab(lit[i]), linear_to_lab(d));
            (l, [d[0], d[1] - l[1], d[2] - l[2]])
        })
    }

    /// The de-lit linear colour of texel `i` (clamped to [0, 1]), `None` where not de-lit.
    pub fn colour(&self, i: usize) -> Option<Vec3> {
        Self::change(self.lit, self.delit, i).map(|(l, d)| {
            let m = match &self.mean {
                Mean::Texture { width, mean } => mean.at(i % width, i / width),
                Mean::Points { positions, mean } => positions[i].map_or([0.0; 2], |p| mean.at(p)),
            };
            lab_to_linear([d[0], l[1] + m[0], l[2] + m[1]]).map(|c| c.clamp(0.0, 1.0))
        })
    }
}

/// The mean change in a*, b* around each texel over the texels that have one: weighted
/// sums blurred by two boxes on a grid coarser than the texture (the tent is many texels
/// wide, so a block of texels is one sample of it), read back bilinearly.
struct LocalMean {
    /// Per coarse cell: summed change in a*, b*, and the count, blurred.
    sums: Vec<Vec3>,
    width: usize,
    height: usize,
    /// Texels per cell side.
    block: usize,
}

/// Coarse cells per side of the largest texture, at most.
const MEAN_GRID: usize = 512;

impl LocalMean {
    /// From `change(i)`, texel i's (L*, Δa*, Δb*) where it has one.
    fn of(change: &(dyn Fn(usize) -> Option<Vec3> + Sync), w: usize, h: usize, radius: usize) -> LocalMean {
        let block = w.max(h).div_ceil(MEAN_GRID).max(1);
        let (cw, ch) = (w.div_ceil(block), h.div_ceil(block));
        // One row of cells per task: the band of `block` texel rows it covers. Cells of 4 or
        // more texels a side are sampled at every other texel each way: the mean is taken over
        // hundreds of cells, and the change costs two CIELAB conversions a texel.
        let stride = if block >= 4 { 2 } else { 1 };
        let sums: Vec<Vec3> = (0..ch)
            .into_par_iter()
            .flat_map_iter(|cy| {
                let mut row = vec![[0.0f32; 3]; cw];
                for y in (cy * block..((cy + 1) * block).min(h)).step_by(stride) {
                    for x in (0..w).step_by(stride) {
                        if let Some(d) = change(y * w + x) {
                            let s = &mut row[x / block];
                            s[0] += d[1];
                            s[1] += d[2];
                            s[2] += 1.0;
                        }
                    }
                }
                row
            })
            .collect();
        let r = (radius / block).max(1);
        LocalMean { sums: box_blur(&box_blur(&sums, cw, ch, r), cw, ch, r), width: cw, height: ch, block }
    }

    /// The mean change at texel (x, y): bilinear over the cells' sums, then divided, so that
    /// empty cells do not count ([0, 0] where no cell near has a texel).
    fn at(&self, x: usize, y: usize) -> [f32; 2] {
        let b = self.block as f32;
        let (fx, fy) = (((x as f32 + 0.5) / b - 0.5).max(0.0), ((y as f32 + 0.5) / b - 0.5).max(0.0));
        let (x0, y0) = ((fx as usize).min(self.width - 1), (fy as usize).min(self.height - 1));
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (ax, ay) = (fx - x0 as f32, fy - y0 as f32);
        let cell = |x: usize, y: usize| self.sums[y * self.width + x];
        let s: Vec3 = std::array::from_fn(|k| {
            let top = cell(x0, y0)[k] * (1.0 - ax) + cell(x1, y0)[k] * ax;
            let bottom = cell(x0, y1)[k] * (1.0 - ax) + cell(x1, y1)[k] * ax;
            top * (1.0 - ay) + bottom * ay
        });
        if s[2] > 0.0 { [s[0] / s[2], s[1] / s[2]] } else { [0.0, 0.0] }
    }
}

/// Cells along the longest side of the points' bounding box for [`SpaceMean`]: the change is
/// averaged over a box of 3 cells, twice (a tent about a sixth of the object wide). A mesh
/// has far fewer vertices than a texture texels, so its neighbourhood is taken wider than a
/// texture's. Measured on the training assets' scans moved into 8-bit vertex colours
/// (`matany eval --paint … --variants vertex-scan`, 20 de-lit): 16, 32, 64 and 128 cells,
/// and the plain division, give albedo 0.1454, 0.1450, 0.1446, 0.1443 and 0.1437, and
/// painted high-frequency chroma at most 1.12, 1.21, 1.29, 1.44 and 1.93 times the input's
/// (a median 0.54–0.78 of the truth's): the colour noise a division makes of dark 8-bit
/// vertices is held near the scan's for a 1 % larger error.
const SPACE_CELLS: f32 = 32.0;

/// [`LocalMean`] for points on a surface: the change summed into a coarse grid of the
/// points' bounding box, blurred by two boxes along each axis, read back trilinearly.
struct SpaceMean {
    sums: Vec<Vec3>,
    dims: [usize; 3],
    origin: Vec3,
    cell: f32,
}

impl SpaceMean {
    fn of(change: &(dyn Fn(usize) -> Option<Vec3> + Sync), positions: &[Option<Vec3>]) -> SpaceMean {
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for p in positions.iter().flatten() {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if !(lo[0] <= hi[0]) {
            return SpaceMean { sums: vec![[0.0; 3]], dims: [1; 3], origin: [0.0; 3], cell: 1.0 };
        }
        let longest = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f32, f32::max);
        let cell = (longest / SPACE_CELLS).max(1e-6);
        let dims: [usize; 3] = std::array::from_fn(|k| (((hi[k] - lo[k]) / cell).floor() as usize + 1).min(SPACE_CELLS as usize + 1));
        let mut sums = vec![[0.0f32; 3]; dims[0] * dims[1] * dims[2]];
        for (i, p) in positions.iter().enumerate() {
            let (Some(p), Some(d)) = (p, change(i)) else { continue };
            let c: [usize; 3] = std::array::from_fn(|k| (((p[k] - lo[k]) / cell) as usize).min(dims[k] - 1));
            let s = &mut sums[(c[2] * dims[1] + c[1]) * dims[0] + c[0]];
            s[0] += d[1];
            s[1] += d[2];
            s[2] += 1.0;
        }
        for _ in 0..2 {
            for axis in 0..3 {
                sums = box_along(&sums, dims, axis, 1);
            }
        }
        SpaceMean { sums, dims, origin: lo, cell }
    }

    /// The mean change at `p`, trilinear over the cells' sums (centres at half cells).
    fn at(&self, p: Vec3) -> [f32; 2] {
        let f: [f32; 3] = std::array::from_fn(|k| ((p[k] - self.origin[k]) / self.cell - 0.5).clamp(0.0, (self.dims[k] - 1) as f32));
        let c0: [usize; 3] = std::array::from_fn(|k| f[k] as usize);
        let mut s = [0.0f32; 3];
        for corner in 0..8 {
            let mut w = 1.0;
            let mut idx = [0usize; 3];
            for k in 0..3 {
                let up = corner >> k & 1 == 1;
                let t = f[k] - c0[k] as f32;
                idx[k] = if up { (c0[k] + 1).min(self.dims[k] - 1) } else { c0[k] };
                w *= if up { t } else { 1.0 - t };
            }
            let v = self.sums[(idx[2] * self.dims[1] + idx[1]) * self.dims[0] + idx[0]];
            for k in 0..3 {
                s[k] += w * v[k];
            }
        }
        if s[2] > 0.0 { [s[0] / s[2], s[1] / s[2]] } else { [0.0, 0.0] }
    }
}

/// Box sums of radius `r` along one `axis` of a grid of `dims` (x fastest).
fn box_along(grid: &[Vec3], dims: [usize; 3], axis: usize, r: usize) -> Vec<Vec3> {
    let stride = [1, dims[0], dims[0] * dims[1]];
    let mut out = vec![[0.0f32; 3]; grid.len()];
    for start in 0..grid.len() {
        // Each line once, from its first cell.
        if !(start / stride[axis]).is_multiple_of(dims[axis]) {
            continue;
        }
        let line: Vec<Vec3> = (0..dims[axis]).map(|j| grid[start + j * stride[axis]]).collect();
        for (j, v) in running_sums(&line, r).into_iter().enumerate() {
            out[start + j * stride[axis]] = v;
        }
    }
    out
}

/// A box blur of radius `r` (window 2r + 1, clipped at the borders, not normalised: sums)
/// of a `w × h` row-major image, rows then columns. Hand-written because the change is
/// blurred with its weight in the third channel, which no image crate's filter takes.
fn box_blur(img: &[Vec3], w: usize, h: usize, r: usize) -> Vec<Vec3> {
    if w == 0 || h == 0 {
        return Vec::new();
    }
    let rows: Vec<Vec3> = img.par_chunks(w).flat_map_iter(|row| running_sums(row, r)).collect();
    let mut columns = vec![[0.0f32; 3]; w * h];
    let transposed: Vec<Vec<Vec3>> = (0..w).into_par_iter().map(|x| running_sums(&(0..h).map(|y| rows[y * w + x]).collect::<Vec<_>>(), r)).collect();
    for (x, col) in transposed.into_iter().enumerate() {
        for (y, v) in col.into_iter().enumerate() {
            columns[y * w + x] = v;
        }
    }
    columns
}

/// Sums of `line` over windows [i − r, i + r] ∩ the line, by a running sum (in f64: a
/// 4096-texel line of f32 sums would drift).
fn running_sums(line: &[Vec3], r: usize) -> Vec<Vec3> {
    let n = line.len();
    let mut prefix = vec![[0.0f64; 3]; n + 1];
    for (i, v) in line.iter().enumerate() {
        prefix[i + 1] = std::array::from_fn(|k| prefix[i][k] + v[k] as f64);
    }
    (0..n)
        .map(|i| {
            let (lo, hi) = (i.saturating_sub(r), (i + r + 1).min(n));
            std::array::from_fn(|k| (prefix[hi][k] - prefix[lo][k]) as f32)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use matany_mesh::color::{linear_to_srgb, srgb_to_linear};

    fn image_of(w: u32, h: u32, srgb: impl Fn(u32, u32) -> [f32; 3]) -> image::DynamicImage {
        let mut img = image::Rgba32FImage::new(w, h);
        for (x, y, p) in img.enumerate_pixels_mut() {
            let c = srgb(x, y);
            p.0 = [c[0], c[1], c[2], 1.0];
        }
        image::DynamicImage::ImageRgba32F(img)
    }

    /// Every texel's colour with the chroma kept, for a scan and its division.
    fn keep_chroma_detail(lit: &image::DynamicImage, divided: &[Option<Vec3>]) -> Vec<Option<Vec3>> {
        let linear = matany_texture::light::linear_texels(lit);
        let delit = |i: usize| divided[i];
        let kept = ChromaKept::new(&linear, Layout::Texture { width: lit.width() as usize }, &delit);
        (0..divided.len()).map(|i| kept.colour(i)).collect()
    }

    #[test]
    fn box_sums_count_the_window_clipped_at_the_borders() {
        let ones = vec![[1.0f32; 3]; 7 * 5];
        let s = box_blur(&ones, 7, 5, 1);
        assert_eq!(s[0][0], 4.0); // corner: 2 × 2
        assert_eq!(s[7 + 3][0], 9.0); // inside: 3 × 3
        assert_eq!(s[3][1], 6.0); // top edge: 3 × 2
        assert!(box_blur(&[], 0, 0, 1).is_empty());
    }

    #[test]
    fn lightness_comes_from_the_division_and_fine_colour_from_the_scan() {
        // A scan of a speckled orange surface, uniformly at a third of its light: the
        // division by 1/3 brightens it, which makes the speckle's a*, b* larger.
        let (w, h) = (64u32, 64u32);
        let speckle = |x: u32, y: u32| if (x * 7 + y * 13) % 5 < 2 { 0.06 } else { -0.04 };
        let albedo = |x: u32, y: u32| [0.7 + speckle(x, y), 0.45, 0.25 - speckle(x, y)].map(srgb_to_linear);
        let lit = image_of(w, h, |x, y| albedo(x, y).map(|c| linear_to_srgb(c / 3.0)));
        let divided: Vec<Option<Vec3>> = (0..w * h).map(|i| Some(albedo(i % w, i / w))).collect();
        let kept = keep_chroma_detail(&lit, &divided);
        let lab_of = |v: &[Option<Vec3>]| v.iter().map(|c| linear_to_lab(c.unwrap())).collect::<Vec<_>>();
        let (kept, divided, scan) = (
            lab_of(&kept),
            lab_of(&divided),
            lab_of(&lit.to_rgba32f().pixels().map(|p| Some([p.0[0], p.0[1], p.0[2]].map(srgb_to_linear))).collect::<Vec<_>>()),
        );
        let mean = |v: &[Vec3], k: usize| v.iter().map(|c| c[k] as f64).sum::<f64>() / v.len() as f64;
        let spread = |v: &[Vec3], k: usize| {
            let m = mean(v, k);
            (v.iter().map(|c| (c[k] as f64 - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
        };
        for i in 0..kept.len() {
            assert!((kept[i][0] - divided[i][0]).abs() < 0.05, "L* is the division's at {i}: {:?} vs {:?}", kept[i], divided[i]);
        }
        for k in 1..3 {
            // The broad colour is the de-lit one, the speckle's strength the scan's.
            assert!((mean(&kept, k) - mean(&divided, k)).abs() < 0.1, "mean of channel {k}");
            assert!(spread(&divided, k) > 1.2 * spread(&scan, k), "the division strengthens the speckle in channel {k}");
            assert!(
                (spread(&kept, k) - spread(&scan, k)).abs() < 0.02 * spread(&scan, k) + 0.02,
                "channel {k}: {} vs the scan's {}",
                spread(&kept, k),
                spread(&scan, k)
            );
        }
    }

    #[test]
    fn texels_without_light_neither_change_nor_pull_their_neighbours() {
        // Left half lit and de-lit to a redder colour, right half outside every chart; the
        // wide texture has its mean taken on cells of 4 × 4 texels.
        for (w, h) in [(32u32, 8u32), (2048, 12)] {
            let lit = image_of(w, h, |x, _| if x < w / 2 { [0.3, 0.2, 0.2] } else { [0.1, 0.6, 0.1] });
            let red = [0.5, 0.1, 0.1];
            let delit: Vec<Option<Vec3>> = (0..w * h).map(|i| (i % w < w / 2).then_some(red)).collect();
            let kept = keep_chroma_detail(&lit, &delit);
            for (i, c) in kept.iter().enumerate() {
                match c {
                    None => assert!(i as u32 % w >= w / 2),
                    // A uniform change is carried whole up to the chart's edge.
                    Some(c) => assert!((0..3).all(|k| (c[k] - red[k]).abs() < 1e-3), "{w} wide, texel {i}: {c:?}"),
                }
            }
        }
    }
    #[test]
    fn on_points_a_uniform_change_is_carried_and_points_without_one_do_not_pull() {
        // Two interleaved sheets of points a hundredth apart (in the same cells): the even
        // ones de-lit to a redder colour, the odd ones outside every fit; two points have no
        // position (on no triangle).
        let mut positions: Vec<Option<Vec3>> = (0..400)
            .map(|k| {
                let (a, b) = ((k / 2 % 20) as f32 / 19.0, (k / 40) as f32 / 9.0);
                Some([0.01 * (k % 2) as f32, a, b])
            })
            .collect();
        positions.extend([None, None]);
        let lit: Vec<Vec3> = (0..positions.len()).map(|i| if i % 2 == 0 { [0.3, 0.2, 0.2] } else { [0.1, 0.6, 0.1] }).collect();
        let red = [0.5, 0.1, 0.1];
        let delit = |i: usize| (positions[i].is_some() && i.is_multiple_of(2)).then_some(red);
        let kept = ChromaKept::new(&lit, Layout::Points(&positions), &delit);
        for (i, p) in positions.iter().enumerate() {
            match kept.colour(i) {
                Some(c) => {
                    assert!(p.is_some() && i % 2 == 0, "point {i} was de-lit");
                    assert!((0..3).all(|k| (c[k] - red[k]).abs() < 1e-3), "point {i}: {c:?}");
                }
                None => assert!(p.is_none() || i % 2 == 1, "point {i} lost its colour"),
            }
        }
    }
}
