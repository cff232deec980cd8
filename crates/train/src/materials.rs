//! Procedural PBR materials by class, as solid textures: every material is a function of the
//! object-space position, so the same definition gives view images and UV maps that agree.
//!
//! A library apart from paint's (`matany_pipeline::procedural::library`) on purpose: this one
//! draws a random instance of a class per sample and defines the data the shipped compact
//! models were trained on, so it changes only with a retraining; paint's holds one calibrated
//! answer per class and moves with each calibration against real assets (ARCHITECTURE.md).

use crate::noise::{Rng, cellular, fbm, value};

/// Material classes (paper supplement: what Objaverse objects are made of).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MaterialClass {
    /// Natural wood with rings and grain.
    Wood,
    /// Wood under opaque paint.
    PaintedWood,
    /// Polished gold.
    Gold,
    /// Brushed steel (streaky roughness).
    BrushedSteel,
    /// Iron with rust patches.
    RustyIron,
    /// Copper.
    Copper,
    /// Rough stone.
    Stone,
    /// Glazed ceramic.
    Ceramic,
    /// Coloured plastic.
    Plastic,
    /// Matte rubber.
    Rubber,
    /// Woven fabric.
    Fabric,
    /// Grained leather.
    Leather,
    /// Fruit- or plant-like organic surface.
    Organic,
}

impl MaterialClass {
    /// Every class.
    pub const ALL: [MaterialClass; 13] = [
        MaterialClass::Wood,
        MaterialClass::PaintedWood,
        MaterialClass::Gold,
        MaterialClass::BrushedSteel,
        MaterialClass::RustyIron,
        MaterialClass::Copper,
        MaterialClass::Stone,
        MaterialClass::Ceramic,
        MaterialClass::Plastic,
        MaterialClass::Rubber,
        MaterialClass::Fabric,
        MaterialClass::Leather,
        MaterialClass::Organic,
    ];

    /// The words a caption uses for it.
    pub fn words(self) -> &'static str {
        match self {
            MaterialClass::Wood => "wooden",
            MaterialClass::PaintedWood => "painted wood",
            MaterialClass::Gold => "gold",
            MaterialClass::BrushedSteel => "brushed steel",
            MaterialClass::RustyIron => "rusty iron",
            MaterialClass::Copper => "copper",
            MaterialClass::Stone => "stone",
            MaterialClass::Ceramic => "ceramic",
            MaterialClass::Plastic => "plastic",
            MaterialClass::Rubber => "rubber",
            MaterialClass::Fabric => "fabric",
            MaterialClass::Leather => "leather",
            MaterialClass::Organic => "organic",
        }
    }

    /// Whether the class is a metal (for region mixing: metal parts on non-metal bodies).
    pub fn is_metal(self) -> bool {
        matches!(self, MaterialClass::Gold | MaterialClass::BrushedSteel | MaterialClass::RustyIron | MaterialClass::Copper)
    }
}

/// One instance of a class with its random parameters.
#[derive(Clone, Debug)]
pub struct ProceduralMaterial {
    /// The class.
    pub class: MaterialClass,
    seed: u32,
    /// Main linear colour.
    color: [f32; 3],
    /// Secondary colour (rings, rust, weave).
    color2: [f32; 3],
    /// Base roughness.
    roughness: f32,
    /// Pattern frequency (per unit length of the normalized object).
    freq: f32,
    /// Bump amplitude (height units).
    bump: f32,
    /// Direction of rings, brushing or weave.
    axis: [f32; 3],
}

/// The material at one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Linear albedo.
    pub albedo: [f32; 3],
    /// Perceptual roughness.
    pub roughness: f32,
    /// Metalness.
    pub metallic: f32,
    /// Height for bump mapping (any scale; gradients matter).
    pub height: f32,
}

/// HSV to display-referred RGB.
pub(crate) fn hsv_to_rgb(h: f32, s: f32, v: f32) -> [f32; 3] {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let c = v * s;
    let x = c * (1.0 - ((h6 % 2.0) - 1.0).abs());
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

/// HSV (display-referred) to linear light.
fn hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    hsv_to_rgb(h, s, v).map(matany_mesh::color::srgb_to_linear)
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    std::array::from_fn(|k| a[k] + (b[k] - a[k]) * t)
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl ProceduralMaterial {
    /// A random instance of `class`.
    pub fn random(class: MaterialClass, rng: &mut Rng) -> Self {
        let axis = {
            let v = [rng.normal(), rng.normal(), rng.normal()];
            let l = dot(v, v).sqrt().max(1e-6);
            v.map(|c| c / l)
        };
        let (color, color2, roughness, freq, bump) = match class {
            MaterialClass::Wood => (
                hsv(rng.range(0.05, 0.1), rng.range(0.45, 0.7), rng.range(0.45, 0.75)),
                hsv(rng.range(0.04, 0.08), rng.range(0.55, 0.8), rng.range(0.2, 0.4)),
                rng.range(0.55, 0.8),
                rng.range(6.0, 14.0),
                0.4,
            ),
            MaterialClass::PaintedWood => {
                (hsv(rng.unit(), rng.range(0.3, 0.8), rng.range(0.4, 0.9)), [0.3, 0.2, 0.1], rng.range(0.4, 0.65), rng.range(6.0, 12.0), 0.25)
            }
            MaterialClass::Gold => ([1.0, 0.766, 0.336], [0.9, 0.7, 0.3], rng.range(0.15, 0.35), rng.range(3.0, 8.0), 0.05),
            MaterialClass::BrushedSteel => ([0.56, 0.57, 0.58], [0.5, 0.5, 0.52], rng.range(0.3, 0.45), rng.range(40.0, 80.0), 0.05),
            MaterialClass::RustyIron => ([0.33, 0.33, 0.35], [0.35, 0.13, 0.04], rng.range(0.45, 0.6), rng.range(3.0, 7.0), 0.5),
            MaterialClass::Copper => ([0.955, 0.638, 0.538], [0.3, 0.5, 0.4], rng.range(0.2, 0.4), rng.range(3.0, 8.0), 0.05),
            MaterialClass::Stone => (
                hsv(rng.range(0.05, 0.15), rng.range(0.0, 0.2), rng.range(0.35, 0.7)),
                hsv(rng.range(0.0, 0.15), rng.range(0.0, 0.15), rng.range(0.2, 0.5)),
                rng.range(0.75, 0.95),
                rng.range(4.0, 10.0),
                0.8,
            ),
            MaterialClass::Ceramic => (hsv(rng.unit(), rng.range(0.0, 0.6), rng.range(0.6, 0.95)), [1.0; 3], rng.range(0.05, 0.2), rng.range(2.0, 5.0), 0.02),
            MaterialClass::Plastic => (hsv(rng.unit(), rng.range(0.5, 1.0), rng.range(0.4, 0.95)), [0.0; 3], rng.range(0.25, 0.5), rng.range(2.0, 5.0), 0.03),
            MaterialClass::Rubber => (hsv(rng.unit(), rng.range(0.0, 0.3), rng.range(0.05, 0.2)), [0.0; 3], rng.range(0.8, 0.95), rng.range(10.0, 25.0), 0.15),
            MaterialClass::Fabric => (
                hsv(rng.unit(), rng.range(0.2, 0.8), rng.range(0.3, 0.85)),
                hsv(rng.unit(), rng.range(0.2, 0.8), rng.range(0.2, 0.7)),
                rng.range(0.85, 1.0),
                rng.range(30.0, 60.0),
                0.3,
            ),
            MaterialClass::Leather => {
                (hsv(rng.range(0.03, 0.1), rng.range(0.4, 0.8), rng.range(0.15, 0.45)), [0.1, 0.05, 0.03], rng.range(0.5, 0.7), rng.range(15.0, 30.0), 0.4)
            }
            MaterialClass::Organic => (
                hsv(rng.range(0.0, 0.35), rng.range(0.5, 0.95), rng.range(0.4, 0.9)),
                hsv(rng.range(0.0, 0.35), rng.range(0.4, 0.9), rng.range(0.3, 0.7)),
                rng.range(0.3, 0.55),
                rng.range(2.0, 6.0),
                0.15,
            ),
        };
        ProceduralMaterial { class, seed: rng.next_u64() as u32, color, color2, roughness, freq, bump, axis }
    }

    /// The material at object-space point `p`.
    pub fn sample(&self, p: [f32; 3]) -> Sample {
        let s = self.seed;
        let f = self.freq;
        let q = p.map(|c| c * f);
        let n1 = fbm(s, q, 4);
        match self.class {
            MaterialClass::Wood | MaterialClass::PaintedWood => {
                // Rings around the axis, disturbed by noise; grain along it.
                let along = dot(p, self.axis);
                let radial = ((dot(p, p) - along * along).max(0.0)).sqrt();
                let rings = ((radial * f + 2.0 * fbm(s, p.map(|c| c * 3.0), 3)) * std::f32::consts::TAU).sin() * 0.5 + 0.5;
                let grain = value(s ^ 7, [along * 2.0, radial * f * 8.0, 0.0]);
                if self.class == MaterialClass::Wood {
                    Sample {
                        albedo: mix(self.color, self.color2, rings * 0.7 + grain * 0.3),
                        roughness: self.roughness + 0.1 * (grain - 0.5),
                        metallic: 0.0,
                        height: self.bump * (rings * 0.3 + grain * 0.7),
                    }
                } else {
                    let chip = (fbm(s ^ 11, q.map(|c| c * 2.0), 3) > 0.72) as u8 as f32;
                    Sample {
                        albedo: mix(self.color, self.color2, chip),
                        roughness: self.roughness + 0.25 * chip,
                        metallic: 0.0,
                        height: self.bump * (0.5 * grain + 0.5 * rings) - 0.2 * chip,
                    }
                }
            }
            MaterialClass::Gold | MaterialClass::Copper => {
                let tarnish = if self.class == MaterialClass::Copper { ((n1 - 0.6) * 4.0).clamp(0.0, 1.0) } else { 0.0 };
                Sample {
                    albedo: mix(mix(self.color, self.color2, 0.15 * n1), [0.25, 0.45, 0.35], tarnish),
                    roughness: self.roughness + 0.15 * (n1 - 0.5) + 0.4 * tarnish,
                    metallic: 1.0 - 0.9 * tarnish,
                    height: self.bump * n1,
                }
            }
            MaterialClass::BrushedSteel => {
                // Streaks: noise stretched along the brushing axis.
                let along = dot(p, self.axis);
                let streak = value(s, [p[0] * f - self.axis[0] * along * f, p[1] * f - self.axis[1] * along * f, p[2] * f - self.axis[2] * along * f]);
                Sample {
                    albedo: mix(self.color, self.color2, streak * 0.3),
                    roughness: self.roughness + 0.2 * (streak - 0.5),
                    metallic: 1.0,
                    height: self.bump * streak,
                }
            }
            MaterialClass::RustyIron => {
                let rust = ((fbm(s ^ 3, q, 5) - 0.45) * 5.0).clamp(0.0, 1.0);
                Sample {
                    albedo: mix(self.color, mix(self.color2, [0.5, 0.25, 0.08], n1), rust),
                    roughness: self.roughness + 0.4 * rust,
                    metallic: 1.0 - rust,
                    height: self.bump * (0.3 * n1 + 0.7 * rust),
                }
            }
            MaterialClass::Stone => {
                let cell = cellular(s, q);
                Sample {
                    albedo: mix(self.color, self.color2, (n1 * 0.7 + cell * 0.3).clamp(0.0, 1.0)),
                    roughness: self.roughness,
                    metallic: 0.0,
                    height: self.bump * (n1 * 0.6 + cell * 0.4),
                }
            }
            MaterialClass::Ceramic | MaterialClass::Plastic => {
                Sample { albedo: mix(self.color, self.color2, 0.05 * n1), roughness: self.roughness + 0.05 * (n1 - 0.5), metallic: 0.0, height: self.bump * n1 }
            }
            MaterialClass::Rubber => Sample { albedo: self.color, roughness: self.roughness, metallic: 0.0, height: self.bump * n1 },
            MaterialClass::Fabric => {
                // A weave: two perpendicular sine families.
                let u = (q[0] + q[2]) * std::f32::consts::PI;
                let v = (q[1] - q[2]) * std::f32::consts::PI;
                let weave = 0.5 + 0.25 * (u.sin() + v.sin());
                Sample {
                    albedo: mix(self.color, self.color2, (weave * 0.4 + 0.2 * n1).clamp(0.0, 1.0)),
                    roughness: self.roughness,
                    metallic: 0.0,
                    height: self.bump * weave,
                }
            }
            MaterialClass::Leather => {
                let cell = cellular(s, q);
                Sample {
                    albedo: mix(self.color, self.color2, (1.0 - cell).clamp(0.0, 1.0) * 0.3),
                    roughness: self.roughness + 0.1 * cell,
                    metallic: 0.0,
                    height: self.bump * cell,
                }
            }
            MaterialClass::Organic => {
                Sample { albedo: mix(self.color, self.color2, n1), roughness: self.roughness + 0.1 * n1, metallic: 0.0, height: self.bump * n1 }
            }
        }
        .clamped()
    }
}

impl Sample {
    fn clamped(self) -> Sample {
        Sample {
            albedo: self.albedo.map(|c| c.clamp(0.0, 1.0)),
            roughness: self.roughness.clamp(0.02, 1.0),
            metallic: self.metallic.clamp(0.0, 1.0),
            height: self.height,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_have_their_physical_character() {
        let mut rng = Rng::new(1);
        for class in MaterialClass::ALL {
            let m = ProceduralMaterial::random(class, &mut rng);
            let mut metal = 0.0;
            for i in 0..100 {
                let s = m.sample([i as f32 * 0.01 - 0.5, 0.1, 0.2]);
                assert!(s.albedo.iter().all(|c| (0.0..=1.0).contains(c)) && (0.0..=1.0).contains(&s.roughness));
                metal += s.metallic / 100.0;
            }
            match class {
                MaterialClass::Gold | MaterialClass::BrushedSteel => assert!(metal > 0.99, "{class:?}"),
                MaterialClass::Wood | MaterialClass::Plastic | MaterialClass::Fabric | MaterialClass::Stone => assert_eq!(metal, 0.0, "{class:?}"),
                _ => {}
            }
        }
    }
}
