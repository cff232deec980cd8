//! Gutter dilation: grows chart borders outward so that filtering and mip-mapping near a seam
//! read chart colours instead of the background.

use rayon::prelude::*;

/// Fills empty texels that touch filled ones with the mean of their filled 8-neighbours,
/// `iterations` times (each pass grows the charts by one texel). Filled texels never change.
///
/// Each pass looks only at the empty neighbours of the texels the previous pass filled (the
/// first, at those of every filled texel): the work is the band that grows, not the whole
/// image per pass — at 4096² with 32 passes, the difference between touching 32 × 16 M
/// texels and a few million.
pub fn dilate(texels: &[Option<[f32; 4]>], width: u32, height: u32, iterations: u32) -> Vec<Option<[f32; 4]>> {
    dilate_owned(texels.to_vec(), width, height, iterations)
}

/// [`dilate`] on texels the caller gives up (no copy of a large atlas).
pub fn dilate_owned(texels: Vec<Option<[f32; 4]>>, width: u32, height: u32, iterations: u32) -> Vec<Option<[f32; 4]>> {
    let (w, h) = (width as usize, height as usize);
    let mut cur = texels;
    let neighbours = move |i: usize| {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        (-1i64..=1).flat_map(move |dy| (-1i64..=1).map(move |dx| (dx, dy))).filter(|&d| d != (0, 0)).filter_map(move |(dx, dy)| {
            let (nx, ny) = (x + dx, y + dy);
            (nx >= 0 && ny >= 0 && nx < w as i64 && ny < h as i64).then(|| ny as usize * w + nx as usize)
        })
    };
    // Empty texels next to a filled one: the first ring.
    let mut ring: Vec<usize> = (0..w * h)
        .into_par_iter()
        .filter(|&i| cur[i].is_none() && neighbours(i).any(|j| cur[j].is_some()))
        .collect();
    let mut queued = vec![false; w * h];
    for _ in 0..iterations {
        if ring.is_empty() {
            break;
        }
        let values: Vec<[f32; 4]> = ring
            .par_iter()
            .map(|&i| {
                let mut sum = [0.0f32; 4];
                let mut n = 0;
                for j in neighbours(i) {
                    if let Some(c) = cur[j] {
                        for k in 0..4 {
                            sum[k] += c[k];
                        }
                        n += 1;
                    }
                }
                sum.map(|s| s / n.max(1) as f32)
            })
            .collect();
        for (&i, v) in ring.iter().zip(values) {
            cur[i] = Some(v);
        }
        // The next ring: empty neighbours of what was just filled, each once.
        let mut next: Vec<usize> = Vec::with_capacity(ring.len() + 8);
        for &i in &ring {
            for j in neighbours(i) {
                if cur[j].is_none() && !queued[j] {
                    queued[j] = true;
                    next.push(j);
                }
            }
        }
        for &j in &next {
            queued[j] = false;
        }
        ring = next;
    }
    cur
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
        for it in [0, 1, 3, 40] {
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
