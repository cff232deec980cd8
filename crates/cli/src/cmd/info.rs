//! `matany info`: what a mesh file holds and whether its UVs can carry baked materials.

use std::path::PathBuf;

use anyhow::Result;
use matany_formats::{LoadOptions, Loaded};
use matany_mesh::uv::{UvPurpose, UvReport, UvThresholds};
use matany_mesh::{Material, Mesh};
use serde::Serialize;

use crate::common::{LimitArgs, mesh_error, warn_all};

#[derive(clap::Args)]
pub struct Args {
    /// The mesh (.obj, .gltf, .glb, .ply).
    mesh: PathBuf,
    /// Print a JSON document instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    limits: LimitArgs,
}

#[derive(Serialize)]
struct Report {
    file: PathBuf,
    format: matany_formats::Format,
    vertices: usize,
    triangles: usize,
    normals: &'static str,
    vertex_colors: bool,
    tangents: bool,
    uv_sets: usize,
    uv: UvReport,
    /// Why the UVs cannot carry per-material textures as they are (None: fine).
    uv_problem_for_conversion: Option<String>,
    /// Why the UVs cannot carry one painted atlas (None: fine).
    uv_problem_for_painting: Option<String>,
    bounds_min: [f32; 3],
    bounds_max: [f32; 3],
    size: [f32; 3],
    nodes: Vec<NodeInfo>,
    materials: Vec<MaterialInfo>,
    textures: Vec<TextureInfo>,
    warnings: Vec<String>,
}

/// One node of the file's scene graph, as export writes it back.
#[derive(Serialize)]
struct NodeInfo {
    name: String,
    mesh: String,
    parent: Option<u32>,
    triangles: usize,
}

#[derive(Serialize)]
struct MaterialInfo {
    name: String,
    triangles: usize,
    base_color_factor: [f32; 4],
    metallic_factor: f32,
    roughness_factor: f32,
    textures: Vec<(String, usize)>,
    alpha_mode: String,
}

#[derive(Serialize)]
struct TextureInfo {
    name: String,
    width: u32,
    height: u32,
    color: String,
    source: Option<PathBuf>,
}

fn material_info(mesh: &Mesh, index: usize, m: &Material) -> MaterialInfo {
    MaterialInfo {
        name: m.name.clone(),
        triangles: mesh.material_ids.iter().filter(|&&id| id as usize == index).count(),
        base_color_factor: m.base_color_factor,
        metallic_factor: m.metallic_factor,
        roughness_factor: m.roughness_factor,
        textures: m.texture_slots().map(|(role, t)| (role.name().to_string(), t.texture)).collect(),
        alpha_mode: format!("{:?}", m.alpha_mode).to_uppercase(),
    }
}

fn report(args: &Args, loaded: Loaded) -> Report {
    let Loaded { mesh, format, warnings } = loaded;
    let uv = UvReport::of(&mesh);
    let th = UvThresholds::default();
    let b = mesh.original_bounds().unwrap_or(matany_mesh::Aabb { min: [0.0; 3], max: [0.0; 3] });
    Report {
        file: args.mesh.clone(),
        format,
        vertices: mesh.vertex_count(),
        triangles: mesh.triangle_count(),
        normals: if mesh.normals_computed { "computed (area-weighted)" } else { "from file" },
        vertex_colors: !mesh.colors.is_empty(),
        tangents: !mesh.tangents.is_empty(),
        uv_sets: mesh.uv_sets.len(),
        uv_problem_for_conversion: uv.problem(if mesh.has_textures() { UvPurpose::KeepTextures } else { UvPurpose::Bake }, &th).map(|p| p.to_string()),
        uv_problem_for_painting: uv.problem(UvPurpose::Bake, &th).map(|p| p.to_string()),
        uv,
        bounds_min: b.min,
        bounds_max: b.max,
        size: b.extent(),
        nodes: mesh
            .nodes
            .iter()
            .enumerate()
            .map(|(i, n)| NodeInfo {
                name: n.name.clone(),
                mesh: n.mesh_name.clone(),
                parent: n.parent,
                triangles: mesh.node_ids.iter().filter(|&&id| id as usize == i).count(),
            })
            .collect(),
        materials: mesh.materials.iter().enumerate().map(|(i, m)| material_info(&mesh, i, m)).collect(),
        textures: mesh
            .textures
            .iter()
            .map(|t| TextureInfo {
                name: t.name.clone(),
                width: t.image.width(),
                height: t.image.height(),
                color: format!("{:?}", t.image.color()),
                source: t.source.clone(),
            })
            .collect(),
        warnings,
    }
}

pub fn run(args: Args) -> Result<()> {
    let loaded = matany_formats::load(&args.mesh, &LoadOptions { limits: args.limits.limits() }).map_err(mesh_error)?;
    let r = report(&args, loaded);
    if args.json {
        return crate::common::print_out(&format!("{}\n", serde_json::to_string_pretty(&r)?));
    }
    let mut out = String::new();
    // Lines are gathered and written at once: a reader that stops early (`| head`) ends
    // the write, not the process with a panic.
    macro_rules! say {
        ($($t:tt)*) => {{
            out.push_str(&format!($($t)*));
            out.push('\n');
        }};
    }
    warn_all(&r.warnings);
    say!("{} ({:?})", r.file.display(), r.format);
    say!("  vertices   {}", r.vertices);
    say!("  triangles  {}", r.triangles);
    say!("  normals    {}", r.normals);
    say!("  colours    {}", if r.vertex_colors { "per vertex" } else { "none" });
    let [x, y, z] = r.size;
    say!("  bounds     {:?} .. {:?}  (size {x} × {y} × {z})", r.bounds_min, r.bounds_max);
    if r.uv.present {
        let [u0, v0, u1, v1] = r.uv.range;
        say!(
            "  UVs        {} set(s); range u {u0:.3}..{u1:.3}, v {v0:.3}..{v1:.3}; {:.1} % covered; {:.2} % overlap ({:.2} % within a material); {} degenerate",
            r.uv_sets,
            100.0 * r.uv.coverage,
            100.0 * r.uv.overlap_fraction,
            100.0 * r.uv.overlap_within_material_fraction,
            r.uv.degenerate_triangles
        );
    } else {
        say!("  UVs        none");
    }
    let verdict = |p: &Option<String>| p.as_ref().map_or("usable".to_string(), |p| format!("needs unwrapping: {p}"));
    say!("  for convert   {}", verdict(&r.uv_problem_for_conversion));
    say!("  for painting  {}", verdict(&r.uv_problem_for_painting));
    if !r.nodes.is_empty() {
        say!("  nodes      {}", r.nodes.len());
        for (i, n) in r.nodes.iter().enumerate() {
            let depth = std::iter::successors(n.parent, |&p| r.nodes.get(p as usize).and_then(|p| p.parent)).count();
            let mesh = if n.mesh.is_empty() { String::new() } else { format!(", mesh {:?}", n.mesh) };
            say!("    {}#{i} {:?}: {} triangles{mesh}", "  ".repeat(depth), n.name, n.triangles);
        }
    }
    say!("  materials  {}", r.materials.len());
    for m in &r.materials {
        let tex: Vec<String> = m.textures.iter().map(|(role, t)| format!("{role}=#{t}")).collect();
        let [cr, cg, cb, ca] = m.base_color_factor;
        say!(
            "    {:?}: {} triangles, base colour ({cr:.3}, {cg:.3}, {cb:.3}, {ca:.3}), metallic {:.3}, roughness {:.3}, {}{}",
            m.name,
            m.triangles,
            m.metallic_factor,
            m.roughness_factor,
            m.alpha_mode,
            if tex.is_empty() { String::new() } else { format!(", textures {}", tex.join(" ")) }
        );
    }
    say!("  textures   {}", r.textures.len());
    for (i, t) in r.textures.iter().enumerate() {
        say!("    #{i} {:?}: {}×{} {}", t.name, t.width, t.height, t.color);
    }
    crate::common::print_out(&out)
}
