# SPDX-License-Identifier: MIT OR Apache-2.0
"""The Blender add-on end to end, in background Blender, through the real matany binary.

blender -b --factory-startup --python-exit-code 1 --python test_addon.py -- \
    ADDON_ZIP MATANY_BINARY WORK_DIR [TEXTURED_ASSET]

Installs the add-on from its zip, paints the example barrel (slots "wood" and "iron", a Bevel
modifier, a parent) and, when given, a textured asset, and checks that the original objects
carry the painted materials — an sRGB base-colour image, the packed metallic-roughness image
as non-colour data, a normal map through a Normal Map node — with their names, transforms,
parents and modifiers unchanged; that a run cancelled midway leaves the scene as it was; and
that an object without faces gives an error report, not a traceback.
"""

import os
import subprocess
import sys
import time

import bpy

argv = sys.argv[sys.argv.index("--") + 1 :]
ZIP, BINARY, WORK = argv[0], argv[1], argv[2]
TEXTURED = argv[3] if len(argv) > 3 else None


def check(condition, message):
    if not condition:
        raise AssertionError(message)


def install():
    bpy.ops.preferences.addon_install(filepath=ZIP, overwrite=True)
    bpy.ops.preferences.addon_enable(module="matany")
    bpy.context.preferences.addons["matany"].preferences.binary = BINARY
    import matany

    return matany


def clear_scene():
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    bpy.context.view_layer.update()


def import_obj(path):
    before = set(bpy.data.objects)
    if hasattr(bpy.ops.wm, "obj_import"):
        bpy.ops.wm.obj_import(filepath=path)
    else:
        bpy.ops.import_scene.obj(filepath=path)
    return [o for o in bpy.data.objects if o not in before]


def select_only(objects):
    bpy.context.view_layer.update()
    for o in bpy.context.view_layer.objects:
        o.select_set(o in objects)
    bpy.context.view_layer.objects.active = objects[0]


def linked_image(socket):
    """The image node behind `socket`, through Separate RGB/Color and Normal Map nodes."""
    if not socket.is_linked:
        return None, []
    node = socket.links[0].from_node
    path = [node.type]
    while node.type != "TEX_IMAGE":
        inputs = [i for i in node.inputs if i.is_linked and i.type in ("RGBA", "VECTOR")]
        if not inputs:
            return None, path
        node = inputs[0].links[0].from_node
        path.append(node.type)
    return node, path


def check_painted(obj, slots, maps=True):
    """Every slot of `obj` has a painted node material: an sRGB base-colour image and (with
    `maps`; a textured input painted with constants carries them as factors instead) the
    packed metallic-roughness image as non-colour data and a normal map through a Normal Map
    node; whatever images there are, in the colour space they need."""
    check([s.material is not None for s in obj.material_slots] == [True] * len(slots), f"{obj.name}: every slot has a material")
    for s in obj.material_slots:
        m = s.material
        check(m.use_nodes, f"{m.name}: node material")
        bsdf = next(n for n in m.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
        base, _ = linked_image(bsdf.inputs["Base Color"])
        check(base is not None and base.image.colorspace_settings.name == "sRGB", f"{m.name}: base colour is an sRGB image")
        rough, _ = linked_image(bsdf.inputs["Roughness"])
        metal, _ = linked_image(bsdf.inputs["Metallic"])
        normal, path = linked_image(bsdf.inputs["Normal"])
        if maps:
            check(rough is not None and metal is not None and normal is not None, f"{m.name}: roughness, metallic and normal are images")
        if rough is not None or metal is not None:
            check(rough is not None and metal is not None and rough.image == metal.image, f"{m.name}: roughness and metallic come from one packed image")
            check(rough.image.colorspace_settings.name == "Non-Color", f"{m.name}: the packed image is non-colour data")
        if normal is not None:
            check("NORMAL_MAP" in path, f"{m.name}: a normal map through a Normal Map node ({path})")
            check(normal.image.colorspace_settings.name == "Non-Color", f"{m.name}: the normal map is non-colour data")


def state(objects):
    """What must not change: names, transforms, parents, modifiers, slots' materials."""
    return [
        (o.name, [round(v, 5) for row in o.matrix_world for v in row], o.parent.name if o.parent else None, [m.name for m in o.modifiers], [s.material.name if s.material else None for s in o.material_slots])
        for o in objects
    ]


def main():
    matany = install()
    scene = bpy.context.scene
    os.makedirs(WORK, exist_ok=True)
    barrel_obj = os.path.join(WORK, "barrel.obj")
    subprocess.run([BINARY, "example", "barrel", barrel_obj], check=True)

    # The barrel, moved, parented and with a modifier, as an artist's object would be.
    clear_scene()
    barrel = import_obj(barrel_obj)[0]
    barrel.name = "Barrel"
    barrel.location = (1.0, 2.0, 0.5)
    barrel.rotation_euler = (0.0, 0.0, 0.7)
    barrel.modifiers.new(name="Bevel", type="BEVEL")
    empty = bpy.data.objects.new("Rig", None)
    scene.collection.objects.link(empty)
    barrel.parent = empty
    bpy.context.view_layer.update()
    slots = [s.material.name for s in barrel.material_slots]
    check(sorted(slots) == ["iron", "wood"], f"the example barrel's slots: {slots}")
    uv_before = [l.name for l in barrel.data.uv_layers]
    before = state([barrel])

    # Cancelled midway: the scene is as it was, and the run's files are gone.
    select_only([barrel])
    job = matany.core.Job(bpy.context, [barrel], BINARY, ["--texture-less", "estimator", "--steps", "50", "--views", "10"])
    t0 = time.time()
    while job.poll() and job.stage in ("export", "load"):
        check(time.time() - t0 < 120, "the cancel test's run never started painting")
        time.sleep(0.05)
    job.cancel()
    check(not os.path.exists(job.dir), "a cancelled run's files are removed")
    check(state([barrel]) == before and len(bpy.data.objects) == 2, "a cancelled run leaves the scene as it was")
    print("cancel: ok")

    # The operator, as a script calls it (blocking); the prompt from the panel's settings.
    scene.matany.prompt = "a wooden barrel with rusty iron bands"
    scene.matany.uv_size = 256
    select_only([barrel])
    result = bpy.ops.matany.paint_selected()
    check(result == {"FINISHED"}, f"paint_selected: {result}")
    check(len(bpy.data.objects) == 2, "no objects added: the original carries the painting")
    after = state([barrel])
    check(after[0][:4] == before[0][:4], f"name, transform, parent and modifiers kept: {before} → {after}")
    check_painted(barrel, slots)
    uv_after = [l.name for l in barrel.data.uv_layers]
    check(uv_after[: len(uv_before)] == uv_before and "matany" in uv_after, f"UV maps kept, the painted atlas added: {uv_before} → {uv_after}")
    check("textureless" in scene.matany.findings, f"the findings are shown: {scene.matany.findings!r}")
    check(barrel.select_get() and bpy.context.view_layer.objects.active == barrel, "the user's selection is as it was before the import")
    print("barrel: ok")

    # An object without faces: a report, not a traceback.
    clear_scene()
    mesh = bpy.data.meshes.new("points")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [])
    lone = bpy.data.objects.new("NoFaces", mesh)
    scene.collection.objects.link(lone)
    select_only([lone])
    try:
        bpy.ops.matany.paint_selected()
        raise AssertionError("an object without faces was painted")
    except RuntimeError as e:
        check("NoFaces" in str(e), f"the report names the object: {e}")
        print(f"bad input reported: {str(e).strip()}")

    if TEXTURED:
        clear_scene()
        before_objects = set(bpy.data.objects)
        bpy.ops.import_scene.gltf(filepath=TEXTURED)
        meshes = [o for o in bpy.data.objects if o not in before_objects and o.type == "MESH"]
        before = state(meshes)
        select_only(meshes)
        scene.matany.prompt = ""
        result = bpy.ops.matany.paint_selected()
        check(result == {"FINISHED"}, f"paint_selected on {TEXTURED}: {result}")
        after = state(meshes)
        check([a[:4] for a in after] == [b[:4] for b in before], "the textured asset's objects keep names, transforms, parents, modifiers")
        for o in meshes:
            check_painted(o, list(o.material_slots), maps=False)
        print(f"textured asset: ok ({len(meshes)} objects)")


try:
    main()
except Exception:
    import traceback

    traceback.print_exc()
    sys.exit(1)
