//! The inputs a user actually has, made from an asset whose maps are known: its base colour
//! alone (albedo-only), that base colour with light baked in on the asset's own UVs (a scan),
//! either of them moved into vertex colours (as scanners export), or nothing at all
//! (texture-less, to be painted from a prompt).

use std::sync::Arc;

use matany_mesh::color::luminance;
use matany_mesh::color::{Srgb8Encoder, srgb_to_linear};
use matany_mesh::math::fibonacci_sphere;
use matany_mesh::{Mesh, Texture};
use matany_render::bvh::Bvh;
use matany_render::env::Environment;
use matany_render::material::Materials;
use matany_render::math::{Vec3, dot, normalize};
use matany_texture::TexelMap;
use matany_texture::light::{FactorRaster, light_visibility, sky_visibility};

/// Which input a user has.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// The true base colour, no metallic-roughness, normal or occlusion map.
    AlbedoOnly,
    /// The albedo-only mesh painted with the prompt a user would type for it.
    AlbedoPrompt,
    /// The base colour with an environment and a key light (with shadows and sky
    /// occlusion) baked in on the asset's own UVs, as a photogrammetry scan has it.
    Scan,
    /// The base colour lit by light the de-lighter does not model, as a capture under a real
    /// sky carries it: an HDR environment whose every direction is ray-cast for occlusion
    /// (cavities see the sky above them, not a share of all of it), a sun with ray-cast
    /// shadows, a colour cast and an exposure of ×0.5 to ×2.
    ScanTraced,
    /// That traced scan's colour in vertex colours, no texture (a scanner's PLY or OBJ).
    VertexScanTraced,
    /// The scan's colour in vertex colours instead of a texture, as phone and photogrammetry
    /// scanners export meshes (PLY, OBJ): each vertex the mean of the lit base colour around it.
    VertexScan,
    /// The true base colour in vertex colours (an albedo-only mesh as a PLY carries it).
    VertexAlbedo,
    /// No texture and neutral factors: only geometry, material names and a prompt.
    TextureLess,
}

impl Variant {
    /// The name in tables and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Variant::AlbedoOnly => "albedo-only",
            Variant::AlbedoPrompt => "albedo-prompt",
            Variant::Scan => "scan",
            Variant::ScanTraced => "scan-traced",
            Variant::VertexScanTraced => "vertex-scan-traced",
            Variant::VertexScan => "vertex-scan",
            Variant::VertexAlbedo => "vertex-albedo",
            Variant::TextureLess => "texture-less",
        }
    }

    /// Parses [`Variant::name`].
    pub fn parse(s: &str) -> Option<Variant> {
        [
            Variant::AlbedoOnly,
            Variant::AlbedoPrompt,
            Variant::Scan,
            Variant::ScanTraced,
            Variant::VertexScanTraced,
            Variant::VertexScan,
            Variant::VertexAlbedo,
            Variant::TextureLess,
        ]
        .into_iter()
        .find(|v| v.name() == s)
    }
}

/// The asset with only its base colour: every other map dropped, roughness and metallic
/// factors at the neutral 0.5 / 0 (nothing a painter should read), emission off.
pub fn albedo_only(mesh: &Mesh) -> Mesh {
    let mut out = mesh.clone();
    for m in &mut out.materials {
        m.metallic_roughness_texture = None;
        m.normal_texture = None;
        m.occlusion_texture = None;
        m.emissive_texture = None;
        m.emissive_factor = [0.0; 3];
        m.metallic_factor = 0.0;
        m.roughness_factor = 0.5;
    }
    out.tangents.clear();
    out
}

/// The asset without its emission (what relit comparisons compare: the materials under light).
pub fn without_emission(mesh: &Mesh) -> Mesh {
    let mut out = mesh.clone();
    for m in &mut out.materials {
        m.emissive_texture = None;
        m.emissive_factor = [0.0; 3];
    }
    out
}

/// The constants baseline as a mesh: the input as it is — its base colour (sRGB grey 0.5 when
/// `grey`, for texture-less input), roughness 0.5, metallic 0, no normal map.
pub fn constants(input: &Mesh, grey: bool) -> Mesh {
    let mut out = albedo_only(input);
    if grey {
        out = texture_less(&out);
        let g = srgb_to_linear(0.5);
        for m in &mut out.materials {
            m.base_color_factor = [g, g, g, m.base_color_factor[3]];
        }
    }
    out
}

/// The asset with no appearance: no textures, no vertex colours, white neutral factors. The
/// material slots and their names stay (a user's file has them).
pub fn texture_less(mesh: &Mesh) -> Mesh {
    let mut out = albedo_only(mesh);
    for m in &mut out.materials {
        m.base_color_texture = None;
        m.base_color_factor = [1.0, 1.0, 1.0, m.base_color_factor[3]];
    }
    out.textures.clear();
    out.colors.clear();
    out
}

/// The light baked into a scan.
#[derive(Clone, Debug)]
pub struct ScanLight {
    /// The environment (its irradiance, times sky visibility).
    pub environment: Environment,
    /// Unit direction toward the key light (a distant light; object space, +Y up).
    pub toward_key: Vec3,
    /// Share of the key light in the mean shading, in [0, 1].
    pub key_share: f32,
    /// The shading factor of the brightest orientation in the open (no occlusion, no
    /// shadow): a scan exposed so that what faces the light shows about its true colour.
    pub exposure: f32,
}

impl ScanLight {
    /// The unnormalised shading at a point with normal `n` that sees `sky` of the sky and
    /// `key` of the key light: the environment's irradiance over its mean luminance on the
    /// sphere (`env_mean`) with weight 1 − key_share, the key light's max(0, n·l) over its
    /// mean 1/4 with weight key_share.
    fn raw(&self, n: Vec3, sky: f32, key: f32, env_mean: f32) -> Vec3 {
        let e = self.environment.irradiance(n);
        let direct = 4.0 * key * dot(n, self.toward_key).max(0.0);
        e.map(|c| (1.0 - self.key_share) * sky * c / env_mean.max(1e-6) + self.key_share * direct)
    }

    /// (mean environment luminance, peak luminance of the raw shading over open
    /// orientations): what [`ScanLight::factor`] divides by.
    fn normalisation(&self) -> (f32, f32) {
        let env_mean = mean_irradiance(&self.environment);
        let peak = fibonacci_sphere(2048).map(|n| luminance(self.raw(n, 1.0, 1.0, env_mean))).fold(0.0f32, f32::max);
        (env_mean, peak.max(1e-6))
    }

    /// The shading factor (linear RGB multiplier of the albedo), scaled so that its peak
    /// luminance over open orientations is `exposure`.
    fn factor(&self, n: Vec3, sky: f32, key: f32, (env_mean, peak): (f32, f32)) -> Vec3 {
        self.raw(n, sky, key, env_mean).map(|c| c * self.exposure / peak)
    }
}

/// Mean luminance of `env`'s irradiance over the sphere of normals.
fn mean_irradiance(env: &Environment) -> f32 {
    let n = 512;
    fibonacci_sphere(n).map(|d| luminance(env.irradiance(d))).sum::<f32>() / n as f32
}

/// Texels the light is computed at per side, at most: light varies slowly except at shadow
/// edges, and each texel costs `SKY_RAYS` rays.
const LIGHT_SIZE: u32 = 512;
/// Rays per texel for sky visibility.
const SKY_RAYS: u32 = 16;

/// The albedo-only asset with `light` baked into each base-colour texture on the asset's own
/// UVs: texel = albedo × shading (linear light), clipped to the 8-bit range as a texture
/// stores it. Texels no triangle maps keep the albedo. Materials without a base-colour
/// texture stay unlit (there is nothing of theirs to bake into).
pub fn scan(mesh: &Mesh, light: &ScanLight) -> Mesh {
    let norm = light.normalisation();
    let toward = normalize(light.toward_key);
    bake(mesh, &|bvh, points, eps| {
        let sky = sky_visibility(bvh, points, SKY_RAYS, eps);
        let key = light_visibility(bvh, points, toward, eps);
        points.iter().enumerate().map(|(i, p)| p.map(|p| light.factor(p.normal, sky[i], key[i], norm))).collect()
    })
}

/// Light the de-lighter does not model (`Variant::ScanTraced`).
#[derive(Clone, Debug)]
pub struct TracedLight {
    /// The environment, every direction of it ray-cast.
    pub environment: Environment,
    /// Unit direction toward the sun (object space, +Y up).
    pub toward_sun: Vec3,
    /// The sun's share of the open shading where it shines straight on, in [0, 1).
    pub sun_share: f32,
    /// A colour cast on all of it (linear RGB multiplier, luminance about 1).
    pub cast: Vec3,
    /// The shading factor of the brightest open orientation.
    pub exposure: f32,
}

/// Rays per texel for the traced sky: each carries the environment's radiance, so it needs
/// more than visibility alone.
const TRACED_RAYS: u32 = 64;

/// The albedo-only asset lit by `light` on its own UVs, texel = albedo × shading, clipped to
/// 8 bits: the environment integrated over each texel's open directions (Monte Carlo,
/// cosine-weighted) plus the sun where it is not shadowed, normalised so that the brightest
/// open orientation has shading `exposure`.
pub fn traced_scan(mesh: &Mesh, light: &TracedLight) -> Mesh {
    let env = &light.environment;
    let sun = normalize(light.toward_sun);
    // Open irradiance over π and its mean over normals, from the environment's own SH.
    let open_sky = |n: Vec3| env.irradiance(n).map(|c| c / std::f32::consts::PI);
    let sky_mean = fibonacci_sphere(512).map(|n| luminance(open_sky(n))).sum::<f32>() / 512.0;
    let shading = |sky: Vec3, n: Vec3, vis: f32| -> Vec3 {
        let direct = vis * dot(n, sun).max(0.0);
        std::array::from_fn(|k| light.cast[k] * ((1.0 - light.sun_share) * sky[k] / sky_mean.max(1e-6) + light.sun_share * 4.0 * direct))
    };
    let peak = fibonacci_sphere(2048).map(|n| luminance(shading(open_sky(n), n, 1.0))).fold(0.0f32, f32::max).max(1e-6);
    bake(mesh, &|bvh, points, eps| {
        let sky = matany_texture::light::sky_light(bvh, points, TRACED_RAYS, eps, &|d| env.background(d));
        let vis = light_visibility(bvh, points, sun, eps);
        points.iter().enumerate().map(|(i, p)| p.map(|p| shading(sky[i], p.normal, vis[i]).map(|c| c * light.exposure / peak))).collect()
    })
}

/// Per texel of a light raster, the linear shading factor (given the mesh's BVH, the texels'
/// surface points and the rays' offset from the surface).
type Shading<'a> = dyn Fn(&Bvh, &[Option<matany_texture::SurfacePoint>], f32) -> Vec<Option<Vec3>> + 'a;

/// The albedo-only asset with each base-colour texture multiplied by `shading` of its
/// texels (on a light raster of at most [`LIGHT_SIZE`] per side).
fn bake(mesh: &Mesh, shading: &Shading<'_>) -> Mesh {
    let mut out = albedo_only(mesh);
    let bvh = Bvh::new(&mesh.positions, &mesh.triangles);
    let eps = mesh.bounds().map_or(1e-4, |b| matany_render::math::length(b.extent()) * 2e-4);
    let used: std::collections::BTreeSet<usize> = mesh.materials.iter().filter_map(|m| m.base_color_texture.map(|r| r.texture)).collect();
    for t in used {
        let Some(tex) = mesh.textures.get(t) else { continue };
        let (w, h) = (tex.image.width().max(1), tex.image.height().max(1));
        let scale = (LIGHT_SIZE as f32 / w.max(h) as f32).min(1.0);
        let (lw, lh) = (((w as f32 * scale).round() as u32).max(1), ((h as f32 * scale).round() as u32).max(1));
        let map = TexelMap::base_color(mesh, t, lw, lh);
        let factor = shading(&bvh, &map.points, eps);
        let raster = FactorRaster { width: lw, height: lh, factor };
        let lit = raster.modulate(&tex.image, &|c, f| std::array::from_fn(|k| c[k] * f[k]));
        out.textures[t] = Texture { name: format!("{} (lit)", tex.name), image: Arc::new(lit), source: None };
    }
    out
}

/// `lit`'s base colour moved into vertex colours: each vertex takes the mean base colour
/// over its corner of every triangle around it (the corner itself and a point a third of the
/// way to each triangle's centre), in 8 bits, and the textures go.
pub fn into_vertex_colours(lit: &Mesh) -> Mesh {
    let materials = Materials::new(lit);
    let mut sums = vec![[0.0f64; 4]; lit.positions.len()];
    for (t, tri) in lit.triangles.iter().enumerate() {
        for (corner, &v) in tri.iter().enumerate() {
            let n = lit.normals.get(v as usize).copied().unwrap_or([0.0, 1.0, 0.0]);
            let mut at_corner = [0.0; 3];
            at_corner[corner] = 1.0;
            let inward: [f32; 3] = std::array::from_fn(|k| if k == corner { 7.0 / 9.0 } else { 1.0 / 9.0 });
            for b in [at_corner, inward] {
                let c = materials.surface(t as u32, b, n).base_color;
                let s = &mut sums[v as usize];
                for k in 0..3 {
                    s[k] += c[k] as f64;
                }
                s[3] += 1.0;
            }
        }
    }
    let mut out = lit.clone();
    // Stored as 8-bit sRGB, as PLY and OBJ files carry vertex colours.
    let encoder = Srgb8Encoder::default();
    let eight_bit = |c: f64| srgb_to_linear(encoder.encode(c as f32) as f32 / 255.0);
    out.colors =
        sums.iter().map(|s| if s[3] > 0.0 { [eight_bit(s[0] / s[3]), eight_bit(s[1] / s[3]), eight_bit(s[2] / s[3]), 1.0] } else { [1.0; 4] }).collect();
    for m in &mut out.materials {
        m.base_color_texture = None;
        m.base_color_factor = [1.0, 1.0, 1.0, m.base_color_factor[3]];
    }
    out.textures.clear();
    out
}

#[cfg(test)]
mod tests {
    use matany_mesh::color::linear_to_srgb;

    use super::*;

    #[test]
    fn the_shading_factor_peaks_at_the_exposure_over_open_orientations() {
        let light =
            ScanLight { environment: Environment::uniform([0.3, 0.5, 0.9], 2.0), toward_key: normalize([0.3, 0.8, 0.2]), key_share: 0.6, exposure: 0.9 };
        let norm = light.normalisation();
        let peak = fibonacci_sphere(20_000).map(|n| luminance(light.factor(n, 1.0, 1.0, norm))).fold(0.0f32, f32::max);
        assert!((peak - 0.9).abs() < 0.005, "peak {peak}");
        // Straight at the key light the shading is the peak; away from it only the
        // environment's share remains: (1 − 0.6)/(0.4 + 0.6·4) of the peak.
        let away = luminance(light.factor(scale_neg(light.toward_key), 1.0, 1.0, norm));
        assert!((away - 0.9 * 0.4 / 2.8).abs() < 0.005, "away {away}");
    }

    #[test]
    fn a_traced_scan_of_a_convex_mesh_under_a_uniform_sky_is_the_albedo_times_the_exposure() {
        // A sphere textured in one grey: nothing occludes it, so a uniform sky lights every
        // texel alike, and the sun brightens the side that faces it.
        let mut mesh = matany_mesh::procedural::uv_sphere(24, 48, 0.5);
        let img = image::RgbaImage::from_pixel(64, 32, image::Rgba([128, 128, 128, 255]));
        mesh.textures = vec![Texture { name: "grey".into(), image: Arc::new(image::DynamicImage::ImageRgba8(img)), source: None }];
        mesh.materials = vec![matany_mesh::Material { base_color_texture: Some(matany_mesh::TextureRef::uv0(0)), ..Default::default() }];
        let albedo = srgb_to_linear(128.0 / 255.0);
        let texel = |m: &Mesh, x: u32, y: u32| srgb_to_linear(m.textures[0].image.to_rgba8().get_pixel(x, y).0[0] as f32 / 255.0);
        let sky = |sun_share: f32| TracedLight {
            environment: Environment::uniform([0.4, 0.4, 0.4], 1.0),
            toward_sun: [0.0, 1.0, 0.0],
            sun_share,
            cast: [1.0; 3],
            exposure: 1.5,
        };
        let lit = traced_scan(&mesh, &sky(0.0));
        for (x, y) in [(5, 16), (40, 10), (20, 25)] {
            assert!((texel(&lit, x, y) - albedo * 1.5).abs() < 0.01, "texel ({x}, {y}): {} vs {}", texel(&lit, x, y), albedo * 1.5);
        }
        // With a sun overhead: the top (v near 0 in the sphere's UVs) brighter than the bottom.
        let sunny = traced_scan(&mesh, &sky(0.6));
        assert!(texel(&sunny, 10, 2) > 2.0 * texel(&sunny, 10, 29), "top {} bottom {}", texel(&sunny, 10, 2), texel(&sunny, 10, 29));
    }

    #[test]
    fn a_scan_lit_by_light_the_de_lighter_does_not_model_is_de_lit_toward_its_albedo() {
        // The barrel (staves under raised hoops) in a two-colour checker, lit by a sky that
        // is bright at the zenith and dark below the horizon, every direction ray-cast, and a
        // sun with shadows: not the de-lighter's nine SH terms times a scalar sky visibility.
        let barrel = matany_mesh::procedural::barrel();
        let options = matany_mesh::uv::UnwrapOptions::for_mesh(256, barrel.triangle_count());
        let mut mesh = matany_mesh::uv::unwrap(&barrel, &options, &|_, _, _| true).unwrap().0;
        let img =
            image::RgbaImage::from_fn(
                128,
                128,
                |x, y| if (x / 16 + y / 16) % 2 == 0 { image::Rgba([190, 120, 70, 255]) } else { image::Rgba([90, 110, 150, 255]) },
            );
        mesh.textures = vec![Texture { name: "checker".into(), image: Arc::new(image::DynamicImage::ImageRgba8(img)), source: None }];
        for m in &mut mesh.materials {
            m.base_color_texture = Some(matany_mesh::TextureRef::uv0(0));
        }
        mesh.normalize();
        let (w, h) = (64u32, 32u32);
        let sky: Vec<Vec3> = (0..w * h)
            .map(|i| {
                let d = matany_render::env::uv_to_direction(((i % w) as f32 + 0.5) / w as f32, ((i / w) as f32 + 0.5) / h as f32);
                if d[1] < 0.0 { [0.05, 0.04, 0.03] } else { [0.4 + 0.6 * d[1], 0.45 + 0.6 * d[1], 0.5 + 0.6 * d[1]] }
            })
            .collect();
        let environment = Environment::from_map(matany_render::env::EquirectMap::new(w, h, sky).unwrap(), 1.0);
        let light = TracedLight { environment, toward_sun: normalize([0.5, 0.6, 0.4]), sun_share: 0.5, cast: [1.0; 3], exposure: 0.9 };
        let lit = traced_scan(&mesh, &light);
        let (delit, fit) = matany_pipeline::delight::fit_and_delight(&lit).unwrap();
        assert!(fit.toward_key.is_some(), "the sun is found");
        // Linear-light RMSE against the true albedo over the texels the mesh maps, the de-lit
        // texture's overall scale divided out (a scan's exposure is not knowable).
        let map = TexelMap::base_color(&mesh, 0, 128, 128);
        let texels =
            |m: &Mesh| m.textures[0].image.to_rgba8().pixels().map(|p| [0, 1, 2].map(|k| srgb_to_linear(p.0[k] as f32 / 255.0))).collect::<Vec<Vec3>>();
        let (truth, lit_t, delit_t) = (texels(&mesh), texels(&lit), texels(&delit));
        let mapped: Vec<usize> = (0..map.points.len()).filter(|&i| map.points[i].is_some()).collect();
        let rmse = |est: &[Vec3]| {
            let scale = mapped.iter().map(|&i| luminance(truth[i])).sum::<f32>() / mapped.iter().map(|&i| luminance(est[i]).max(1e-6)).sum::<f32>();
            (mapped.iter().map(|&i| (0..3).map(|k| (est[i][k] * scale - truth[i][k]).powi(2)).sum::<f32>()).sum::<f32>() / (3 * mapped.len()) as f32).sqrt()
        };
        // The stated error: at least 40 % of the lit texture's removed (measured 0.123 against
        // 0.248; the rest is mostly the ray-cast occlusion under the hoops, which the fit's
        // scalar sky visibility and nine terms cannot follow, the issue-37 gap).
        let (before, after) = (rmse(&lit_t), rmse(&delit_t));
        assert!(after < 0.6 * before && after < 0.15, "de-lit {after} against the lit texture's {before}");
    }

    fn scale_neg(v: Vec3) -> Vec3 {
        v.map(|c| -c)
    }

    #[test]
    fn vertex_colours_take_the_base_colour_around_each_vertex_in_eight_bits() {
        // A quad textured left half red, right half blue (u from 0.1 to 0.9 along x, away
        // from the texture's wrapping edge), tinted by its factor.
        let mut mesh = Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            normals: vec![[0.0, 0.0, 1.0]; 4],
            uv_sets: vec![vec![[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            material_ids: vec![0, 0],
            ..Mesh::default()
        };
        let img = image::RgbaImage::from_fn(64, 64, |x, _| if x < 32 { image::Rgba([200, 40, 40, 255]) } else { image::Rgba([40, 40, 200, 255]) });
        mesh.textures = vec![Texture { name: "t".into(), image: Arc::new(image::DynamicImage::ImageRgba8(img)), source: None }];
        mesh.materials = vec![matany_mesh::Material {
            base_color_texture: Some(matany_mesh::TextureRef::uv0(0)),
            base_color_factor: [0.5, 1.0, 1.0, 1.0],
            ..Default::default()
        }];
        let out = into_vertex_colours(&mesh);
        assert!(out.textures.is_empty() && out.materials[0].base_color_texture.is_none() && out.materials[0].base_color_factor == [1.0; 4]);
        let eight_bit = |srgb: f32| (0..=255).any(|q| (srgb - q as f32 / 255.0).abs() < 1e-4);
        for (v, c) in out.colors.iter().enumerate() {
            // Every sample around a vertex lies on its side of the quad: one colour, the
            // factor applied in linear light.
            let red = mesh.positions[v][0] < 0.5;
            let texel = if red { [200.0f32, 40.0, 40.0] } else { [40.0, 40.0, 200.0] }.map(|t| srgb_to_linear(t / 255.0));
            let want = [0.5 * texel[0], texel[1], texel[2]];
            for k in 0..3 {
                assert!((c[k] - want[k]).abs() < 0.004, "vertex {v} channel {k}: {} vs {}", c[k], want[k]);
                assert!(eight_bit(linear_to_srgb(c[k])), "vertex {v} is stored in 8 bits");
            }
        }
    }
}
