//! Cook–Torrance microfacet BRDF with the metallic-roughness parameterization, following
//! Filament's "Physically Based Rendering in Filament" §4 (symbols as there: α = roughness²,
//! D the GGX distribution, V the height-correlated Smith visibility, F Schlick's Fresnel),
//! plus the DFG table for image-based lighting and multiple-scattering energy compensation
//! (Fdez-Agüera 2019, "A Multiple-Scattering Microfacet Model for Real-Time Image-based
//! Lighting").

use std::f32::consts::PI;
use std::sync::OnceLock;

use crate::math::{Vec3, add, dot, lerp, normalize, scale};

/// Reflectance of dielectrics at normal incidence (4 %, glTF's default IOR 1.5).
pub const DIELECTRIC_F0: f32 = 0.04;

/// GGX normal distribution: D(h) = α² / (π ((n·h)² (α² − 1) + 1)²).
#[inline]
pub fn d_ggx(n_dot_h: f32, alpha: f32) -> f32 {
    let a2 = alpha * alpha;
    let f = n_dot_h * n_dot_h * (a2 - 1.0) + 1.0;
    a2 / (PI * f * f).max(1e-20)
}

/// Height-correlated Smith visibility V = G / (4 (n·v)(n·l)):
/// V = 0.5 / (n·l √((n·v)²(1 − α²) + α²) + n·v √((n·l)²(1 − α²) + α²)).
#[inline]
pub fn v_smith_ggx_correlated(n_dot_v: f32, n_dot_l: f32, alpha: f32) -> f32 {
    let a2 = alpha * alpha;
    let gv = n_dot_l * (n_dot_v * n_dot_v * (1.0 - a2) + a2).sqrt();
    let gl = n_dot_v * (n_dot_l * n_dot_l * (1.0 - a2) + a2).sqrt();
    0.5 / (gv + gl).max(1e-20)
}

/// Schlick's Fresnel: F = F0 + (1 − F0)(1 − v·h)⁵.
#[inline]
pub fn f_schlick(v_dot_h: f32, f0: Vec3) -> Vec3 {
    let f = (1.0 - v_dot_h).clamp(0.0, 1.0).powi(5);
    f0.map(|c| c + (1.0 - c) * f)
}

/// Diffuse colour and specular F0 from the metallic-roughness parameters (glTF 2.0 Appendix B).
#[inline]
pub fn split_base_color(base: Vec3, metallic: f32) -> (Vec3, Vec3) {
    (scale(base, 1.0 - metallic), lerp([DIELECTRIC_F0; 3], base, metallic))
}

/// Perceptual roughness to α, clamped away from zero so highlights stay finite.
#[inline]
pub fn alpha(roughness: f32) -> f32 {
    let r = roughness.clamp(0.045, 1.0);
    r * r
}

/// The BRDF at one shading point, with everything that does not depend on the light
/// direction computed once.
#[derive(Clone, Copy, Debug)]
pub struct ShadingPoint {
    diffuse: Vec3,
    f0: Vec3,
    alpha: f32,
    n: Vec3,
    v: Vec3,
    n_dot_v: f32,
    /// Filament §4.7.2 energy compensation: 1 + F0 (1/E_ss − 1).
    comp: Vec3,
}

impl ShadingPoint {
    /// Prepares the BRDF for base colour, metalness and roughness at a point with unit normal
    /// `n` seen from unit direction `v`.
    pub fn new(base: Vec3, metallic: f32, roughness: f32, n: Vec3, v: Vec3) -> ShadingPoint {
        let n_dot_v = dot(n, v).max(1e-4);
        let (diffuse, f0) = split_base_color(base, metallic);
        let [a_dfg, b_dfg] = dfg(n_dot_v, roughness);
        let e_ss = (a_dfg + b_dfg).max(1e-3);
        let comp = f0.map(|c| 1.0 + c * (1.0 / e_ss - 1.0));
        ShadingPoint { diffuse, f0, alpha: alpha(roughness), n, v, n_dot_v, comp }
    }

    /// f(v, l) (n·l) for unit light direction `l`: Lambertian diffuse plus energy-compensated
    /// GGX specular.
    #[inline]
    pub fn eval(&self, l: Vec3) -> Vec3 {
        let n_dot_l = dot(self.n, l);
        if n_dot_l <= 0.0 {
            return [0.0; 3];
        }
        let h = normalize(add(self.v, l));
        let (n_dot_h, v_dot_h) = (dot(self.n, h).max(0.0), dot(self.v, h).max(0.0));
        let f = f_schlick(v_dot_h, self.f0);
        let spec = d_ggx(n_dot_h, self.alpha) * v_smith_ggx_correlated(self.n_dot_v, n_dot_l, self.alpha);
        std::array::from_fn(|k| (self.diffuse[k] / PI + spec * f[k] * self.comp[k]) * n_dot_l)
    }
}

/// The BRDF times n·l for one light direction: f(v, l) (n·l), with `n`, `v`, `l` unit and
/// pointing away from the surface (see [`ShadingPoint`] to evaluate many directions).
pub fn eval(base: Vec3, metallic: f32, roughness: f32, n: Vec3, v: Vec3, l: Vec3) -> Vec3 {
    ShadingPoint::new(base, metallic, roughness, n, v).eval(l)
}

const LUT: usize = 32;
const LUT_SAMPLES: u32 = 512;

fn hammersley(i: u32, n: u32) -> [f32; 2] {
    [i as f32 / n as f32, i.reverse_bits() as f32 * (1.0 / 4_294_967_296.0)]
}

/// Half vector sampled from the GGX distribution around +z (tangent space).
pub fn sample_ggx_half(u: [f32; 2], alpha: f32) -> Vec3 {
    let a2 = alpha * alpha;
    let phi = 2.0 * PI * u[0];
    let cos_t = ((1.0 - u[1]) / (1.0 + (a2 - 1.0) * u[1])).max(0.0).sqrt();
    let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
    [sin_t * phi.cos(), sin_t * phi.sin(), cos_t]
}

fn dfg_table() -> &'static Vec<[f32; 2]> {
    static TABLE: OnceLock<Vec<[f32; 2]>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = Vec::with_capacity(LUT * LUT);
        for j in 0..LUT {
            let roughness = (j as f32 + 0.5) / LUT as f32;
            let a = roughness * roughness;
            for i in 0..LUT {
                let n_dot_v = (i as f32 + 0.5) / LUT as f32;
                let v = [(1.0 - n_dot_v * n_dot_v).sqrt(), 0.0, n_dot_v];
                let (mut ra, mut rb) = (0.0f64, 0.0f64);
                for s in 0..LUT_SAMPLES {
                    let h = sample_ggx_half(hammersley(s, LUT_SAMPLES), a);
                    let v_dot_h = dot(v, h);
                    let l = std::array::from_fn::<f32, 3, _>(|k| 2.0 * v_dot_h * h[k] - v[k]);
                    let (n_dot_l, n_dot_h) = (l[2], h[2]);
                    if n_dot_l > 0.0 && v_dot_h > 0.0 {
                        let vis = v_smith_ggx_correlated(n_dot_v, n_dot_l, a) * n_dot_l * (v_dot_h / n_dot_h);
                        let fc = (1.0 - v_dot_h).powi(5);
                        ra += (vis * (1.0 - fc)) as f64;
                        rb += (vis * fc) as f64;
                    }
                }
                let k = 4.0 / LUT_SAMPLES as f64;
                t.push([(ra * k) as f32, (rb * k) as f32]);
            }
        }
        t
    })
}

/// The split-sum DFG terms (A, B): the directional albedo of single-scattering GGX is
/// F0·A + B (Karis 2013), tabulated over (n·v, roughness) and bilinearly interpolated.
pub fn dfg(n_dot_v: f32, roughness: f32) -> [f32; 2] {
    let t = dfg_table();
    let x = (n_dot_v.clamp(0.0, 1.0) * LUT as f32 - 0.5).clamp(0.0, (LUT - 1) as f32);
    let y = (roughness.clamp(0.0, 1.0) * LUT as f32 - 0.5).clamp(0.0, (LUT - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(LUT - 1), (y0 + 1).min(LUT - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let at = |i: usize, j: usize| t[j * LUT + i];
    std::array::from_fn(|k| {
        let a = at(x0, y0)[k] * (1.0 - fx) + at(x1, y0)[k] * fx;
        let b = at(x0, y1)[k] * (1.0 - fx) + at(x1, y1)[k] * fx;
        a * (1.0 - fy) + b * fy
    })
}

/// Image-based lighting weights (Fdez-Agüera 2019, eq. 10–15): returns (specular weight on the
/// prefiltered radiance, weight on the irradiance/π) per channel, so that
/// `L = w_spec · prefiltered + w_irr · E/π`. For a white furnace both sum to exactly 1 for any
/// lossless material.
pub fn ibl_weights(base: Vec3, metallic: f32, roughness: f32, n_dot_v: f32) -> (Vec3, Vec3) {
    let (diffuse, f0) = split_base_color(base, metallic);
    let [a, b] = dfg(n_dot_v, roughness);
    let e_ss = a + b;
    let e_ms = 1.0 - e_ss;
    let mut spec = [0.0; 3];
    let mut irr = [0.0; 3];
    for k in 0..3 {
        let fss_ess = f0[k] * a + b;
        let f_avg = f0[k] + (1.0 - f0[k]) / 21.0;
        let fms_ems = fss_ess * f_avg / (1.0 - e_ms * f_avg) * e_ms;
        let kd = diffuse[k] * (1.0 - fss_ess - fms_ems);
        spec[k] = fss_ess;
        irr[k] = fms_ems + kd;
    }
    (spec, irr)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ggx_is_normalized() {
        // ∫ D(h) (n·h) dω = 1 over the hemisphere, for several roughnesses.
        for alpha in [0.1f32, 0.3, 0.6, 1.0] {
            let n = 2000;
            let mut s = 0.0f64;
            for i in 0..n {
                let ct = (i as f64 + 0.5) / n as f64;
                s += (d_ggx(ct as f32, alpha) as f64) * ct * 2.0 * std::f64::consts::PI / n as f64;
            }
            assert!((s - 1.0).abs() < 0.02, "alpha {alpha}: {s}");
        }
    }

    #[test]
    fn dfg_matches_known_limits() {
        // Smooth surfaces reflect everything they can: A + B → 1 at normal incidence.
        let [a, b] = dfg(1.0, 0.05);
        assert!((a + b - 1.0).abs() < 0.03, "{a} {b}");
        // At α = 1 the GGX distribution is uniform (D = 1/π) and at normal incidence the
        // height-correlated G₂ = 2μ/(1 + μ), so E = ∫₀¹ μ/(1 + μ) dμ = 1 − ln 2. The table's
        // last row sits at roughness 0.984.
        let [a, b] = dfg(1.0, 1.0);
        assert!((a + b - (1.0 - std::f32::consts::LN_2)).abs() < 0.03, "{a} {b}");
    }

    #[test]
    fn direct_brdf_of_white_metal_reflects_almost_everything() {
        // ∫ f(v, l) (n·l) dω over the hemisphere for F0 = 1: with Filament's energy
        // compensation close to 1 at every roughness, never above it by more than the table's
        // error; without compensation it would drop to about 0.3 at roughness 1.
        for roughness in [0.2f32, 0.5, 1.0] {
            let v = normalize([0.6, 0.0, 0.8]);
            let (nt, np) = (256, 512);
            let mut e = 0.0f64;
            for i in 0..nt {
                let theta = (i as f32 + 0.5) / nt as f32 * PI / 2.0;
                for j in 0..np {
                    let phi = (j as f32 + 0.5) / np as f32 * 2.0 * PI;
                    let l = [theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()];
                    let f = eval([1.0; 3], 1.0, roughness, [0.0, 0.0, 1.0], v, l)[0];
                    e += (f * theta.sin()) as f64 * (PI as f64 / 2.0 / nt as f64) * (2.0 * PI as f64 / np as f64);
                }
            }
            assert!(e > 0.93 && e < 1.03, "roughness {roughness}: {e}");
        }
    }

    #[test]
    fn the_dfg_table_is_the_single_scattering_albedo_integrated_by_quadrature() {
        // The table is built by importance-sampling GGX half vectors; here the directional
        // albedo ∫ D·V·F (n·l) dω is integrated on a plain (θ, φ) grid instead, for a
        // dielectric and a white metal: F0·A + B must agree. A wrong table — A and B
        // swapped, a missing n·l, a bad sample mapping — fails this; the energy identity of
        // `ibl_weights` for lossless materials holds whatever the table says.
        // Roughness of 0.45 and up: sharper lobes need a finer grid than a test should take.
        for (i, j) in [(4usize, 28usize), (8, 14), (16, 16), (28, 20), (31, 25)] {
            let n_dot_v = (i as f32 + 0.5) / LUT as f32;
            let roughness = (j as f32 + 0.5) / LUT as f32;
            let a = roughness * roughness;
            let v = [(1.0 - n_dot_v * n_dot_v).sqrt(), 0.0, n_dot_v];
            let [ta, tb] = dfg(n_dot_v, roughness);
            for f0 in [0.04f32, 1.0] {
                let (nt, np) = (400, 400);
                let mut e = 0.0f64;
                for it in 0..nt {
                    let theta = (it as f32 + 0.5) / nt as f32 * PI / 2.0;
                    for jp in 0..np {
                        let phi = (jp as f32 + 0.5) / np as f32 * 2.0 * PI;
                        let l = [theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()];
                        let h = normalize(std::array::from_fn(|k| v[k] + l[k]));
                        let f = d_ggx(h[2].max(0.0), a) * v_smith_ggx_correlated(n_dot_v, l[2], a) * f_schlick(dot(v, h).max(0.0), [f0; 3])[0];
                        e += (f * l[2] * theta.sin()) as f64 * (PI as f64 / 2.0 / nt as f64) * (2.0 * PI as f64 / np as f64);
                    }
                }
                let table = (f0 * ta + tb) as f64;
                assert!((e - table).abs() < 0.02 + 0.03 * e, "n·v {n_dot_v} r {roughness} F0 {f0}: quadrature {e:.4}, table {table:.4}");
            }
        }
    }
}
