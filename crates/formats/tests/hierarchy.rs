//! The input's scene graph survives export: node names, parents, transforms and mesh names in
//! GLB (geometry written in each node's own frame, mirrored nodes included), object names in
//! OBJ, and the single-mesh layout on request.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use matany_formats::export::{ExportOptions, Placement, write_glb, write_obj};
use matany_formats::{LoadOptions, load};
use matany_mesh::scene::{transform_point, world_matrices};
use matany_mesh::{Mesh, Node, Trs};

fn load_mesh(p: &std::path::Path) -> Mesh {
    load(p, &LoadOptions::default()).unwrap_or_else(|e| panic!("{e}")).mesh
}

/// A robot: a rotated, lifted root holding a non-uniformly scaled body, a mirrored copy of it,
/// and a camera-only node; the body's geometry is the textured sphere (with its normal map).
fn robot() -> Mesh {
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let nodes = vec![
        Node { name: "Robot".into(), transform: Trs { translation: [1.0, 2.0, -3.0], rotation: [0.0, h, 0.0, h], scale: [1.0; 3] }, ..Node::default() },
        Node {
            name: "Body".into(),
            mesh_name: "BodyMesh".into(),
            parent: Some(0),
            transform: Trs { translation: [0.5, 0.0, 0.0], scale: [2.0, 1.0, 0.5], ..Trs::IDENTITY },
        },
        Node { name: "Camera".into(), parent: Some(0), ..Node::default() },
        Node {
            name: "Mirror".into(),
            mesh_name: "BodyMesh".into(),
            parent: Some(0),
            transform: Trs { translation: [-0.5, 0.0, 0.0], scale: [-2.0, 1.0, 0.5], ..Trs::IDENTITY },
        },
    ];
    let sphere = common::textured_sphere();
    let world = world_matrices(&nodes);
    let mut m = sphere.clone();
    m.positions = sphere.positions.iter().map(|&p| transform_point(&world[1], p)).collect();
    m.normals.clear();
    m.tangents.clear();
    // The mirrored copy: its own vertices, winding reversed as the loader does for a node
    // whose transform mirrors.
    let base = m.positions.len() as u32;
    m.positions.extend(sphere.positions.iter().map(|&p| transform_point(&world[3], p)));
    m.uv_sets[0].extend(sphere.uv_sets[0].clone());
    m.triangles.extend(sphere.triangles.iter().map(|t| [t[0] + base, t[2] + base, t[1] + base]));
    m.material_ids.extend(sphere.material_ids.clone());
    m.node_ids = [vec![1; sphere.triangles.len()], vec![3; sphere.triangles.len()]].concat();
    m.nodes = nodes;
    m.recompute_normals();
    m.check().unwrap();
    m
}

fn assert_close(a: &[[f32; 3]], b: &[[f32; 3]], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(common::approx(*x, *y, tol), "{what} {i}: {x:?} vs {y:?}");
    }
}

/// Each triangle's corner positions, in triangle order.
fn corners(m: &Mesh) -> Vec<[f32; 3]> {
    (0..m.triangle_count()).flat_map(|t| m.corners(t)).collect()
}

#[test]
fn glb_keeps_node_names_parents_transforms_and_mesh_names() {
    let dir = tempfile::tempdir().unwrap();
    let m = robot();
    let path = dir.path().join("robot.glb");
    write_glb(&m, &path, &ExportOptions::default()).unwrap();
    let back = load_mesh(&path);
    // The camera node holds nothing and is not written; the rest keep names and transforms.
    let names: Vec<&str> = back.nodes.iter().map(|n| n.name.as_str()).collect();
    assert_eq!(names, ["Robot", "Body", "Mirror"]);
    assert_eq!(back.nodes.iter().map(|n| n.parent).collect::<Vec<_>>(), [None, Some(0), Some(0)]);
    for (kept, original) in back.nodes.iter().zip([&m.nodes[0], &m.nodes[1], &m.nodes[3]]) {
        assert_eq!(kept.transform, original.transform, "{}", kept.name);
        assert_eq!(kept.mesh_name, original.mesh_name, "{}", kept.name);
    }
    // Written in each node's own frame, the geometry lands where it was in the scene, every
    // triangle on its node, mirrored winding and all.
    assert_eq!(back.node_ids.iter().filter(|&&n| n == 1).count(), m.node_ids.iter().filter(|&&n| n == 1).count());
    assert_close(&corners(&back), &corners(&m), 1e-5, "corner");
    let face_normals_agree = (0..back.triangle_count()).all(|t| {
        let [a, b, c] = back.corners(t);
        let n = matany_mesh::normals::area_weighted_face_normal(a, b, c);
        matany_mesh::math::dot(n, back.normals[back.triangles[t][0] as usize]) > 0.0
    });
    assert!(face_normals_agree, "a triangle faces against its normal after the round trip");
    // The file itself holds the body in its own frame: the sphere, not the placed copy.
    let sphere = common::textured_sphere();
    let local: Vec<[f32; 3]> = back.triangles[..sphere.triangles.len()].iter().flatten().map(|&v| back.positions[v as usize]).collect();
    let world = world_matrices(&back.nodes);
    let expected: Vec<[f32; 3]> = sphere.triangles.iter().flatten().map(|&v| transform_point(&world[1], sphere.positions[v as usize])).collect();
    assert_close(&local, &expected, 1e-5, "body corner");
    common::assert_valid(&[path]);
}

#[test]
fn glb_hierarchy_survives_normalization_in_both_placements() {
    let dir = tempfile::tempdir().unwrap();
    let original = robot();
    let mut m = original.clone();
    m.normalize();
    assert!(!m.to_world.is_identity());
    let placed = dir.path().join("placed.glb");
    let unit = dir.path().join("unit.glb");
    write_glb(&m, &placed, &ExportOptions::default()).unwrap();
    write_glb(&m, &unit, &ExportOptions { placement: Placement::Normalized, ..Default::default() }).unwrap();
    let back = load_mesh(&placed);
    assert_eq!(back.nodes[0].name, "Robot");
    assert_close(&corners(&back), &corners(&original), 1e-5, "original-frame corner");
    // Normalized: one wrapping node undoes the placement above the input's own root.
    let back = load_mesh(&unit);
    assert_eq!(back.nodes.iter().map(|n| n.name.as_str()).collect::<Vec<_>>(), ["matany-normalized", "Robot", "Body", "Mirror"]);
    assert_close(&corners(&back), &corners(&m), 1e-5, "normalized corner");
    common::assert_valid(&[placed, unit]);
}

#[test]
fn single_mesh_layout_on_request() {
    let dir = tempfile::tempdir().unwrap();
    let m = robot();
    let path = dir.path().join("flat.glb");
    write_glb(&m, &path, &ExportOptions { hierarchy: false, ..Default::default() }).unwrap();
    let back = load_mesh(&path);
    assert_eq!(back.nodes.len(), 1);
    assert_eq!(back.nodes[0].name, "matany");
    // One material: triangles keep their order, and positions are written as they are.
    assert!(corners(&back) == corners(&m));
}

#[test]
fn gltf_nodes_load_with_names_parents_and_triangle_owners() {
    let dir = tempfile::tempdir().unwrap();
    let m = robot();
    let path = dir.path().join("robot.glb");
    write_glb(&m, &path, &ExportOptions::default()).unwrap();
    let back = load_mesh(&path);
    // Reloading what was written gives the same scene again (a second export is stable).
    let again = dir.path().join("again.glb");
    write_glb(&back, &again, &ExportOptions::default()).unwrap();
    let twice = load_mesh(&again);
    assert_eq!(twice.nodes, back.nodes);
    assert_eq!(twice.node_ids, back.node_ids);
    assert_close(&corners(&twice), &corners(&back), 1e-5, "corner");
}

#[test]
fn obj_keeps_object_names() {
    let dir = tempfile::tempdir().unwrap();
    let m = robot();
    let path = dir.path().join("robot.obj");
    write_obj(&m, &path, &ExportOptions::default()).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text.lines().filter(|l| l.starts_with("o ")).collect::<Vec<_>>(), ["o Body", "o Mirror"]);
    let back = load_mesh(&path);
    assert_eq!(back.nodes.iter().map(|n| n.name.as_str()).collect::<Vec<_>>(), ["Body", "Mirror"]);
    let per_node = |mesh: &Mesh, n: u32| mesh.node_ids.iter().filter(|&&id| id == n).count();
    assert_eq!(per_node(&back, 0), per_node(&m, 1));
    assert_eq!(per_node(&back, 1), per_node(&m, 3));
    // OBJ has no transforms: the geometry is written where the scene puts it.
    assert_close(&corners(&back), &corners(&m), 1e-6, "corner");
    // Without the hierarchy, no object lines and no nodes.
    let flat = dir.path().join("flat.obj");
    write_obj(&m, &flat, &ExportOptions { hierarchy: false, ..Default::default() }).unwrap();
    assert!(!std::fs::read_to_string(&flat).unwrap().lines().any(|l| l.starts_with("o ")));
    assert!(load_mesh(&flat).nodes.is_empty());
}

#[test]
fn obj_groups_before_and_after_the_first_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("groups.obj");
    std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\ng lid hinge\nf 2 4 3\no handle\nf 1 2 4\ng lid hinge\nf 1 3 4\n").unwrap();
    let m = load_mesh(&path);
    assert_eq!(m.nodes.iter().map(|n| n.name.as_str()).collect::<Vec<_>>(), ["default", "lid hinge", "handle"]);
    assert_eq!(m.node_ids, [0, 1, 2, 1]);
}
