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
    width: usize,
    mean: LocalMean,
}

impl<'a> ChromaKept<'a> {
    /// Over a `width`-wide row-major texture whose scan texels (linear) are `lit`.
    pub fn new(lit: &'a [Vec3], width: usize, delit: &'a (dyn Fn(usize) -> Option<Vec3> + Sync)) -> ChromaKept<'a> {
        let width = width.max(1);
        let height = lit.len() / width;
        let change = |i: usize| Self::change(lit, delit, i).map(|(_, d)| d);
        let mean = LocalMean::of(&change, width, height, (width.max(height) / RADIUS_SHARE as usize).max(2));
        ChromaKept { lit, delit, width, mean }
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
            let m = self.mean.at(i % self.width, i / self.width);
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
    (0..n).map(|i| {
        let (lo, hi) = (i.saturating_sub(r), (i + r + 1).min(n));
        std::array::from_fn(|k| (prefix[hi][k] - prefix[lo][k]) as f32)
    }).collect()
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
        let kept = ChromaKept::new(&linear, lit.width() as usize, &delit);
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
        let (kept, divided, scan) = (lab_of(&kept), lab_of(&divided), lab_of(&lit.to_rgba32f().pixels().map(|p| Some([p.0[0], p.0[1], p.0[2]].map(srgb_to_linear))).collect::<Vec<_>>()));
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
            assert!((spread(&kept, k) - spread(&scan, k)).abs() < 0.02 * spread(&scan, k) + 0.02, "channel {k}: {} vs the scan's {}", spread(&kept, k), spread(&scan, k));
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
}
