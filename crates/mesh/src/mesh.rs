//! The one mesh type every loader produces and every later stage consumes.

use std::path::PathBuf;
use std::sync::Arc;

use image::DynamicImage;

use crate::scene::Node;

/// An indexed triangle mesh with per-vertex attributes and metallic-roughness materials.
///
/// Attribute vectors are either empty (absent) or have one entry per vertex. Coordinates are
/// right-handed with +Y up (glTF); UVs follow glTF (origin top-left, v down).
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    /// Vertex positions, in the mesh's own frame (see [`Mesh::to_world`]).
    pub positions: Vec<[f32; 3]>,
    /// Unit vertex normals (always present after loading: computed when the file has none).
    pub normals: Vec<[f32; 3]>,
    /// Texture-coordinate sets; `uv_sets[0]` is UV0. Each set has one entry per vertex.
    pub uv_sets: Vec<Vec<[f32; 2]>>,
    /// Linear RGBA vertex colours, or empty.
    pub colors: Vec<[f32; 4]>,
    /// Tangents (xyz unit, w = ±1 bitangent sign) for normal mapping, or empty.
    pub tangents: Vec<[f32; 4]>,
    /// Triangles as vertex-index triples, counter-clockwise when seen from the front.
    pub triangles: Vec<[u32; 3]>,
    /// One material index per triangle (into [`Mesh::materials`]).
    pub material_ids: Vec<u32>,
    /// Materials; never empty once loaded (a default material is added when the file has none).
    pub materials: Vec<Material>,
    /// Images referenced by the materials.
    pub textures: Vec<Texture>,
    /// Maps this mesh's coordinates back to the user's original frame:
    /// `original = to_world.apply(p)`. Identity until [`Mesh::normalize`] runs.
    pub to_world: Similarity,
    /// Whether the normals were computed by matany rather than read from the file.
    pub normals_computed: bool,
    /// The input's scene graph (glTF nodes, OBJ objects and groups), in parent-first order, or
    /// empty when the file had none. The geometry above is already in the scene's frame;
    /// these are kept so that export writes the names, hierarchy and transforms back.
    pub nodes: Vec<Node>,
    /// The node each triangle came from (into [`Mesh::nodes`]); empty exactly when `nodes` is.
    pub node_ids: Vec<u32>,
}

/// A metallic-roughness material, as glTF 2.0 defines it: every factor multiplies its texture.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// The name in the source file (may be empty).
    pub name: String,
    /// Linear RGBA base colour factor.
    pub base_color_factor: [f32; 4],
    /// sRGB base colour texture (RGB) with alpha.
    pub base_color_texture: Option<TextureRef>,
    /// Metalness factor in [0, 1].
    pub metallic_factor: f32,
    /// Perceptual roughness factor in [0, 1].
    pub roughness_factor: f32,
    /// Linear texture with G = roughness and B = metallic (glTF packing).
    pub metallic_roughness_texture: Option<TextureRef>,
    /// Tangent-space normal map (OpenGL convention, +Y), linear.
    pub normal_texture: Option<TextureRef>,
    /// Scale applied to the normal map's XY.
    pub normal_scale: f32,
    /// Ambient occlusion in the texture's R channel, linear.
    pub occlusion_texture: Option<TextureRef>,
    /// How strongly occlusion applies.
    pub occlusion_strength: f32,
    /// Linear RGB emissive factor.
    pub emissive_factor: [f32; 3],
    /// sRGB emissive texture.
    pub emissive_texture: Option<TextureRef>,
    /// How alpha is interpreted.
    pub alpha_mode: AlphaMode,
    /// Alpha threshold for [`AlphaMode::Mask`].
    pub alpha_cutoff: f32,
    /// Whether back faces are rendered.
    pub double_sided: bool,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            name: String::new(),
            base_color_factor: [1.0; 4],
            base_color_texture: None,
            metallic_factor: 1.0,
            roughness_factor: 1.0,
            metallic_roughness_texture: None,
            normal_texture: None,
            normal_scale: 1.0,
            occlusion_texture: None,
            occlusion_strength: 1.0,
            emissive_factor: [0.0; 3],
            emissive_texture: None,
            alpha_mode: AlphaMode::Opaque,
            alpha_cutoff: 0.5,
            double_sided: false,
        }
    }
}

impl Material {
    /// Every texture slot that is set, with its role.
    pub fn texture_slots(&self) -> impl Iterator<Item = (TextureRole, TextureRef)> + '_ {
        [
            (TextureRole::BaseColor, self.base_color_texture),
            (TextureRole::MetallicRoughness, self.metallic_roughness_texture),
            (TextureRole::Normal, self.normal_texture),
            (TextureRole::Occlusion, self.occlusion_texture),
            (TextureRole::Emissive, self.emissive_texture),
        ]
        .into_iter()
        .filter_map(|(role, t)| t.map(|t| (role, t)))
    }

    /// Whether the material has any texture.
    pub fn has_textures(&self) -> bool {
        self.texture_slots().next().is_some()
    }
}

/// What a texture slot holds; decides its colour space.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TextureRole {
    /// Base colour (sRGB).
    BaseColor,
    /// G = roughness, B = metallic (linear).
    MetallicRoughness,
    /// Tangent-space normal map (linear).
    Normal,
    /// Occlusion in R (linear).
    Occlusion,
    /// Emissive colour (sRGB).
    Emissive,
}

impl TextureRole {
    /// Whether texels are sRGB-encoded colour (otherwise linear data).
    pub fn is_srgb(self) -> bool {
        matches!(self, TextureRole::BaseColor | TextureRole::Emissive)
    }

    /// A short lowercase name, used in file names and reports.
    pub fn name(self) -> &'static str {
        match self {
            TextureRole::BaseColor => "baseColor",
            TextureRole::MetallicRoughness => "metallicRoughness",
            TextureRole::Normal => "normal",
            TextureRole::Occlusion => "occlusion",
            TextureRole::Emissive => "emissive",
        }
    }
}

/// glTF alpha modes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum AlphaMode {
    /// Alpha ignored.
    #[default]
    Opaque,
    /// Alpha tested against the cutoff.
    Mask,
    /// Alpha blended.
    Blend,
}

/// A reference from a material slot to a texture and the UV set it is sampled with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TextureRef {
    /// Index into [`Mesh::textures`].
    pub texture: usize,
    /// Which of [`Mesh::uv_sets`] the texture uses (glTF `texCoord`).
    pub tex_coord: u32,
}

impl TextureRef {
    /// A reference to `texture` through UV0.
    pub fn uv0(texture: usize) -> Self {
        TextureRef { texture, tex_coord: 0 }
    }
}

/// A decoded image, shared between the materials that use it.
#[derive(Clone, Debug)]
pub struct Texture {
    /// A name for reports and exported file names.
    pub name: String,
    /// The decoded texels, at the precision and channel count of the source.
    pub image: Arc<DynamicImage>,
    /// The file it came from, if any (None for embedded images and generated maps).
    pub source: Option<PathBuf>,
}

/// A uniform scale followed by a translation: `apply(p) = scale · p + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// Uniform scale factor (> 0).
    pub scale: f32,
    /// Translation applied after scaling.
    pub translation: [f32; 3],
}

impl Default for Similarity {
    fn default() -> Self {
        Similarity::IDENTITY
    }
}

impl Similarity {
    /// The identity transform.
    pub const IDENTITY: Similarity = Similarity { scale: 1.0, translation: [0.0; 3] };

    /// `scale · p + translation`.
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        std::array::from_fn(|i| self.scale * p[i] + self.translation[i])
    }

    /// The transform that undoes this one.
    pub fn inverse(&self) -> Similarity {
        let s = 1.0 / self.scale;
        Similarity { scale: s, translation: self.translation.map(|t| -t * s) }
    }

    /// `self ∘ other`: apply `other` first, then `self`.
    pub fn compose(&self, other: &Similarity) -> Similarity {
        Similarity { scale: self.scale * other.scale, translation: self.apply(other.translation) }
    }

    /// Whether this is (numerically) the identity.
    pub fn is_identity(&self) -> bool {
        self.scale == 1.0 && self.translation == [0.0; 3]
    }

    /// Column-major 4×4 matrix, as glTF nodes store it.
    pub fn to_matrix(&self) -> [f32; 16] {
        let s = self.scale;
        let [x, y, z] = self.translation;
        [s, 0.0, 0.0, 0.0, 0.0, s, 0.0, 0.0, 0.0, 0.0, s, 0.0, x, y, z, 1.0]
    }
}

/// An axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: [f32; 3],
    /// Largest corner.
    pub max: [f32; 3],
}

impl Aabb {
    /// The box around `points`, or None if there are none.
    pub fn around(points: &[[f32; 3]]) -> Option<Aabb> {
        let first = *points.first()?;
        let mut b = Aabb { min: first, max: first };
        for p in points {
            for i in 0..3 {
                b.min[i] = b.min[i].min(p[i]);
                b.max[i] = b.max[i].max(p[i]);
            }
        }
        Some(b)
    }

    /// `max − min` per axis.
    pub fn extent(&self) -> [f32; 3] {
        std::array::from_fn(|i| self.max[i] - self.min[i])
    }

    /// `(min + max) / 2`.
    pub fn center(&self) -> [f32; 3] {
        std::array::from_fn(|i| 0.5 * (self.min[i] + self.max[i]))
    }
}

impl Mesh {
    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// UV0, if the mesh has texture coordinates.
    pub fn uv0(&self) -> Option<&[[f32; 2]]> {
        self.uv_sets.first().map(Vec::as_slice)
    }

    /// Bounding box of the vertex positions (in the mesh's own frame).
    pub fn bounds(&self) -> Option<Aabb> {
        Aabb::around(&self.positions)
    }

    /// Bounding box in the user's original frame.
    pub fn original_bounds(&self) -> Option<Aabb> {
        let b = self.bounds()?;
        Some(Aabb { min: self.to_world.apply(b.min), max: self.to_world.apply(b.max) })
    }

    /// Whether any material carries a texture.
    pub fn has_textures(&self) -> bool {
        self.materials.iter().any(Material::has_textures)
    }

    /// The indices of the textures some material uses, in order.
    pub fn used_textures(&self) -> std::collections::BTreeSet<usize> {
        self.materials.iter().flat_map(|m| m.texture_slots().map(|(_, r)| r.texture)).collect()
    }

    /// The three corner positions of triangle `t`.
    pub fn corners(&self, t: usize) -> [[f32; 3]; 3] {
        self.triangles[t].map(|i| self.positions[i as usize])
    }

    /// Checks the invariants every stage relies on: attribute lengths, index ranges, finite
    /// values, material ids in range. Loaders call it before returning; the message says what
    /// is wrong (the caller adds the file).
    pub fn check(&self) -> std::result::Result<(), String> {
        let n = self.positions.len();
        let attr = |name: &str, len: usize| -> std::result::Result<(), String> {
            if len != 0 && len != n {
                return Err(format!("{name} has {len} entries for {n} vertices"));
            }
            Ok(())
        };
        attr("normals", self.normals.len())?;
        attr("colors", self.colors.len())?;
        attr("tangents", self.tangents.len())?;
        for (i, set) in self.uv_sets.iter().enumerate() {
            attr(&format!("TEXCOORD_{i}"), set.len())?;
        }
        if self.material_ids.len() != self.triangles.len() {
            return Err(format!("{} material ids for {} triangles", self.material_ids.len(), self.triangles.len()));
        }
        if self.node_ids.len() != if self.nodes.is_empty() { 0 } else { self.triangles.len() } {
            return Err(format!("{} node ids for {} triangles and {} nodes", self.node_ids.len(), self.triangles.len(), self.nodes.len()));
        }
        if let Some(t) = self.node_ids.iter().position(|&n| n as usize >= self.nodes.len()) {
            return Err(format!("triangle {t} belongs to node {}, but there are {}", self.node_ids[t], self.nodes.len()));
        }
        crate::scene::check_nodes(&self.nodes)?;
        if let Some(i) = self.positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(format!("vertex {i} has a non-finite coordinate {:?}", self.positions[i]));
        }
        if let Some(i) = self.normals.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(format!("normal {i} is not finite: {:?}", self.normals[i]));
        }
        for set in &self.uv_sets {
            if let Some(i) = set.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
                return Err(format!("texture coordinate {i} is not finite: {:?}", set[i]));
            }
        }
        if let Some((t, tri)) = self.triangles.iter().enumerate().find(|(_, tri)| tri.iter().any(|&v| v as usize >= n)) {
            return Err(format!("triangle {t} uses vertex {tri:?}, but there are only {n} vertices"));
        }
        if let Some(t) = self.material_ids.iter().position(|&m| m as usize >= self.materials.len()) {
            return Err(format!("triangle {t} uses material {}, but there are {}", self.material_ids[t], self.materials.len()));
        }
        for (m, mat) in self.materials.iter().enumerate() {
            for (role, r) in mat.texture_slots() {
                if r.texture >= self.textures.len() {
                    return Err(format!("material {m} {} texture {} does not exist", role.name(), r.texture));
                }
                if r.tex_coord as usize >= self.uv_sets.len() {
                    return Err(format!("material {m} samples its {} texture with TEXCOORD_{}, which the mesh lacks", role.name(), r.tex_coord));
                }
            }
        }
        Ok(())
    }
}
