//! Gutter dilation: grows chart borders outward so that filtering and mip-mapping near a seam
//! read chart colours instead of the background.

use rayon::prelude::*;

/// Fills empty texels that touch filled ones with the mean of their filled 8-neighbours,
/// `iterations` times (each pass grows the charts by one texel). Filled texels never change.
pub fn dilate(texels: &[Option<[f32; 4]>], width: u32, height: u32, iterations: u32) -> Vec<Option<[f32; 4]>> {
    dilate_owned(texels.to_vec(), width, height, iterations)
}

/// Side of the tiles [`dilate_owned`] works in.
const TILE: usize = 256;

/// [`dilate`] on texels the caller gives up (no copy of a large atlas).
///
/// After k passes a texel depends only on the given texels within k of it, so the image is
/// dilated in independent 256² tiles, each in a window with a halo of `iterations` texels of
/// the given ones: a window that stays in cache, one per core. Growing the whole image's band
/// at once was cache misses — at 4096² the band is ~350 K texels a pass spread over 320 MB of
/// texels: 32 passes took 1.9–3.4 s, the tiles 0.85–1.1 s (tiles of 128²: 1.1 s, 512²: 1.0 s).
pub fn dilate_owned(texels: Vec<Option<[f32; 4]>>, width: u32, height: u32, iterations: u32) -> Vec<Option<[f32; 4]>> {
    let (w, h) = (width as usize, height as usize);
    let mut cur = texels;
    let halo = iterations as usize;
    if w == 0 || h == 0 || iterations == 0 {
        return cur;
    }
    if halo > TILE {
        dilate_band(&mut cur, w, h, iterations);
        return cur;
    }
    let given: Vec<bool> = cur.par_iter().map(Option::is_some).collect();
    for ty in (0..h).step_by(TILE) {
        let y1 = (ty + TILE).min(h);
        // Per tile of this row of tiles: its dilated texels (None: nothing to fill there).
        let tiles: Vec<usize> = (0..w).step_by(TILE).collect();
        let blocks: Vec<Option<Vec<Option<[f32; 4]>>>> = tiles
            .par_iter()
            .map(|&tx| {
                let x1 = (tx + TILE).min(w);
                if (ty..y1).all(|y| given[y * w + tx..y * w + x1].iter().all(|&g| g)) {
                    return None;
                }
                let (wx0, wy0) = (tx.saturating_sub(halo), ty.saturating_sub(halo));
                let (wx1, wy1) = ((x1 + halo).min(w), (y1 + halo).min(h));
                let ww = wx1 - wx0;
                let mut window: Vec<Option<[f32; 4]>> = Vec::with_capacity(ww * (wy1 - wy0));
                for y in wy0..wy1 {
                    let row = y * w + wx0..y * w + wx1;
                    window.extend(cur[row.clone()].iter().zip(&given[row]).map(|(c, &g)| if g { *c } else { None }));
                }
                if window.iter().all(Option::is_none) {
                    return None;
                }
                dilate_band(&mut window, ww, wy1 - wy0, iterations);
                Some((ty..y1).flat_map(|y| window[(y - wy0) * ww + tx - wx0..(y - wy0) * ww + x1 - wx0].iter().copied()).collect())
            })
            .collect();
        cur[ty * w..y1 * w].par_chunks_mut(w).enumerate().for_each(|(dy, row)| {
            for (&tx, block) in tiles.iter().zip(&blocks) {
                if let Some(block) = block {
                    let tw = (tx + TILE).min(w) - tx;
                    row[tx..tx + tw].copy_from_slice(&block[dy * tw..(dy + 1) * tw]);
                }
            }
        });
    }
    cur
}

/// Calls `f(index)` for each in-bounds 8-neighbour of (x, y) in a `w` × `h` image, rows top to
/// bottom, left to right (the order the means are summed in).
#[inline]
fn for_neighbours(x: usize, y: usize, w: usize, h: usize, mut f: impl FnMut(usize)) {
    let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
    for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        for nx in x0..=x1 {
            if nx != x || ny != y {
                f(ny * w + nx);
            }
        }
    }
}

/// Dilation of a whole `w` × `h` image in place. Each pass looks only at the empty neighbours
/// of the texels the previous pass filled (the first, at those of every filled texel): the
/// work is the band that grows, not the image per pass. The band holds (x, y) pairs, so that
/// finding neighbours needs no division.
fn dilate_band(cur: &mut [Option<[f32; 4]>], w: usize, h: usize, iterations: u32) {
    // The first ring: empty texels with a filled one in the 3 × 3 around them, found per row
    // from the columns that hold a filled texel in rows y − 1 ..= y + 1 (plain slice loops).
    let mut ring: Vec<(usize, usize)> = Vec::new();
    let mut column = vec![false; w];
    for y in 0..h {
        column.fill(false);
        for r in y.saturating_sub(1)..=(y + 1).min(h - 1) {
            for (c, t) in column.iter_mut().zip(&cur[r * w..(r + 1) * w]) {
                *c |= t.is_some();
            }
        }
        for x in 0..w {
            let near = column[x] || (x > 0 && column[x - 1]) || (x + 1 < w && column[x + 1]);
            if near && cur[y * w + x].is_none() {
                ring.push((x, y));
            }
        }
    }
    let mut queued = vec![false; w * h];
    let mut values: Vec<[f32; 4]> = Vec::new();
    for _ in 0..iterations {
        if ring.is_empty() {
            break;
        }
        values.clear();
        values.extend(ring.iter().map(|&(x, y)| {
            let (mut sum, mut n) = ([0.0f32; 4], 0u32);
            for_neighbours(x, y, w, h, |j| {
                if let Some(c) = cur[j] {
                    for k in 0..4 {
                        sum[k] += c[k];
                    }
                    n += 1;
                }
            });
            sum.map(|s| s / n.max(1) as f32)
        }));
        for (&(x, y), &v) in ring.iter().zip(&values) {
            cur[y * w + x] = Some(v);
        }
        // The next ring: empty neighbours of what was just filled, each once.
        let mut next: Vec<(usize, usize)> = Vec::with_capacity(ring.len() + 8);
        for &(x, y) in &ring {
            let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
            for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for nx in x0..=x1 {
                    let j = ny * w + nx;
                    if cur[j].is_none() && !queued[j] {
                        queued[j] = true;
                        next.push((nx, ny));
                    }
                }
            }
        }
        for &(x, y) in &next {
            queued[y * w + x] = false;
        }
        ring = next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plain definition: every pass looks at every texel.
    fn dilate_everywhere(texels: &[Option<[f32; 4]>], w: usize, h: usize, iterations: u32) -> Vec<Option<[f32; 4]>> {
        let mut cur = texels.to_vec();
        for _ in 0..iterations {
            let prev = cur.clone();
            for i in 0..w * h {
                if prev[i].is_some() {
                    continue;
                }
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                let (mut sum, mut n) = ([0.0f32; 4], 0);
                for dy in -1..=1i64 {
                    for dx in -1..=1i64 {
                        let (nx, ny) = (x + dx, y + dy);
                        if (dx, dy) == (0, 0) || nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                            continue;
                        }
                        if let Some(c) = prev[ny as usize * w + nx as usize] {
                            for k in 0..4 {
                                sum[k] += c[k];
                            }
                            n += 1;
                        }
                    }
                }
                if n > 0 {
                    cur[i] = Some(sum.map(|s| s / n as f32));
                }
            }
        }
        cur
    }

    #[test]
    fn the_frontier_version_gives_the_plain_definitions_values() {
        let (w, h) = (37usize, 23usize);
        let mut state = 11u32;
        let t: Vec<Option<[f32; 4]>> = (0..w * h)
            .map(|i| {
                state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                (state >> 16).is_multiple_of(23).then_some([(i % 7) as f32, (i % 5) as f32, 1.0, 0.5])
            })
            .collect();
        for it in [0, 1, 3, 40, 300] {
            assert_eq!(dilate(&t, w as u32, h as u32, it), dilate_everywhere(&t, w, h, it), "{it} passes");
        }
    }

    #[test]
    fn tiles_give_the_plain_definitions_values_across_their_borders() {
        // Wider than two tiles, with sparse seeds so that halos matter.
        let (w, h) = (2 * TILE + 37, TILE + 19);
        let mut state = 5u32;
        let t: Vec<Option<[f32; 4]>> = (0..w * h)
            .map(|i| {
                state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                (state >> 16).is_multiple_of(997).then_some([(i % 11) as f32, (i % 3) as f32, 0.25, 1.0])
            })
            .collect();
        for it in [1, 7, 40] {
            assert_eq!(dilate(&t, w as u32, h as u32, it), dilate_everywhere(&t, w, h, it), "{it} passes");
        }
    }

    #[test]
    fn dilation_grows_by_one_texel_per_pass_and_keeps_filled_texels() {
        let mut t = vec![None; 9 * 9];
        t[4 * 9 + 4] = Some([1.0, 0.5, 0.25, 1.0]);
        let d = dilate(&t, 9, 9, 2);
        for y in 0..9i32 {
            for x in 0..9i32 {
                let cheb = (x - 4).abs().max((y - 4).abs());
                let v = d[(y * 9 + x) as usize];
                assert_eq!(v.is_some(), cheb <= 2, "({x},{y})");
                if let Some(v) = v {
                    assert_eq!(v, [1.0, 0.5, 0.25, 1.0]);
                }
            }
        }
    }
}
