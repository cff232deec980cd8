//! Gutter dilation: grows chart borders outward so that filtering and mip-mapping near a seam
//! read chart colours instead of the background.

use rayon::prelude::*;

/// Fills empty texels that touch filled ones with the mean of their filled 8-neighbours,
/// `iterations` times (each pass grows the charts by one texel). Filled texels never change.
pub fn dilate(texels: &[Option<[f32; 4]>], width: u32, height: u32, iterations: u32) -> Vec<Option<[f32; 4]>> {
    let (w, h) = (width as usize, height as usize);
    let mut cur = texels.to_vec();
    for _ in 0..iterations {
        let prev = &cur;
        let next: Vec<Option<[f32; 4]>> = (0..w * h)
            .into_par_iter()
            .map(|i| {
                if prev[i].is_some() {
                    return prev[i];
                }
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                let mut sum = [0.0f32; 4];
                let mut n = 0;
                for dy in -1..=1 {
                    for dx in -1..=1 {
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
                (n > 0).then(|| sum.map(|s| s / n as f32))
            })
            .collect();
        let changed = next.iter().zip(prev).any(|(a, b)| a.is_some() != b.is_some());
        cur = next;
        if !changed {
            break;
        }
    }
    cur
}

#[cfg(test)]
mod tests {
    use super::*;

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
