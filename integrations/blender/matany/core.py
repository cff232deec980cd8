# SPDX-License-Identifier: MIT OR Apache-2.0
"""Running matany on Blender objects: export, paint in a subprocess, bring the result back.

Nothing here draws UI, so the operator's modal loop and a headless test drive the same code:
`Job` exports the objects to a temporary GLB and starts `matany paint --progress json`;
`poll()` reads its progress lines without blocking; `cancel()` ends it and removes its
files; `apply()` imports the painted GLB and puts its materials on the original objects.
The scene is not touched until `apply()`, so a failed or cancelled run leaves it as it was.
"""

import json
import os
import queue
import re
import shutil
import subprocess
import tempfile
import threading

import bpy


def _numpy_for_old_importers():
    """Debian's Blender 3.4 glTF importer still uses `numpy.bool`, which the numpy beside it
    (1.24+) no longer has: without it every import of the painted GLB fails."""
    try:
        import numpy
    except ImportError:
        return
    if not hasattr(numpy, "bool"):
        numpy.bool = bool


_numpy_for_old_importers()

INSTALL_HINT = (
    "matany was not found: install it with `cargo install --path crates/cli` from a matany "
    "checkout (or put the `matany` binary on PATH), or set its path in the add-on's preferences"
)

# The name of the UV map the painted maps use, where matany made a new atlas.
PAINTED_UV = "matany"


def find_binary(configured):
    """The matany binary: the one the preferences name, else `matany` on PATH; None if neither."""
    if configured:
        path = bpy.path.abspath(configured)
        return path if os.path.isfile(path) and os.access(path, os.X_OK) else None
    return shutil.which("matany")


def paint_arguments(settings, pins):
    """`matany paint` arguments from the panel's settings (a dict) and pinned materials."""
    args = []
    if settings.get("prompt"):
        args += ["--prompt", settings["prompt"]]
    if settings.get("input_kind", "auto") != "auto":
        args += ["--input-kind", settings["input_kind"]]
    if settings.get("views", "default") != "default":
        args += ["--views", settings["views"]]
    if settings.get("uv_size"):
        args += ["--uv-size", str(settings["uv_size"])]
    args += ["--seed", str(settings.get("seed", 0))]
    model = settings.get("model") or "compact"
    if model != "compact":
        args += ["--model", bpy.path.abspath(model)]
        if settings.get("preset") and settings["preset"] != "default":
            args += ["--preset", settings["preset"]]
    if settings.get("device") and settings["device"] != "cpu":
        args += ["--device", settings["device"]]
    for part, material in pins:
        if part and material:
            args += ["--part-material", f"{part}={material}"]
    return args


def _base_name(name):
    """A name without the ".001" Blender adds when it is taken."""
    return re.sub(r"\.\d{3}$", "", name)


class Job:
    """One `matany paint` run over `objects` (exported together, as one scene)."""

    def __init__(self, context, objects, binary, arguments, import_as_new=False):
        self.objects = list(objects)
        self.names = [o.name for o in self.objects]
        self.import_as_new = import_as_new
        self.stage = "export"
        self.done = 0
        self.total = 0
        self.result = None  # the last JSON line: {"event": "done"|"error", ...}
        self.stderr = []
        self.dir = tempfile.mkdtemp(prefix="matany-blender-")
        self.input = os.path.join(self.dir, "input.glb")
        self.output = os.path.join(self.dir, "painted")
        self._export(context)
        cmd = [binary, "paint", self.input, "-o", self.output, "--progress", "json"] + arguments
        self.process = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
        self._lines = queue.Queue()
        self._readers = [threading.Thread(target=self._read, args=(stream, progress), daemon=True) for stream, progress in ((self.process.stdout, True), (self.process.stderr, False))]
        for r in self._readers:
            r.start()

    def _export(self, context):
        """The objects, as they are (modifiers not applied: the painted mesh replaces none of
        them), with their materials, UVs and transforms, to the job's GLB."""
        saved = _selection(context)
        try:
            _select(context, self.objects, self.objects[0])
            bpy.ops.export_scene.gltf(filepath=self.input, export_format="GLB", use_selection=True, export_apply=False)
        finally:
            _select(context, *saved)

    def _read(self, stream, progress):
        for line in stream:
            if progress:
                self._lines.put(line)
            else:
                self.stderr.append(line.rstrip("\n"))

    def poll(self):
        """Takes the progress lines that arrived; True while the run goes on."""
        ended = self.process.poll() is not None
        if ended:
            # Its last lines may still be in the pipes: the readers end at their end.
            for r in self._readers:
                r.join(timeout=10)
        while True:
            try:
                line = self._lines.get_nowait()
            except queue.Empty:
                break
            try:
                event = json.loads(line)
            except ValueError:
                continue
            kind = event.get("event")
            if kind in ("stage", "progress"):
                self.stage = event.get("stage", self.stage)
                self.done = event.get("done", 0)
                self.total = event.get("total", 0)
            elif kind in ("done", "error"):
                self.result = event
        if not ended:
            return True
        if self.result is None:
            self.result = {"event": "error", "exit_code": self.process.returncode, "message": self.error_text()}
        return False

    def wait(self, timeout=None):
        """Blocks until the run ends (a headless caller's loop)."""
        self.process.wait(timeout=timeout)
        while self.poll():
            pass

    @property
    def fraction(self):
        return self.done / self.total if self.total else 0.0

    @property
    def succeeded(self):
        return self.result is not None and self.result.get("event") == "done"

    def error_text(self):
        if self.result and self.result.get("message"):
            return self.result["message"]
        errors = [l for l in self.stderr if l.startswith("error:")]
        return (errors[-1][len("error: "):] if errors else "\n".join(self.stderr[-5:])) or f"matany exited with {self.process.returncode}"

    def report(self):
        """report.json of a finished run, or None."""
        try:
            with open(os.path.join(self.output, "report.json")) as f:
                return json.load(f)
        except (OSError, ValueError):
            return None

    def cancel(self):
        """Ends the run (SIGTERM: matany stops at its next check and writes nothing) and
        removes its files."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.cleanup()

    def cleanup(self):
        shutil.rmtree(self.dir, ignore_errors=True)

    def apply(self, context):
        """Imports the painted GLB and gives its materials to the original objects (or keeps
        the painted objects beside them). Returns the objects that now carry the painting."""
        before = set(bpy.data.objects)
        saved = _selection(context)
        bpy.ops.import_scene.gltf(filepath=os.path.join(self.output, "model.glb"))
        imported = [o for o in bpy.data.objects if o not in before]
        try:
            painted = {}
            for o in imported:
                name = o.name
                while name not in self.names and _base_name(name) != name:
                    name = _base_name(name)
                if name in self.names and o.type == "MESH":
                    painted[name] = o
            if self.import_as_new:
                for name, o in painted.items():
                    o.name = f"{name}.matany"
                keep = set(painted.values())
                for o in imported:
                    if o not in keep:
                        bpy.data.objects.remove(o)
                return list(keep)
            unwrapped = bool((self.report() or {}).get("unwrapped"))
            done = []
            for original in self.objects:
                source = painted.get(original.name)
                if source is not None and original.type == "MESH":
                    _take_materials(context, original, source, unwrapped)
                    done.append(original)
            return done
        finally:
            if not self.import_as_new:
                for o in imported:
                    mesh = o.data if o.type == "MESH" else None
                    bpy.data.objects.remove(o)
                    if mesh is not None and mesh.users == 0:
                        bpy.data.meshes.remove(mesh)
                # The import selected what it made: the user's selection comes back.
                _select(context, *saved)


def _view_layer_objects(context):
    # Objects removed since the view layer's last update read as None until the next.
    context.view_layer.update()
    return [o for o in context.view_layer.objects if o is not None]


def _selection(context):
    """The selected objects and the active one."""
    return [o for o in _view_layer_objects(context) if o.select_get()], context.view_layer.objects.active


def _select(context, objects, active):
    """Selects exactly `objects`, with `active` active."""
    for o in _view_layer_objects(context):
        o.select_set(o in objects)
    context.view_layer.objects.active = active


def _take_materials(context, original, source, unwrapped):
    """`original` keeps its mesh, name, transform, parent, modifiers and UV maps; its slots
    take the painted materials (by slot name), and where matany made a new atlas the painted
    UV map is added (transferred from the painted copy, which has the same surface) and the
    painted textures read it."""
    by_name = {}
    for slot in source.material_slots:
        if slot.material is not None:
            by_name.setdefault(_base_name(slot.material.name), slot.material)
    fallback = next(iter(by_name.values()), None)
    mesh = original.data
    if not mesh.materials:
        mesh.materials.append(fallback)
    for i, slot in enumerate(original.material_slots):
        wanted = _base_name(slot.material.name) if slot.material is not None else None
        new = by_name.get(wanted) or fallback
        if new is not None:
            original.material_slots[i].material = new
            # The painted material now belongs to the original; keep the slot's name.
            if wanted and new.name != wanted:
                new.name = wanted + ".matany"
    if unwrapped:
        _transfer_uvs(context, original, source)
        for material in {s.material for s in original.material_slots if s.material is not None}:
            _read_uv_map(material, PAINTED_UV)


def _transfer_uvs(context, target, source):
    """Adds `source`'s UVs to `target` as PAINTED_UV: each corner takes the UV of the same
    point of the painted copy's nearest face (the surfaces coincide in world space)."""
    mesh = target.data
    painted_layer = source.data.uv_layers.active
    if painted_layer is None:
        return
    # Layers are matched by name: the painted copy's is renamed to the one it becomes.
    painted_layer.name = PAINTED_UV
    previous_active = mesh.uv_layers.active.name if mesh.uv_layers.active is not None else None
    render_active = [l.name for l in mesh.uv_layers if l.active_render]
    if mesh.uv_layers.get(PAINTED_UV) is None:
        mesh.uv_layers.new(name=PAINTED_UV)
    mod = target.modifiers.new(name="matany UV", type="DATA_TRANSFER")
    mod.object = source
    mod.use_loop_data = True
    mod.data_types_loops = {"UV"}
    mod.loop_mapping = "POLYINTERP_NEAREST"
    mod.layers_uv_select_src = PAINTED_UV
    mod.layers_uv_select_dst = "NAME"
    with context.temp_override(object=target, active_object=target):
        bpy.ops.object.modifier_move_to_index(modifier=mod.name, index=0)
        bpy.ops.object.modifier_apply(modifier=mod.name)
    if previous_active is not None and mesh.uv_layers.get(previous_active) is not None:
        mesh.uv_layers.active = mesh.uv_layers[previous_active]
    for l in mesh.uv_layers:
        if l.name in render_active:
            l.active_render = True


def _read_uv_map(material, uv_name):
    """Every image texture of `material` reads the UV map `uv_name`."""
    if not material.use_nodes:
        return
    tree = material.node_tree
    for node in list(tree.nodes):
        if node.type == "TEX_IMAGE" and not node.inputs["Vector"].is_linked:
            uv = tree.nodes.new("ShaderNodeUVMap")
            uv.uv_map = uv_name
            uv.location = (node.location.x - 200, node.location.y)
            tree.links.new(uv.outputs["UV"], node.inputs["Vector"])


def findings(report):
    """The lines of a report.json the panel shows: the input kind and why, each part's
    material and why, and what fell back."""
    if not report:
        return []
    lines = [f"input: {report.get('input_kind', '?')} — {report.get('input_kind_reason', '')}"]
    textured = report.get("part_materials")
    parts = (textured.get("parts") if isinstance(textured, dict) else textured) or (report.get("procedural") or {}).get("assignments") or []
    for p in parts:
        material = p.get("material") or "constants"
        lines.append(f"{p.get('part', '?')}: {material} ({p.get('reason', '')})")
    for f in report.get("fallbacks") or []:
        lines.append(f"note: {f}")
    return lines
