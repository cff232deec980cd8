//! KHR_texture_transform: a texture's UVs moved by an offset, rotation and scale (a 2×3
//! matrix, uv' = T·R·S·uv) and optionally read from another UV set. matany bakes the
//! transform into the UVs of the material's own vertices at load, so every later stage (and
//! every exported file) sees plain UVs: in place when all the material's transformed
//! textures agree, in an extra UV set for a texture whose transform differs.

use matany_mesh::{Mesh, TextureRole};

/// One texture's transform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct UvTransform {
    offset: [f32; 2],
    rotation: f32,
    scale: [f32; 2],
    /// Replaces the texture's texCoord when present.
    tex_coord: Option<u32>,
}

impl UvTransform {
    pub(super) fn new(offset: [f32; 2], rotation: f32, scale: [f32; 2], tex_coord: Option<u32>) -> UvTransform {
        UvTransform { offset, rotation, scale, tex_coord }
    }

    /// The UV set the texture reads, given its own texCoord.
    pub(super) fn set(&self, tex_coord: u32) -> u32 {
        self.tex_coord.unwrap_or(tex_coord)
    }

    fn is_identity(&self) -> bool {
        self.offset == [0.0, 0.0] && self.rotation == 0.0 && self.scale == [1.0, 1.0]
    }

    /// uv' = T·R·S·uv with R = [[cos, sin], [−sin, cos]] (the extension's definition).
    fn apply(&self, uv: [f32; 2]) -> [f32; 2] {
        let (s, c) = self.rotation.sin_cos();
        let (x, y) = (uv[0] * self.scale[0], uv[1] * self.scale[1]);
        [c * x + s * y + self.offset[0], -s * x + c * y + self.offset[1]]
    }

    fn key(&self) -> [u32; 5] {
        [self.offset[0].to_bits(), self.offset[1].to_bits(), self.rotation.to_bits(), self.scale[0].to_bits(), self.scale[1].to_bits()]
    }
}

/// A transform found on a material's texture slot (UV set already resolved).
pub(super) struct SlotTransform {
    pub(super) material: u32,
    pub(super) role: TextureRole,
    pub(super) set: u32,
    pub(super) transform: UvTransform,
}

/// Bakes `found` into `mesh`'s UVs (see the module comment). Returns the slots whose UV set
/// could not be transformed because the mesh lacks it.
pub(super) fn bake(mesh: &mut Mesh, found: &[SlotTransform]) -> Vec<String> {
    let mut missing = Vec::new();
    let materials: std::collections::BTreeSet<u32> = found.iter().map(|f| f.material).collect();
    for m in materials {
        let slots: Vec<&SlotTransform> = found.iter().filter(|f| f.material == m).collect();
        // Vertices of this material's triangles (glTF primitives do not share vertices
        // across materials once loaded: each primitive appends its own).
        let mut vertices: Vec<u32> = mesh.triangles.iter().zip(&mesh.material_ids).filter(|(_, id)| **id == m).flat_map(|(t, _)| *t).collect();
        vertices.sort_unstable();
        vertices.dedup();
        // The first slot's (set, transform) is applied in place; others that differ get
        // their own copy of the set.
        let mut in_place: Vec<(u32, [u32; 5])> = Vec::new();
        let mut copies: Vec<((u32, [u32; 5]), u32)> = Vec::new();
        for slot in slots {
            let key = (slot.set, slot.transform.key());
            let Some(source) = mesh.uv_sets.get(slot.set as usize) else {
                missing.push(format!("{} texture of material {m} reads TEXCOORD_{}, which the mesh lacks", slot.role.name(), slot.set));
                continue;
            };
            let target = if in_place.contains(&key) {
                slot.set
            } else if let Some((_, set)) = copies.iter().find(|(k, _)| *k == key) {
                *set
            } else if slot.transform.is_identity() && !in_place.iter().any(|(s, _)| *s == slot.set) {
                slot.set
            } else if !in_place.iter().any(|(s, _)| *s == slot.set) {
                in_place.push(key);
                let set = &mut mesh.uv_sets[slot.set as usize];
                for &v in &vertices {
                    set[v as usize] = slot.transform.apply(set[v as usize]);
                }
                slot.set
            } else {
                let mut copy = source.clone();
                for &v in &vertices {
                    copy[v as usize] = slot.transform.apply(copy[v as usize]);
                }
                mesh.uv_sets.push(copy);
                let set = mesh.uv_sets.len() as u32 - 1;
                copies.push((key, set));
                set
            };
            let mat = &mut mesh.materials[m as usize];
            let r = match slot.role {
                TextureRole::BaseColor => &mut mat.base_color_texture,
                TextureRole::MetallicRoughness => &mut mat.metallic_roughness_texture,
                TextureRole::Normal => &mut mat.normal_texture,
                TextureRole::Occlusion => &mut mat.occlusion_texture,
                TextureRole::Emissive => &mut mat.emissive_texture,
            };
            if let Some(r) = r {
                r.tex_coord = target;
            }
        }
    }
    missing
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transform_follows_the_extension_definition() {
        // Rotation by 90°: (u, v) → (v, −u) before offset; scale first.
        let t = UvTransform { offset: [0.5, 1.0], rotation: std::f32::consts::FRAC_PI_2, scale: [2.0, 3.0], tex_coord: None };
        let p = t.apply([1.0, 1.0]);
        assert!((p[0] - (3.0 + 0.5)).abs() < 1e-6 && (p[1] - (-2.0 + 1.0)).abs() < 1e-6, "{p:?}");
        let id = UvTransform { offset: [0.0; 2], rotation: 0.0, scale: [1.0; 2], tex_coord: Some(1) };
        assert!(id.is_identity());
        assert_eq!(id.set(0), 1);
    }
}
