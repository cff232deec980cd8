//! Progressive estimation, view by view: what each view shows the estimator (its G-buffer,
//! the input rendered, the known regions and their confidence), and how each view's maps are
//! baked into the atlas and blended into what the next view sees.

use super::*;

/// One view's fixed inputs.
pub(super) struct ViewInputs {
    pub(super) g: GBuffer,
    /// What the textures look like (sRGB over white), or clay for texture-less meshes.
    pub(super) image: Image,
    pub(super) normal: Image,
    pub(super) mask: Vec<f32>,
}

pub(super) fn view_inputs(mesh: &Mesh, materials: &Materials<'_>, camera: &Camera, size: u32, kind: InputKind) -> ViewInputs {
    let opts = ViewOptions { size, supersample: 2, background: [1.0, 1.0, 1.0, 0.0], ..ViewOptions::default() };
    let passes = render_view(mesh, materials, camera, &[Pass::Albedo, Pass::Normal, Pass::Mask], &Lighting::default(), None, &opts);
    let get = |p: Pass| passes.iter().find(|(q, _)| *q == p).map(|(_, i)| i.clone()).unwrap_or_else(|| Image::new(size, size, [0.0; 4]));
    let mask: Vec<f32> = get(Pass::Mask).pixels.iter().map(|p| q8(p[3])).collect();
    let normal = over_white(&get(Pass::Normal), false);
    let image = if kind == InputKind::TextureLess {
        let mut img = Image::new(size, size, [1.0; 4]);
        for (i, p) in img.pixels.iter_mut().enumerate() {
            let n = normal.pixels[i];
            let c = q8(matany_models::compact::clay_shade([n[0], n[1], n[2]], mask[i], CLAY_LIGHT));
            *p = [c, c, c, 1.0];
        }
        img
    } else {
        over_white(&get(Pass::Albedo), true)
    };
    ViewInputs { g: GBuffer::render(mesh, camera, size, size), image, normal, mask }
}

/// `value` rounded to 8 bits, as the training data stores every image.
pub(super) fn q8(v: f32) -> f32 {
    (v.clamp(0.0, 1.0) * 255.0).round() / 255.0
}

/// A pass composited over white (straight alpha), optionally through the sRGB curve, in 8-bit
/// steps: exactly the encoding `matany dataset` trains on.
pub(super) fn over_white(img: &Image, srgb: bool) -> Image {
    let mut out = img.clone();
    for p in &mut out.pixels {
        let a = p[3];
        for k in 0..3 {
            let c = p[k] * a + (1.0 - a);
            p[k] = q8(if srgb { color::linear_to_srgb(c.clamp(0.0, 1.0)) } else { c });
        }
        p[3] = 1.0;
    }
    out
}

/// The progressive loop's fixed settings.
pub(super) struct Progressive<'a> {
    pub(super) estimator: &'a dyn MaterialEstimator,
    /// The coarse texturer (texture-less meshes with an image model).
    pub(super) texturer: Option<&'a dyn CoarseTexturer>,
    pub(super) options: &'a PaintOptions,
    /// The UV state's atlas.
    pub(super) state_atlas: &'a UvAtlas,
    /// Which view sees each state texel best.
    pub(super) best: &'a [u16],
    pub(super) estimate_kind: InputKind,
    pub(super) from_prompt: bool,
    pub(super) steps: usize,
}

/// What the progressive loop carries from view to view.
pub(super) struct ProgressState {
    /// Each finished view's maps.
    outputs: Vec<MaterialMaps>,
    /// The materials so far in UV space (the state atlas).
    state: MaterialMaps,
    /// Which state texels some view has written.
    known_uv: Vec<bool>,
    /// The coarse texture so far in UV space (texture-less meshes with a texturer).
    coarse_uv: Image,
    /// The reference: the views' update regions so far.
    update_region: Vec<bool>,
    /// The reference: the charts' grown mask, where the albedo blur may reach.
    grown_charts: Vec<bool>,
}

/// One view's masks in view space.
pub(super) struct ViewMasks {
    /// Pixels an earlier view's materials project onto.
    known_px: Vec<bool>,
    /// The reference's new / update / known regions.
    regions: matany_texture::RegionMasks,
    /// Pixels the object covers.
    covered: Vec<bool>,
}

impl Progressive<'_> {
    /// Estimates every view in order, each seeing the materials of all earlier ones
    /// projected into it (blended into every denoising step inside the eroded known mask),
    /// and a coarse texture generated first where a texturer is given.
    pub(super) fn run(
        &self,
        inputs: &mut [ViewInputs],
        rng: &mut Rng,
        progress: &mut dyn Progress,
    ) -> Result<(Vec<MaterialMaps>, Vec<ViewReport>), PipelineError> {
        let state_atlas = self.state_atlas;
        let state_size = state_atlas.size;
        let white = [1.0f32; 4];
        let mut st = ProgressState {
            outputs: Vec::new(),
            state: MaterialMaps {
                albedo: Image::new(state_size, state_size, white),
                rm: Image::new(state_size, state_size, white),
                bump: Image::new(state_size, state_size, white),
            },
            known_uv: vec![false; (state_size * state_size) as usize],
            coarse_uv: Image::new(state_size, state_size, white),
            update_region: vec![false; state_atlas.len()],
            grown_charts: if self.options.reference() {
                dilate(&state_atlas.chart_mask(), state_size, state_size, 3, preset::REFINED_GROW)
            } else {
                Vec::new()
            },
        };
        let mut reports = Vec::new();
        for k in 0..inputs.len() {
            reports.push(self.view(k, inputs, &mut st, rng)?);
            progress.advance(k + 1);
            cancelled(progress)?;
        }
        Ok((st.outputs, reports))
    }

    /// How far known regions are eroded so new content overlaps their rim (4 pixels at the
    /// reference's 768² views).
    fn erosion(&self) -> u32 {
        ((4 * self.estimator.view_size()) as f32 / 768.0).round().max(1.0) as u32
    }

    /// View `k`: its coarse texture (with a texturer), its estimate with the earlier views'
    /// materials blended in, the bake into the state, and the reference's update pass.
    fn view(&self, k: usize, inputs: &mut [ViewInputs], st: &mut ProgressState, rng: &mut Rng) -> Result<ViewReport, PipelineError> {
        let (options, reference) = (self.options, self.options.reference());
        let t0 = Instant::now();
        let n = inputs[k].g.len();
        let white = [1.0f32; 4];
        // The coarse texture rides along as a fourth map when there is one.
        let uv_maps: Vec<&Image> =
            if self.texturer.is_some() { vec![&st.state.albedo, &st.state.rm, &st.state.bump, &st.coarse_uv] } else { st.state.as_array().to_vec() };
        let (mut projected, known_px) = project(&uv_maps, &st.known_uv, &inputs[k].g, white);
        let regions = region_masks(&inputs[k].g, &known_px, self.best, self.state_atlas.size, k as u16, &MaskOptions::default());
        let covered: Vec<bool> = inputs[k].mask.iter().map(|&m| m > 0.0).collect();
        let masks = ViewMasks { known_px, regions, covered };
        if let Some(texturer) = self.texturer {
            let size = self.estimator.view_size();
            let known = projected.pop().unwrap_or_else(|| Image::new(size, size, white));
            let generated = self.coarse_texture(k, texturer, &inputs[k].g, &known, &masks, rng)?;
            inputs[k].image = on_white(&generated, &inputs[k].mask);
        }
        let (keep, confidence) = self.estimate_masks(&masks);
        let keep_mask: Vec<f32> = keep.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
        let known_maps = MaterialMaps { albedo: projected[0].clone(), rm: projected[1].clone(), bump: projected[2].clone() };
        let view = &inputs[k];
        let cond = ViewCondition {
            image: &view.image,
            normal: &view.normal,
            confidence: &confidence,
            known: Some((&known_maps, &keep_mask)),
            prompt: &options.prompt,
            from_prompt: self.from_prompt,
        };
        let mut view_rng = Rng::child(rng.next_u64(), k as u64);
        let maps = self.estimator.estimate(&cond, self.steps, &mut view_rng)?;
        st.outputs.push(maps);
        self.bake_state(k, inputs, st);
        let mut updated_pixels = 0;
        if reference {
            // The reference blurs the albedo state on the edges of the update regions so
            // far, then (with a texturer) re-textures and re-estimates this view's update
            // region: scripts/generate_texture_pbr_3d.py:486-520 and 556-639.
            let update_uv = texels_hit(self.state_atlas, &inputs[k].g, &masks.regions.update);
            for (acc, u) in st.update_region.iter_mut().zip(&update_uv) {
                *acc |= *u;
            }
            blur_edges(&mut st.state.albedo, &st.update_region, &st.grown_charts);
            if let Some(texturer) = self.texturer {
                let mut pass = UpdatePass { state: &mut st.state, coarse_uv: &mut st.coarse_uv, known_uv: &st.known_uv };
                updated_pixels =
                    self.update(k, texturer, &mut inputs[k], &masks.regions, &update_uv, &mut pass, &mut st.outputs[k], options.coarse_steps(), rng)?;
            }
        }
        let new_pixels = masks.regions.new.iter().filter(|&&b| b).count();
        let known_pixels = (0..n).filter(|&i| masks.covered[i] && masks.known_px[i]).count();
        Ok(ViewReport {
            azim: options.views[k].azim,
            elev: options.views[k].elev,
            new_pixels,
            known_pixels,
            updated_pixels,
            seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// View `k`'s coarse texture: generated where no earlier view textured it, `known` (the
    /// coarse texture so far, projected) kept elsewhere.
    fn coarse_texture(
        &self,
        k: usize,
        texturer: &dyn CoarseTexturer,
        g: &GBuffer,
        known: &Image,
        masks: &ViewMasks,
        rng: &mut Rng,
    ) -> Result<Image, PipelineError> {
        let (options, size, n) = (self.options, self.estimator.view_size(), g.len());
        let (keep, prompt, negative, sampling) = if options.reference() {
            // gradio_depth2image.py:129-163: new ∪ background is generated, dilated.
            let generate: Vec<bool> = (0..n).map(|i| masks.regions.new[i] || !masks.covered[i]).collect();
            let generate = dilate(&generate, size, size, preset::UNKNOWN_DILATE.0, preset::UNKNOWN_DILATE.1);
            (
                generate.iter().map(|&g| if g { 0.0 } else { 1.0 }).collect::<Vec<f32>>(),
                reference_view_prompt(&options.views[k], &options.prompt),
                preset::N_PROMPT,
                CoarseSampling::Reference { strength: preset::NEW_STRENGTH },
            )
        } else {
            // Only pixels no earlier view textured are generated; the rest keep the
            // coarse texture, eroded so new content overlaps their rim.
            let keep = erode(&masks.known_px, size, size, 3, self.erosion());
            (keep.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect(), view_prompt(&options.views[k], &options.prompt), NEGATIVE, CoarseSampling::Inpaint)
        };
        let cv = CoarseView { gbuffer: g, known, keep: &keep, prompt: &prompt, negative, sampling };
        let mut tex_rng = Rng::child(rng.next_u64(), 0xC0 + k as u64);
        texturer.texture(&cv, options.coarse_steps(), &mut tex_rng)
    }

    /// The estimator's x₀-blend mask (true = keep) and illumination confidence for a view.
    fn estimate_masks(&self, masks: &ViewMasks) -> (Vec<bool>, Vec<f32>) {
        let size = self.estimator.view_size();
        let ViewMasks { known_px, regions, covered } = masks;
        let n = covered.len();
        if self.options.reference() {
            // The released weights were trained by the reference's code, which feeds every
            // input the same masks (scripts/generate_texture_pbr_3d.py:449, 575-576 and
            // pipeline_stable_diffusion_switcher.py:1098, 1122): blend = 1 − new eroded
            // 5×5 four times, confidence = 1 − new un-eroded. The paper's per-kind
            // confidence rule is not what they saw.
            return (blend_mask(&regions.new, size, size), regions.new.iter().map(|&b| if b { 0.0 } else { 1.0 }).collect());
        }
        // Keep (x₀-blend) the background and known pixels, eroded so new content
        // overlaps the known region's rim; generate the rest.
        let keep: Vec<bool> = (0..n).map(|i| !covered[i] || known_px[i]).collect();
        // A coarse texture is generated content: it is read as generated lighting.
        let confidence = match self.estimate_kind {
            InputKind::Scanned => vec![1.0; n],
            InputKind::TextureLess if self.texturer.is_some() => (0..n).map(|i| if covered[i] && !known_px[i] { 0.0 } else { 1.0 }).collect(),
            InputKind::Albedo | InputKind::TextureLess => vec![0.0; n],
            InputKind::Generated => (0..n).map(|i| if covered[i] && !known_px[i] { 0.0 } else { 1.0 }).collect(),
        };
        (erode(&keep, size, size, 3, self.erosion()), confidence)
    }

    /// The views so far into the UV state (with the coarse texture as a fourth map).
    fn bake_state(&self, k: usize, inputs: &[ViewInputs], st: &mut ProgressState) {
        let state_size = self.state_atlas.size;
        let with_coarse = self.texturer.is_some();
        let images: Vec<Vec<&Image>> = st
            .outputs
            .iter()
            .zip(inputs.iter())
            .map(|(m, v)| if with_coarse { vec![&m.albedo, &m.rm, &m.bump, &v.image] } else { m.as_array().to_vec() })
            .collect();
        let bake_views: Vec<BakeView<'_>> = images.iter().zip(inputs.iter()).map(|(im, v)| BakeView { gbuffer: &v.g, images: im }).collect();
        let bake_options = BakeOptions { exponents: vec![1.0, 1.0, 6.0, 1.0], ..BakeOptions::default() };
        if self.options.reference() {
            // The view writes only the texels no earlier view wrote
            // (generate_texture_pbr_3d.py:460-483 back-projects its new region alone).
            let baked = bake(self.state_atlas, &bake_views[k..], &bake_options);
            let mut targets: Vec<&mut Image> = vec![&mut st.state.albedo, &mut st.state.rm, &mut st.state.bump, &mut st.coarse_uv];
            for (i, seen) in baked.known_mask().into_iter().enumerate() {
                if seen && !st.known_uv[i] {
                    for (t, m) in targets.iter_mut().zip(&baked.maps) {
                        t.pixels[i] = m.pixels[i];
                    }
                    st.known_uv[i] = true;
                }
            }
        } else {
            // Bake every view so far into the state: later views see all earlier materials.
            let baked = bake(self.state_atlas, &bake_views, &bake_options);
            st.known_uv = baked.known_mask();
            let mut it = baked.maps.into_iter();
            let white = [1.0f32; 4];
            let mut next = || it.next().unwrap_or_else(|| Image::new(state_size, state_size, white));
            st.state = MaterialMaps { albedo: next(), rm: next(), bump: next() };
            st.coarse_uv = next();
        }
    }
}

/// The progressive state an update pass rewrites.
pub(super) struct UpdatePass<'a> {
    state: &'a mut MaterialMaps,
    coarse_uv: &'a mut Image,
    known_uv: &'a [bool],
}

impl Progressive<'_> {
    /// The reference's update pass for view `k` (scripts/generate_texture_pbr_3d.py:556-639),
    /// when its update region is over [`preset::UPDATE_MIN_SHARE`] of the object: the view is
    /// re-rendered from the state, its update region (and background, dilated) re-textured by
    /// SDEdit at [`preset::UPDATE_STRENGTH`], the result estimated again with the first pass's
    /// masks, and the update texels rewritten — albedo half and half with what was there,
    /// roughness-metallic, bump and the coarse texture replaced. The view's estimate becomes
    /// the new one. Returns the update region's pixels (0: no pass).
    #[allow(clippy::too_many_arguments)]
    fn update(
        &self,
        k: usize,
        texturer: &dyn CoarseTexturer,
        view: &mut ViewInputs,
        regions: &matany_texture::RegionMasks,
        update_uv: &[bool],
        pass: &mut UpdatePass<'_>,
        output: &mut MaterialMaps,
        coarse_steps: usize,
        rng: &mut Rng,
    ) -> Result<usize, PipelineError> {
        let size = self.estimator.view_size();
        let covered: Vec<bool> = view.mask.iter().map(|&m| m > 0.0).collect();
        let update_n = regions.update.iter().filter(|&&u| u).count();
        let all_n = covered.iter().filter(|&&c| c).count();
        if update_n == 0 || update_n as f32 <= preset::UPDATE_MIN_SHARE * all_n as f32 {
            return Ok(0);
        }
        let white = [1.0f32; 4];
        let (mut projected, _) = project(&[&pass.state.albedo, &pass.state.rm, &pass.state.bump, &*pass.coarse_uv], pass.known_uv, &view.g, white);
        let current = projected.pop().unwrap_or_else(|| Image::new(size, size, white));
        let generate: Vec<bool> = (0..view.g.len()).map(|i| regions.update[i] || !covered[i]).collect();
        let keep: Vec<f32> =
            dilate(&generate, size, size, preset::UNKNOWN_DILATE.0, preset::UNKNOWN_DILATE.1).iter().map(|&g| if g { 0.0 } else { 1.0 }).collect();
        let prompt = reference_view_prompt(&self.options.views[k], &self.options.prompt);
        let cv = CoarseView {
            gbuffer: &view.g,
            known: &current,
            keep: &keep,
            prompt: &prompt,
            negative: preset::N_PROMPT,
            sampling: CoarseSampling::Reference { strength: preset::UPDATE_STRENGTH },
        };
        let mut tex_rng = Rng::child(rng.next_u64(), 0xD0 + k as u64);
        let diffused = texturer.texture(&cv, coarse_steps, &mut tex_rng)?;
        view.image = on_white(&diffused, &view.mask);
        // The first pass's masks: 1 − new blended and trusted.
        let blend: Vec<f32> = blend_mask(&regions.new, size, size).iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
        let confidence: Vec<f32> = regions.new.iter().map(|&b| if b { 0.0 } else { 1.0 }).collect();
        let known_maps = MaterialMaps { albedo: projected[0].clone(), rm: projected[1].clone(), bump: projected[2].clone() };
        let cond = ViewCondition {
            image: &view.image,
            normal: &view.normal,
            confidence: &confidence,
            known: Some((&known_maps, &blend)),
            prompt: &self.options.prompt,
            from_prompt: false,
        };
        let mut view_rng = Rng::child(rng.next_u64(), 0x100 + k as u64);
        *output = self.estimator.estimate(&cond, self.steps, &mut view_rng)?;
        let images = [&output.albedo, &output.rm, &output.bump, &view.image];
        let baked = bake(
            self.state_atlas,
            &[BakeView { gbuffer: &view.g, images: &images }],
            &BakeOptions { exponents: vec![1.0, 1.0, 6.0, 1.0], ..BakeOptions::default() },
        );
        let baked_known = baked.known_mask();
        for i in 0..update_uv.len() {
            if !(update_uv[i] && baked_known[i]) {
                continue;
            }
            let old = pass.state.albedo.pixels[i];
            let new = baked.maps[0].pixels[i];
            pass.state.albedo.pixels[i] = if pass.known_uv[i] { std::array::from_fn(|c| 0.5 * (old[c] + new[c])) } else { new };
            pass.state.rm.pixels[i] = baked.maps[1].pixels[i];
            pass.state.bump.pixels[i] = baked.maps[2].pixels[i];
            pass.coarse_uv.pixels[i] = baked.maps[3].pixels[i];
        }
        Ok(update_n)
    }
}

/// A view's colours over white outside the object (its coverage `mask`), in 8-bit steps.
pub(super) fn on_white(img: &Image, mask: &[f32]) -> Image {
    let mut out = img.clone();
    for (i, p) in out.pixels.iter_mut().enumerate() {
        let m = mask[i];
        *p = [q8(p[0] * m + (1.0 - m)), q8(p[1] * m + (1.0 - m)), q8(p[2] * m + (1.0 - m)), 1.0];
    }
    out
}

/// The atlas texels whose point view `g` sees (at a usable angle) on a pixel of `pixels`.
pub(super) fn texels_hit(atlas: &UvAtlas, g: &GBuffer, pixels: &[bool]) -> Vec<bool> {
    let w = g.width as usize;
    (0..atlas.len())
        .into_par_iter()
        .map(|i| {
            atlas.in_chart(i)
                && visibility_above(g, atlas.triangle[i], atlas.position[i], atlas.normal[i], 2.5, 0.1)
                    .is_some_and(|(px, _)| pixels[px[1] as usize * w + px[0] as usize])
        })
        .collect()
}

/// scripts/generate_texture_pbr_3d.py:498-520: `albedo` blurred (σ [`preset::ALBEDO_EDGE_SIGMA`])
/// on the edges of `region` (Pillow's FIND_EDGES of a binary mask: its texels with a
/// neighbour outside it), grown by 4 × MaxFilter(5), within `within`.
pub(super) fn blur_edges(albedo: &mut Image, region: &[bool], within: &[bool]) {
    let s = albedo.width as usize;
    let edge: Vec<bool> = (0..region.len())
        .map(|i| {
            let (x, y) = ((i % s) as i64, (i / s) as i64);
            region[i]
                && (-1..=1)
                    .flat_map(|dy| (-1..=1).map(move |dx| (x + dx, y + dy)))
                    .any(|(nx, ny)| nx >= 0 && ny >= 0 && nx < s as i64 && ny < s as i64 && !region[ny as usize * s + nx as usize])
        })
        .collect();
    let edge = dilate(&edge, s as u32, s as u32, preset::EDGE_DILATE.0, preset::EDGE_DILATE.1);
    if !edge.iter().zip(within).any(|(&e, &w)| e && w) {
        return;
    }
    let src = image::Rgba32FImage::from_fn(albedo.width, albedo.height, |x, y| image::Rgba(albedo.get(x, y)));
    let blurred = image::imageops::blur(&src, preset::ALBEDO_EDGE_SIGMA);
    for (i, p) in albedo.pixels.iter_mut().enumerate() {
        if edge[i] && within[i] {
            *p = blurred.get_pixel((i % s) as u32, (i / s) as u32).0;
        }
    }
}
