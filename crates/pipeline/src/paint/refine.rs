//! UV-space refinement of the baked maps: in the regions no view saw well, or everywhere.

use super::*;

/// The reference's UV refinement (scripts/generate_texture_pbr_3d.py:712-726 and
/// lib/projection_helper.py:807-810): every texel no view saw enters the refiner white in
/// all three maps, and the refined maps are the result on the charts grown by
/// [`preset::REFINED_GROW`] texels; the fill that follows extends them beyond.
pub(super) fn refine_everywhere(
    mesh: &Mesh,
    refiner: &dyn UvRefiner,
    options: &PaintOptions,
    maps: &mut [Image],
    known: &mut [bool],
    chart: &[bool],
    rng: &mut Rng,
) -> Result<(), PipelineError> {
    let uv_size = maps[0].width;
    let r = options.refine_size.div_ceil(8) * 8;
    let r_atlas = UvAtlas::new(mesh, r);
    let ccm = r_atlas.ccm(5);
    let values = resample(&[&maps[0], &maps[1], &maps[2]], known, r);
    let mut coarse = [0, 1, 2].map(|_| Image::new(r, r, preset::REFINER_HOLE));
    for (i, v) in values.iter().enumerate() {
        // A texel is a hole when the bake gave its nearest output texel no weight.
        let uv = [((i as u32 % r) as f32 + 0.5) / r as f32, ((i as u32 / r) as f32 + 0.5) / r as f32];
        if let (Some(v), true) = (v, matany_texture::project::known_at(known, uv_size, uv)) {
            for c in 0..3 {
                coarse[c].pixels[i] = v[c];
            }
        }
    }
    let [albedo, rm, bump] = coarse;
    let refined = refiner.refine(&MaterialMaps { albedo, rm, bump }, &ccm, options.refine_steps, rng)?;
    let grown = dilate(chart, uv_size, uv_size, 3, preset::REFINED_GROW);
    let all = vec![true; (r * r) as usize];
    let refined = refined.as_array();
    let values: Vec<Option<[[f32; 4]; 3]>> = (0..known.len())
        .into_par_iter()
        .map(|i| {
            let uv = [((i as u32 % uv_size) as f32 + 0.5) / uv_size as f32, ((i as u32 / uv_size) as f32 + 0.5) / uv_size as f32];
            grown[i].then(|| [0, 1, 2].map(|c| sample_uv(refined[c], &all, uv).map_or([1.0; 4], |v| [v[0], v[1], v[2], 1.0])))
        })
        .collect();
    for (i, v) in values.into_iter().enumerate() {
        known[i] = v.is_some();
        if let Some(v) = v {
            for c in 0..3 {
                maps[c].pixels[i] = v[c];
            }
        }
    }
    Ok(())
}

/// UV refinement: the refiner sees the whole atlas (coarse maps + CCM) at `refine_size` and
/// fills the chart texels no view saw; with `correct_seen` its change is added to seen texels
/// too. `maps` are albedo, rm, bump (and the input image) at the atlas size.
#[allow(clippy::too_many_arguments)]
pub(super) fn refine_into(
    mesh: &Mesh,
    refiner: &dyn UvRefiner,
    options: &PaintOptions,
    maps: &mut [Image],
    known: &mut [bool],
    chart: &[bool],
    correct_seen: bool,
    rng: &mut Rng,
) -> Result<(), PipelineError> {
    let uv_size = maps[0].width;
    let r = options.refine_size.div_ceil(8) * 8;
    let r_atlas = UvAtlas::new(mesh, r);
    let ccm = r_atlas.ccm(5);
    let coarse_values = resample(&[&maps[0], &maps[1], &maps[2]], known, r);
    let defaults = [[1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 0.0, 1.0], [0.5, 0.5, 1.0, 1.0]];
    let mut coarse = [0, 1, 2].map(|_| Image::new(r, r, [0.0, 0.0, 0.0, 1.0]));
    let mut coarse_known = vec![false; (r * r) as usize];
    for i in 0..(r * r) as usize {
        match (&coarse_values[i], r_atlas.in_chart(i)) {
            (Some(v), _) => {
                for c in 0..3 {
                    coarse[c].pixels[i] = v[c];
                }
                coarse_known[i] = true;
            }
            // Outside charts the training data holds each map's neutral value.
            (None, false) => {
                for c in 0..3 {
                    coarse[c].pixels[i] = defaults[c];
                }
            }
            (None, true) => {}
        }
    }
    let [ca, cr, cb] = coarse;
    let coarse = MaterialMaps { albedo: ca, rm: cr, bump: cb };
    let refined = refiner.refine(&coarse, &ccm, options.refine_steps, rng)?;
    let all = vec![true; (r * r) as usize];
    let refined_arr = refined.as_array();
    let coarse_arr = coarse.as_array();
    let updates: Vec<Option<[[f32; 4]; 3]>> = (0..known.len())
        .into_par_iter()
        .map(|i| {
            if !chart[i] || (known[i] && !correct_seen) {
                return None;
            }
            let uv = [((i as u32 % uv_size) as f32 + 0.5) / uv_size as f32, ((i as u32 / uv_size) as f32 + 0.5) / uv_size as f32];
            let mut out = [[0.0f32; 4]; 3];
            for c in 0..3 {
                let rv = sample_uv(refined_arr[c], &all, uv)?;
                // Seen texels: the estimate plus the refiner's change at its resolution.
                out[c] = match (known[i], sample_uv(coarse_arr[c], &coarse_known, uv)) {
                    (true, Some(cv)) => std::array::from_fn(|k| if k == 3 { 1.0 } else { (maps[c].pixels[i][k] + rv[k] - cv[k]).clamp(0.0, 1.0) }),
                    _ => [rv[0], rv[1], rv[2], 1.0],
                };
            }
            Some(out)
        })
        .collect();
    for (i, u) in updates.into_iter().enumerate() {
        if let Some(u) = u {
            for c in 0..3 {
                maps[c].pixels[i] = u[c];
            }
            known[i] = true;
        }
    }
    Ok(())
}

/// Resamples `maps` (with their `known` texels) onto the texel centres of another atlas size.
/// Texels with no known source stay `None`.
pub(super) fn resample(maps: &[&Image], known: &[bool], size: u32) -> Vec<Option<Vec<[f32; 4]>>> {
    (0..(size * size) as usize)
        .into_par_iter()
        .map(|i| {
            let uv = [((i as u32 % size) as f32 + 0.5) / size as f32, ((i as u32 / size) as f32 + 0.5) / size as f32];
            let first = sample_uv(maps[0], known, uv)?;
            let mut v = vec![first];
            v.extend(maps[1..].iter().map(|m| sample_uv(m, known, uv).unwrap_or(first)));
            Some(v)
        })
        .collect()
}
