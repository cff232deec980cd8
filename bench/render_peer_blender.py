"""Peer for the render benchmark: Blender Cycles (the renderer of the reference's training
data) rendering the same views of the same GLB — unlit albedo passes through an emission
shader at 1 sample, as the reference's material passes are made, and lit images under the same
point light and white world — timing each view inside Blender (startup and import excluded).

Run by `cargo bench -p matany-render --bench render` when `blender` is on PATH:
    blender -b --factory-startup -P render_peer_blender.py -- MESH.glb OUT_DIR SIZE SAMPLES VIEWS_JSON
Prints one JSON line prefixed with "MATANY_PEER ".
"""
import json
import math
import os
import sys
import time

import bpy
import numpy
from mathutils import Vector

# Blender 3.4's glTF importer still uses `numpy.bool`, which numpy 1.24 removed.
if not hasattr(numpy, "bool") or numpy.bool is not bool:
    numpy.bool = bool


def gltf_to_blender(p):
    # The glTF importer turns +Y up into +Z up: (x, y, z) -> (x, -z, y).
    return Vector((p[0], -p[2], p[1]))


def main():
    argv = sys.argv[sys.argv.index("--") + 1:]
    glb, out, size, samples, views_json = argv[0], argv[1], int(argv[2]), int(argv[3]), argv[4]
    with open(views_json) as f:
        setup = json.load(f)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=glb)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.render.threads_mode = "FIXED"
    scene.render.threads = setup["threads"]
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    # Compare radiance, not view transforms: matany's bench writes Standard (clamped sRGB) too.
    scene.view_settings.view_transform = "Standard"
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = 2
    scene.cycles.diffuse_bounces = 1
    scene.cycles.glossy_bounces = 1

    cam_data = bpy.data.cameras.new("cam")
    cam_data.sensor_fit = "VERTICAL"
    cam_data.angle_y = setup["fov"]
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam

    def place(eye):
        e = gltf_to_blender(eye)
        cam.location = e
        cam.rotation_mode = "QUATERNION"
        cam.rotation_quaternion = (Vector((0, 0, 0)) - e).to_track_quat("-Z", "Y")

    def render_all(tag):
        times = []
        for i, eye in enumerate(setup["eyes"]):
            place(eye)
            scene.render.filepath = os.path.join(out, f"{tag}_{i:02d}.png")
            t = time.perf_counter()
            bpy.ops.render.render(write_still=True)
            times.append(time.perf_counter() - t)
        return times

    # Unlit albedo: every material's base colour into an emission shader, 1 sample.
    originals = {}
    for mat in bpy.data.materials:
        if not mat.use_nodes:
            continue
        nt = mat.node_tree
        out_node = next(n for n in nt.nodes if n.type == "OUTPUT_MATERIAL")
        bsdf = next((n for n in nt.nodes if n.type == "BSDF_PRINCIPLED"), None)
        originals[mat.name] = out_node.inputs["Surface"].links[0].from_socket if out_node.inputs["Surface"].links else None
        emit = nt.nodes.new("ShaderNodeEmission")
        if bsdf is not None and bsdf.inputs["Base Color"].links:
            nt.links.new(bsdf.inputs["Base Color"].links[0].from_socket, emit.inputs["Color"])
        elif bsdf is not None:
            emit.inputs["Color"].default_value = bsdf.inputs["Base Color"].default_value
        nt.links.new(emit.outputs["Emission"], out_node.inputs["Surface"])
    scene.cycles.samples = 1
    world = bpy.data.worlds.new("world")
    scene.world = world
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    albedo = render_all("albedo")

    # Lit: original shaders, one point light and a white world.
    for mat in bpy.data.materials:
        if mat.name in originals and originals[mat.name] is not None:
            out_node = next(n for n in mat.node_tree.nodes if n.type == "OUTPUT_MATERIAL")
            mat.node_tree.links.new(originals[mat.name], out_node.inputs["Surface"])
    light_data = bpy.data.lights.new("key", type="POINT")
    light_data.energy = setup["light_watts"]
    light_data.shadow_soft_size = setup["light_radius"]
    light = bpy.data.objects.new("key", light_data)
    light.location = gltf_to_blender(setup["light_position"])
    scene.collection.objects.link(light)
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (1, 1, 1, 1)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = setup["world_strength"]
    scene.cycles.samples = samples
    lit = render_all("lit")
    print("MATANY_PEER " + json.dumps({"albedo_s": albedo, "lit_s": lit, "samples": samples, "version": bpy.app.version_string}), flush=True)


main()
