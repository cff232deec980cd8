//! The four kinds of input the paper handles, and telling them apart from the textures.
//!
//! Texture-less and textured meshes differ by what the materials hold. Among textured ones, an
//! albedo texture and a texture with lighting baked in differ by whether brightness follows
//! the light a surface receives: baked light makes surfaces facing the light, open to the
//! sky and out of shadow brighter. Albedo varies with the material, not with where it faces.
//! [`crate::delight::fit_light`] fits luminance to a model of the light (environment terms of
//! the normal times sky visibility, and a shadowing key light) and we call the texture lit
//! when that fit explains a large share of the variance (R²); a mesh with vertex colours and
//! no texture is tested on its vertex colours. Generated (inconsistent)
//! lighting cannot be told from real lighting by this test; the user says so with
//! `--input-kind generated`.

use matany_mesh::Mesh;

use crate::delight::{LightFit, fit_light};

/// What the input mesh carries, which decides the confidence masks (paper §3.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputKind {
    /// No appearance at all: materials come from the prompt (confidence 0).
    TextureLess,
    /// An albedo texture without lighting (confidence 0: nothing to un-light).
    Albedo,
    /// A texture with real, consistent baked lighting (confidence 1).
    Scanned,
    /// A texture with generated, partly inconsistent lighting (confidence 1 where materials
    /// are already known from earlier views, 0 where new).
    Generated,
}

impl InputKind {
    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            InputKind::TextureLess => "textureless",
            InputKind::Albedo => "albedo",
            InputKind::Scanned => "scanned",
            InputKind::Generated => "generated",
        }
    }
}

/// The detected kind and why.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Detection {
    /// The kind.
    pub kind: InputKind,
    /// One sentence for the user.
    pub reason: String,
    /// R² of luminance against the fitted light (None when there was no texture to test).
    pub lighting_r2: Option<f32>,
    /// How much of that the light's direction adds over sky visibility alone (ambient
    /// occlusion painted into an albedo has no direction).
    pub directional_r2: Option<f32>,
    /// How much more of it the light explains than its even part alone (bands 0 and 2 of the
    /// environment: shading alike on opposite sides).
    pub beyond_even_r2: Option<f32>,
}

/// Share of the luminance variance that the light's direction must explain, beyond sky
/// visibility alone, for a base-colour texture to be taken as lit. Chosen on the training
/// assets (docs/real-assets.md) for the least albedo error, not the most right calls: a
/// texture wrongly called lit loses its exact albedo to de-lighting, while a scan wrongly
/// called albedo only keeps its light (over the 28 training assets' albedo-only and scan
/// variants, mean albedo RMSE 0.080 at 0.15, 0.078 at 0.2, 0.069 at 0.33–0.35, 0.073 at 0.4).
pub const LIT_R2: f32 = 0.33;

/// [`LIT_R2`] for vertex colours, which a scanner averages over the surface around each
/// vertex: smoother than texels, so light explains more of them, lit or not. Chosen on the
/// training assets' vertex-scan and vertex-albedo variants alone (`matany eval --paint
/// --variants vertex-scan,vertex-albedo`; mean albedo RMSE over those 58): 0.1013 at 0.15
/// and 0.2, 0.1028 at 0.22–0.25, 0.1068 at 0.28–0.3, 0.1034 at 0.33 — the upper end of the
/// low. (It was 0.25 once, partly for a validation asset's sake; the validation numbers in
/// docs/real-assets.md are measured with this value, which nothing validated chose.)
pub const LIT_R2_VERTICES: f32 = 0.2;

/// How much more of a texture's luminance its light must explain than the light's even part
/// (f(n) = f(−n)) explains, for the texture to be taken as lit: an albedo made from
/// photographs darkens toward its silhouette on every side, which a key light can pass for.
/// Chosen on the training assets' albedo-only and scan variants (`matany eval --paint
/// --variants albedo-only,scan`; mean albedo RMSE over those 58): 0.0766 without it, 0.0730
/// from 0.05 to 0.15 (the ExplodingBarrel's albedo, whose shading is all even, kept as
/// given), 0.0745 at 0.18–0.25, 0.0774 at 0.3. Vertex colours are not held to it: their
/// variants were not measured for it.
pub const EVEN_MARGIN: f32 = 0.1;

/// Whether `mesh` has no appearance to keep (no base-colour texture, no vertex colours): a
/// cheap test that needs no light fit.
pub fn is_texture_less(mesh: &Mesh) -> bool {
    !mesh.materials.iter().any(|m| m.base_color_texture.is_some()) && mesh.colors.is_empty()
}

/// Detects the kind of `mesh` (normalized, with UVs when textured), with the light fitted to
/// its base colour when one was fitted.
pub fn detect(mesh: &Mesh) -> (Detection, Option<LightFit>) {
    if is_texture_less(mesh) {
        let d = Detection {
            kind: InputKind::TextureLess,
            reason: "no base-colour texture or vertex colours (flat material factors are not an appearance to keep)".into(),
            lighting_r2: None,
            directional_r2: None,
            beyond_even_r2: None,
        };
        return (d, None);
    }
    let pbr_maps = mesh.materials.iter().any(|m| m.metallic_roughness_texture.is_some() || m.normal_texture.is_some());
    if pbr_maps {
        let d = Detection {
            kind: InputKind::Albedo,
            reason: "has metallic-roughness or normal maps, so its base colour is an albedo".into(),
            lighting_r2: None,
            directional_r2: None,
            beyond_even_r2: None,
        };
        return (d, None);
    }
    let fit = fit_light(mesh);
    // The light is fitted to the base-colour textures, or to the vertex colours of a mesh
    // that has none (as scanners export them).
    let textured = mesh.materials.iter().any(|m| m.base_color_texture.is_some());
    let (appearance, threshold) = if textured { ("an albedo texture", LIT_R2) } else { ("albedo vertex colours", LIT_R2_VERTICES) };
    let r2 = fit.as_ref().map_or(0.0, |f| f.r2);
    // What only the light's direction explains, beyond sky visibility alone …
    let directional = fit.as_ref().map_or(0.0, |f| (f.r2 - f.r2_sky).max(0.0));
    // … and beyond shading alike on opposite sides: painted-in darkening toward an object's
    // silhouette all round, as albedos made from photographs carry, is even.
    let beyond_even = fit.as_ref().map_or(0.0, |f| (f.r2 - f.r2_even).max(0.0));
    let passes = |directional: f32, beyond_even: f32| directional >= threshold && (!textured || beyond_even >= EVEN_MARGIN);
    // Several textures are fitted at one brightness each (one light over several materials);
    // the same textures as they are must call it lit too. A plain albedo untouched is worth
    // more than one more scan caught: on the training assets' albedo-only and scan variants
    // (mean albedo RMSE over 58) 0.0730 fitted as given, 0.0757 at one brightness (a
    // picture frame's painted albedo taken for lit, 0.25 of error), 0.0728 asking both.
    let as_given = fit.as_ref().and_then(|f| f.as_given).map(|g| ((g.r2 - g.r2_sky).max(0.0), (g.r2 - g.r2_even).max(0.0)));
    let lit = passes(directional, beyond_even) && as_given.is_none_or(|(d, e)| passes(d, e));
    let d = if lit {
        Detection {
            kind: InputKind::Scanned,
            reason: format!(
                "directional light explains its brightness (R² = {r2:.2}, {directional:.2} of it from where surfaces face ≥ {threshold}): lighting is baked in; pass --input-kind generated if it came from a generator"
            ),
            lighting_r2: Some(r2),
            directional_r2: Some(directional),
            beyond_even_r2: fit.as_ref().map(|_| beyond_even),
        }
    } else if let Some((given, given_even)) = as_given.filter(|_| passes(directional, beyond_even)) {
        Detection {
            kind: InputKind::Albedo,
            reason: format!(
                "light explains its textures at one brightness (R² = {r2:.2}, {directional:.2} from where surfaces face) but not as they are ({given:.2} beyond sky visibility, {given_even:.2} beyond the even part): {appearance}, kept as given"
            ),
            lighting_r2: Some(r2),
            directional_r2: Some(directional),
            beyond_even_r2: Some(beyond_even),
        }
    } else if directional >= threshold {
        Detection {
            kind: InputKind::Albedo,
            reason: format!(
                "its brightness follows where surfaces face (R² = {r2:.2}, {directional:.2} beyond sky visibility) but alike on opposite sides ({beyond_even:.2} beyond that < {EVEN_MARGIN}): shading painted into {appearance}, not a light"
            ),
            lighting_r2: Some(r2),
            directional_r2: Some(directional),
            beyond_even_r2: Some(beyond_even),
        }
    } else {
        Detection {
            kind: InputKind::Albedo,
            reason: format!(
                "directional light does not explain its brightness (R² = {r2:.2}, {directional:.2} of it from where surfaces face < {threshold}): {appearance}"
            ),
            lighting_r2: Some(r2),
            directional_r2: Some(directional),
            beyond_even_r2: fit.as_ref().map(|_| beyond_even),
        }
    };
    (d, fit)
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use matany_mesh::color::linear_to_srgb;
    use matany_mesh::{Material, Texture, TextureRef};

    use super::*;

    /// A UV sphere whose base-colour texture is `texel(normal)` (equirectangular UVs).
    fn sphere(texel: impl Fn([f32; 3], u32) -> [f32; 3]) -> Mesh {
        let (w, h) = (96u32, 48u32);
        let mut m = matany_mesh::procedural::uv_sphere(24, 48, 0.45);
        let img = image::RgbaImage::from_fn(w, h, |x, y| {
            let (theta, phi) = ((y as f32 + 0.5) / h as f32 * std::f32::consts::PI, (x as f32 + 0.5) / w as f32 * std::f32::consts::TAU);
            let n = [theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin()];
            let c = texel(n, x).map(|v| (linear_to_srgb(v.clamp(0.0, 1.0)) * 255.0).round() as u8);
            image::Rgba([c[0], c[1], c[2], 255])
        });
        m.textures = vec![Texture { name: "t".into(), image: Arc::new(image::DynamicImage::ImageRgba8(img)), source: None }];
        m.materials = vec![Material { base_color_texture: Some(TextureRef::uv0(0)), ..Material::default() }];
        m
    }

    /// Stripes of two colours that ignore where the surface faces.
    fn stripes(x: u32) -> [f32; 3] {
        if (x / 6).is_multiple_of(2) { [0.6, 0.3, 0.2] } else { [0.2, 0.35, 0.5] }
    }

    #[test]
    fn a_texture_lit_from_one_side_is_a_scan_and_an_albedo_is_not() {
        let l = [0.4f32, 0.8, 0.45];
        let len = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let lit = sphere(|n, x| {
            let s = 0.25 + 0.75 * ((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / len).max(0.0);
            stripes(x).map(|c| c * s)
        });
        let (d, fit) = detect(&lit);
        assert_eq!(d.kind, InputKind::Scanned, "{}", d.reason);
        assert!(fit.is_some() && d.directional_r2.is_some_and(|r| r >= LIT_R2));
        let plain = sphere(|_, x| stripes(x));
        let (d, _) = detect(&plain);
        assert_eq!(d.kind, InputKind::Albedo, "{}", d.reason);
    }

    #[test]
    fn a_flat_textured_quad_of_one_colour_is_an_albedo() {
        // One brightness everywhere leaves nothing for a light to explain: the rounding in
        // its variance once read as R² 0.99 and the quad was de-lit as a scan.
        let mut m = Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            uv_sets: vec![vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]],
            material_ids: vec![0, 0],
            ..Mesh::default()
        };
        let img = image::RgbImage::from_pixel(1024, 1024, image::Rgb([180, 120, 60]));
        m.textures = vec![Texture { name: "flat".into(), image: Arc::new(image::DynamicImage::ImageRgb8(img)), source: None }];
        m.materials = vec![Material { base_color_texture: Some(TextureRef::uv0(0)), ..Material::default() }];
        m.normalize();
        let (d, _) = detect(&m);
        assert_eq!(d.kind, InputKind::Albedo, "{}", d.reason);
    }

    #[test]
    fn an_albedo_darkened_toward_its_silhouette_all_round_is_not_a_scan() {
        // As photographed fruit is textured: each side projected from a photograph, darker
        // where the surface turns away from the camera, on the front and the back alike.
        let painted = sphere(|n, x| stripes(x).map(|c| c * (0.3 + 0.7 * n[2].abs())));
        let (d, fit) = detect(&painted);
        assert_eq!(d.kind, InputKind::Albedo, "{}", d.reason);
        // Where surfaces face explains it well beyond sky visibility — the direction test
        // alone would call it lit — but nearly all of that the even part explains.
        let fit = fit.unwrap();
        assert!(fit.r2 - fit.r2_sky >= LIT_R2 && fit.r2 - fit.r2_even < EVEN_MARGIN, "R² {} even {} sky {}", fit.r2, fit.r2_even, fit.r2_sky);
        // Lit from one side on top of that, it is a scan again.
        let l = [0.4f32, 0.8, 0.45];
        let len = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let lit = sphere(|n, x| {
            let s = 0.25 + 0.75 * ((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / len).max(0.0);
            stripes(x).map(|c| c * (0.3 + 0.7 * n[2].abs()) * s)
        });
        assert_eq!(detect(&lit).0.kind, InputKind::Scanned, "{}", detect(&lit).0.reason);
    }

    #[test]
    fn pbr_maps_mean_albedo_and_no_texture_means_texture_less() {
        let mut with_maps = sphere(|_, x| stripes(x));
        with_maps.materials[0].normal_texture = Some(TextureRef::uv0(0));
        assert_eq!(detect(&with_maps).0.kind, InputKind::Albedo);
        assert!(detect(&with_maps).1.is_none(), "no light fit is made when maps say albedo");
        let bare = matany_mesh::procedural::uv_sphere(8, 16, 0.45);
        assert_eq!(detect(&bare).0.kind, InputKind::TextureLess);
        assert!(is_texture_less(&bare));
    }
}
