//! Procedural objects: primitives, lathed and extruded shapes, displaced shapes, unions and
//! multi-part objects, each part a material slot, each object with a caption.

use std::f32::consts::{PI, TAU};

use matany_mesh::{Material, Mesh};

use crate::materials::{MaterialClass, ProceduralMaterial};
use crate::noise::{Rng, fbm};

/// Accumulates parts into one mesh.
#[derive(Default)]
struct Builder {
    mesh: Mesh,
}

impl Builder {
    fn add(&mut self, positions: Vec<[f32; 3]>, triangles: Vec<[u32; 3]>, part: u32) {
        let base = self.mesh.positions.len() as u32;
        self.mesh.positions.extend(positions);
        self.mesh.material_ids.extend(std::iter::repeat_n(part, triangles.len()));
        self.mesh.triangles.extend(triangles.into_iter().map(|t| t.map(|v| v + base)));
    }

    /// A surface of revolution: `profile` is (radius, height) from bottom to top, closed at
    /// the ends when the radius there is not zero.
    fn lathe(&mut self, centre: [f32; 3], profile: &[(f32, f32)], segments: u32, part: u32) {
        let mut pos = Vec::new();
        let mut tri = Vec::new();
        let rows = profile.len() as u32;
        for &(r, h) in profile {
            for s in 0..segments {
                let a = TAU * s as f32 / segments as f32;
                pos.push([centre[0] + r * a.cos(), centre[1] + h, centre[2] + r * a.sin()]);
            }
        }
        for i in 0..rows - 1 {
            for s in 0..segments {
                let (a, b) = (i * segments + s, i * segments + (s + 1) % segments);
                let (c, d) = (a + segments, b + segments);
                tri.push([a, c, b]);
                tri.push([b, c, d]);
            }
        }
        // Caps.
        for (row, up) in [(0u32, false), (rows - 1, true)] {
            let (r, h) = profile[row as usize];
            if r <= 1e-6 {
                continue;
            }
            let centre_index = pos.len() as u32;
            pos.push([centre[0], centre[1] + h, centre[2]]);
            for s in 0..segments {
                let (a, b) = (row * segments + s, row * segments + (s + 1) % segments);
                tri.push(if up { [centre_index, b, a] } else { [centre_index, a, b] });
            }
        }
        self.add(pos, tri, part);
    }

    fn cylinder(&mut self, c: [f32; 3], r: f32, h: f32, part: u32) {
        self.lathe([c[0], c[1] - h / 2.0, c[2]], &[(r, 0.0), (r, h)], 32, part);
    }

    fn sphere(&mut self, c: [f32; 3], r: f32, part: u32) {
        let profile: Vec<(f32, f32)> = (0..=16)
            .map(|i| {
                let t = PI * i as f32 / 16.0;
                (r * t.sin(), -r * t.cos())
            })
            .collect();
        self.lathe(c, &profile, 32, part);
    }

    fn cuboid(&mut self, c: [f32; 3], size: [f32; 3], part: u32) {
        let h = size.map(|s| s / 2.0);
        let mut pos = Vec::new();
        let mut tri = Vec::new();
        // Each face its own four vertices (flat shading).
        let faces: [([f32; 3], [f32; 3], [f32; 3]); 6] = [
            ([1., 0., 0.], [0., 1., 0.], [0., 0., 1.]),
            ([-1., 0., 0.], [0., 0., 1.], [0., 1., 0.]),
            ([0., 1., 0.], [0., 0., 1.], [1., 0., 0.]),
            ([0., -1., 0.], [1., 0., 0.], [0., 0., 1.]),
            ([0., 0., 1.], [1., 0., 0.], [0., 1., 0.]),
            ([0., 0., -1.], [0., 1., 0.], [1., 0., 0.]),
        ];
        for (n, u, v) in faces {
            let b = pos.len() as u32;
            for (su, sv) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                pos.push(std::array::from_fn(|k| c[k] + h[k] * (n[k] + su * u[k] + sv * v[k])));
            }
            tri.push([b, b + 1, b + 2]);
            tri.push([b, b + 2, b + 3]);
        }
        self.add(pos, tri, part);
    }

    fn torus(&mut self, c: [f32; 3], big: f32, small: f32, part: u32) {
        let (n, m) = (32u32, 12u32);
        let mut pos = Vec::new();
        let mut tri = Vec::new();
        for i in 0..n {
            let a = TAU * i as f32 / n as f32;
            for j in 0..m {
                let b = TAU * j as f32 / m as f32;
                let r = big + small * b.cos();
                pos.push([c[0] + r * a.cos(), c[1] + small * b.sin(), c[2] + r * a.sin()]);
            }
        }
        for i in 0..n {
            for j in 0..m {
                let (a, b) = (i * m + j, i * m + (j + 1) % m);
                let (cc, d) = (((i + 1) % n) * m + j, ((i + 1) % n) * m + (j + 1) % m);
                tri.push([a, b, cc]);
                tri.push([b, d, cc]);
            }
        }
        self.add(pos, tri, part);
    }

    /// A prism over a star polygon.
    fn star_prism(&mut self, c: [f32; 3], points: u32, r_out: f32, r_in: f32, h: f32, part: u32) {
        let n = points * 2;
        let ring: Vec<[f32; 2]> = (0..n)
            .map(|i| {
                let a = TAU * i as f32 / n as f32;
                let r = if i % 2 == 0 { r_out } else { r_in };
                [r * a.cos(), r * a.sin()]
            })
            .collect();
        let mut pos = Vec::new();
        let mut tri = Vec::new();
        for &y in &[-h / 2.0, h / 2.0] {
            for p in &ring {
                pos.push([c[0] + p[0], c[1] + y, c[2] + p[1]]);
            }
        }
        for i in 0..n {
            let (a, b) = (i, (i + 1) % n);
            tri.push([a, a + n, b]);
            tri.push([b, a + n, b + n]);
        }
        let (bot, top) = (pos.len() as u32, pos.len() as u32 + 1);
        pos.push([c[0], c[1] - h / 2.0, c[2]]);
        pos.push([c[0], c[1] + h / 2.0, c[2]]);
        for i in 0..n {
            let (a, b) = (i, (i + 1) % n);
            tri.push([bot, a, b]);
            tri.push([top, b + n, a + n]);
        }
        self.add(pos, tri, part);
    }
}

/// The kinds of procedural object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObjectKind {
    /// Wooden staves and metal hoops.
    Barrel,
    /// A top on four legs.
    Table,
    /// A cup with a handle.
    Mug,
    /// Base, pole and shade.
    Lamp,
    /// A lathed bottle with a cap.
    Bottle,
    /// A lathed vase.
    Vase,
    /// A noisy displaced rock.
    Rock,
    /// A star-shaped extrusion.
    Star,
    /// A union of random primitives.
    Assembly,
}

impl ObjectKind {
    /// Every kind.
    pub const ALL: [ObjectKind; 9] = [
        ObjectKind::Barrel,
        ObjectKind::Table,
        ObjectKind::Mug,
        ObjectKind::Lamp,
        ObjectKind::Bottle,
        ObjectKind::Vase,
        ObjectKind::Rock,
        ObjectKind::Star,
        ObjectKind::Assembly,
    ];

    fn name(self) -> &'static str {
        match self {
            ObjectKind::Barrel => "barrel",
            ObjectKind::Table => "table",
            ObjectKind::Mug => "mug",
            ObjectKind::Lamp => "lamp",
            ObjectKind::Bottle => "bottle",
            ObjectKind::Vase => "vase",
            ObjectKind::Rock => "rock",
            ObjectKind::Star => "star",
            ObjectKind::Assembly => "object",
        }
    }
}

/// A generated object: geometry (material id per part), its materials and a caption.
pub struct SyntheticObject {
    /// The mesh (normalized, unit box, no UVs yet).
    pub mesh: Mesh,
    /// One procedural material per part.
    pub materials: Vec<ProceduralMaterial>,
    /// "a wooden barrel with rusty iron bands".
    pub caption: String,
}

fn pick(rng: &mut Rng, from: &[MaterialClass]) -> MaterialClass {
    from[rng.below(from.len())]
}

const METALS: [MaterialClass; 4] = [MaterialClass::Gold, MaterialClass::BrushedSteel, MaterialClass::RustyIron, MaterialClass::Copper];

/// The dielectric classes.
const DIELECTRICS: [MaterialClass; 9] = [
    MaterialClass::Wood,
    MaterialClass::PaintedWood,
    MaterialClass::Stone,
    MaterialClass::Ceramic,
    MaterialClass::Plastic,
    MaterialClass::Rubber,
    MaterialClass::Fabric,
    MaterialClass::Leather,
    MaterialClass::Organic,
];

/// A class where any would do, drawn as real asset libraries have them: mostly dielectric,
/// metal one time in `1 / metal` (real libraries' texels are a few per cent metal; objects
/// with any metal part, about one in five).
fn any_class(rng: &mut Rng, metal: f32) -> MaterialClass {
    if rng.unit() < metal { pick(rng, &METALS) } else { pick(rng, &DIELECTRICS) }
}

/// Generates object number `index` of a dataset with `seed`.
pub fn generate(seed: u64, index: u64) -> SyntheticObject {
    let mut rng = Rng::child(seed, index);
    let kind = ObjectKind::ALL[rng.below(ObjectKind::ALL.len())];
    let mut b = Builder::default();
    let (classes, part_name): (Vec<MaterialClass>, &str) = match kind {
        ObjectKind::Barrel => {
            let m = matany_mesh::procedural::barrel();
            b.mesh = Mesh { positions: m.positions, triangles: m.triangles, material_ids: m.material_ids, ..Mesh::default() };
            (vec![pick(&mut rng, &[MaterialClass::Wood, MaterialClass::PaintedWood]), pick(&mut rng, &METALS)], "bands")
        }
        ObjectKind::Table => {
            let (w, d, h) = (rng.range(0.8, 1.0), rng.range(0.5, 0.9), rng.range(0.5, 0.8));
            b.cuboid([0.0, h, 0.0], [w, 0.06, d], 0);
            for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                b.cylinder([sx * (w / 2.0 - 0.06), h / 2.0, sz * (d / 2.0 - 0.06)], 0.03, h, 1);
            }
            (
                vec![
                    pick(&mut rng, &[MaterialClass::Wood, MaterialClass::PaintedWood, MaterialClass::Stone, MaterialClass::Plastic]),
                    pick(&mut rng, &[MaterialClass::Wood, MaterialClass::BrushedSteel, MaterialClass::RustyIron]),
                ],
                "legs",
            )
        }
        ObjectKind::Mug => {
            let r = rng.range(0.25, 0.35);
            b.lathe([0.0; 3], &[(0.0, 0.0), (r, 0.0), (r, 0.7), (r * 0.9, 0.7), (r * 0.9, 0.08), (0.0, 0.08)], 32, 0);
            b.torus([r + 0.08, 0.35, 0.0], 0.14, 0.03, 1);
            let c = pick(&mut rng, &[MaterialClass::Ceramic, MaterialClass::Ceramic, MaterialClass::Plastic, MaterialClass::Copper, MaterialClass::Stone]);
            (vec![c, if rng.unit() < 0.8 { c } else { pick(&mut rng, &METALS) }], "handle")
        }
        ObjectKind::Lamp => {
            b.cylinder([0.0, 0.03, 0.0], rng.range(0.15, 0.25), 0.06, 0);
            b.cylinder([0.0, 0.45, 0.0], 0.02, 0.8, 0);
            b.lathe([0.0, 0.7, 0.0], &[(0.28, 0.0), (0.14, 0.3)], 32, 1);
            (
                vec![
                    if rng.unit() < 0.5 {
                        pick(&mut rng, &METALS)
                    } else {
                        pick(&mut rng, &[MaterialClass::Wood, MaterialClass::Plastic, MaterialClass::Ceramic])
                    },
                    pick(&mut rng, &[MaterialClass::Fabric, MaterialClass::Plastic, MaterialClass::Ceramic]),
                ],
                "shade",
            )
        }
        ObjectKind::Bottle => {
            let r = rng.range(0.15, 0.25);
            b.lathe([0.0; 3], &[(0.0, 0.0), (r, 0.0), (r, 0.55), (r * 0.4, 0.75), (r * 0.35, 0.85), (0.0, 0.85)], 32, 0);
            b.cylinder([0.0, 0.9, 0.0], r * 0.4, 0.1, 1);
            (
                vec![
                    pick(&mut rng, &[MaterialClass::Ceramic, MaterialClass::Plastic, MaterialClass::Organic]),
                    pick(&mut rng, &[MaterialClass::Gold, MaterialClass::BrushedSteel, MaterialClass::Plastic, MaterialClass::Rubber]),
                ],
                "cap",
            )
        }
        ObjectKind::Vase => {
            let profile: Vec<(f32, f32)> = (0..12)
                .map(|i| {
                    let t = i as f32 / 11.0;
                    (0.12 + 0.18 * (PI * t * 1.3).sin().abs() + 0.04 * (6.0 * t).sin(), t)
                })
                .collect();
            b.lathe([0.0; 3], &profile, 32, 0);
            (vec![pick(&mut rng, &[MaterialClass::Ceramic, MaterialClass::Ceramic, MaterialClass::Stone, MaterialClass::Organic, MaterialClass::Copper])], "")
        }
        ObjectKind::Rock => {
            b.sphere([0.0; 3], 0.5, 0);
            let s = rng.next_u64() as u32;
            let amp = rng.range(0.1, 0.25);
            for p in &mut b.mesh.positions {
                let n = fbm(s, p.map(|c| c * 3.0), 4) - 0.5;
                let l = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt().max(1e-6);
                *p = p.map(|c| c * (1.0 + amp * n / l * 2.0));
            }
            (vec![pick(&mut rng, &[MaterialClass::Stone, MaterialClass::Stone, MaterialClass::Organic, MaterialClass::Stone, MaterialClass::RustyIron])], "")
        }
        ObjectKind::Star => {
            b.star_prism([0.0; 3], 4 + rng.below(4) as u32, 0.5, rng.range(0.2, 0.35), rng.range(0.1, 0.3), 0);
            (vec![any_class(&mut rng, 0.1)], "")
        }
        ObjectKind::Assembly => {
            let parts = 2 + rng.below(3);
            for k in 0..parts {
                let c = [rng.range(-0.3, 0.3), rng.range(-0.3, 0.3), rng.range(-0.3, 0.3)];
                let part = (k > 0) as u32;
                match rng.below(4) {
                    0 => b.sphere(c, rng.range(0.15, 0.35), part),
                    1 => b.cuboid(c, [rng.range(0.2, 0.6), rng.range(0.2, 0.6), rng.range(0.2, 0.6)], part),
                    2 => b.cylinder(c, rng.range(0.1, 0.25), rng.range(0.2, 0.6), part),
                    _ => b.torus(c, rng.range(0.15, 0.3), rng.range(0.04, 0.08), part),
                }
            }
            (vec![any_class(&mut rng, 0.08), any_class(&mut rng, 0.25)], "parts")
        }
    };
    let mut mesh = b.mesh;
    let used = mesh.material_ids.iter().copied().max().map_or(1, |m| m as usize + 1);
    let mut classes = classes;
    classes.resize(used, classes[0]);
    mesh.materials = (0..used).map(|i| Material { name: format!("part{i}"), ..Material::default() }).collect();
    mesh.normalize();
    mesh.to_world = matany_mesh::Similarity::IDENTITY;
    mesh.recompute_normals();
    let materials: Vec<ProceduralMaterial> = classes.iter().map(|&c| ProceduralMaterial::random(c, &mut rng)).collect();
    let caption = if classes.len() > 1 && classes[1] != classes[0] && !part_name.is_empty() {
        format!("a {} {} with {} {}", classes[0].words(), kind.name(), classes[1].words(), part_name)
    } else {
        format!("a {} {}", classes[0].words(), kind.name())
    };
    SyntheticObject { mesh, materials, caption }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn objects_are_valid_normalized_and_deterministic() {
        for i in 0..30 {
            let o = generate(5, i);
            assert!(o.mesh.check().is_ok(), "object {i}");
            assert!(o.mesh.triangle_count() > 20);
            let b = o.mesh.bounds().unwrap();
            let longest = b.extent().into_iter().fold(0.0f32, f32::max);
            assert!((longest - 1.0).abs() < 1e-4, "object {i}: {longest}");
            assert_eq!(o.materials.len(), o.mesh.materials.len());
            assert!(o.caption.starts_with("a "));
            let again = generate(5, i);
            assert_eq!(again.mesh.positions, o.mesh.positions);
            assert_eq!(again.caption, o.caption);
        }
    }
}
