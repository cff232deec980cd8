# SPDX-License-Identifier: MIT OR Apache-2.0
"""matany in Blender: paint physically based materials onto the selected objects, offline.

The 3D view's sidebar (N) has a matany tab: the prompt and settings, the materials to pin to
the active object's slots, and Paint Selected. The run happens in a `matany` subprocess;
Blender stays responsive, the status bar shows the stage and percentage, Esc cancels. The
painted materials go onto the original objects (names, transforms, parents, modifiers and UV
maps kept; one undo step restores them), or beside them as new objects.
"""

bl_info = {
    "name": "matany",
    "author": "matany developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > matany",
    "description": "Physically based materials for any mesh, painted offline by matany",
    "doc_url": "https://example.invalid/matany/docs/blender.md",
    "category": "Material",
}

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, IntProperty, PointerProperty, StringProperty

from . import core

KINDS = [
    ("auto", "Auto", "Detect from the textures"),
    ("textureless", "Texture-less", "No appearance: materials from the prompt and parts"),
    ("albedo", "Albedo", "The base colour is an albedo: kept texel for texel"),
    ("scanned", "Scanned", "Real light baked into the base colour: fitted and divided out"),
    ("generated", "Generated", "Fake light baked in by a generator"),
]
VIEWS = [
    ("default", "Default", "matany's default views"),
    ("6", "6 views", "The six-view set"),
    ("10", "10 views", "The ten Objaverse views"),
    ("shapenet10", "10 ShapeNet views", "The ten ShapeNet views"),
]
PRESETS = [
    ("default", "Default", "The released weights' default settings"),
    ("reference", "Reference", "The reference implementation's settings"),
    ("fast", "Fast", "Fewer views and steps"),
]


class MatanyPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    binary: StringProperty(name="matany binary", subtype="FILE_PATH", description="Path to the matany binary (empty: `matany` on PATH)")

    def draw(self, context):
        self.layout.prop(self, "binary")
        if core.find_binary(self.binary) is None:
            self.layout.label(text="matany not found: cargo install --path crates/cli", icon="ERROR")


class MatanyPin(bpy.types.PropertyGroup):
    """A material pinned to a slot (`--part-material SLOT=MATERIAL`)."""

    material: StringProperty(name="Material", description="A library material for this slot (steel, oak, glass, ...); empty: matany decides")


class MatanySettings(bpy.types.PropertyGroup):
    """The panel's settings, saved with the .blend."""

    prompt: StringProperty(name="Prompt", description="What the object is and is made of")
    input_kind: EnumProperty(name="Input", items=KINDS, default="auto")
    views: EnumProperty(name="Views", items=VIEWS, default="default")
    uv_size: IntProperty(name="Texture size", default=1024, min=64, max=8192)
    seed: IntProperty(name="Seed", default=0, min=0)
    model: StringProperty(name="Model", default="compact", description="compact (built in), or a folder of the released weights", subtype="FILE_PATH")
    preset: EnumProperty(name="Preset", items=PRESETS, default="default")
    device: StringProperty(name="Device", default="cpu", description="cpu, cuda, cuda:N or metal (released weights)")
    import_as_new: BoolProperty(name="As new objects", default=False, description="Import the painted objects beside the originals instead of painting the originals")
    each_object: BoolProperty(name="One object at a time", default=False, description="Paint each selected object on its own, one after another")
    pins: CollectionProperty(type=MatanyPin)
    # What the last run said.
    status: StringProperty(default="")
    findings: StringProperty(default="")

    def as_dict(self):
        return {k: getattr(self, k) for k in ("prompt", "input_kind", "views", "uv_size", "seed", "model", "preset", "device")}


def _binary(context):
    prefs = context.preferences.addons[__package__].preferences
    return core.find_binary(prefs.binary)


class MATANY_OT_sync_slots(bpy.types.Operator):
    """List the active object's material slots, to pin materials to them"""

    bl_idname = "matany.sync_slots"
    bl_label = "List slots"
    bl_options = {"INTERNAL"}

    def execute(self, context):
        settings = context.scene.matany
        obj = context.active_object
        names = [s.material.name for s in obj.material_slots if s.material] if obj else []
        kept = {p.name: p.material for p in settings.pins}
        settings.pins.clear()
        for n in names:
            p = settings.pins.add()
            p.name = n
            p.material = kept.get(n, "")
        return {"FINISHED"}


class MATANY_OT_paint_selected(bpy.types.Operator):
    """Paint materials onto the selected mesh objects with matany (Esc cancels)"""

    bl_idname = "matany.paint_selected"
    bl_label = "Paint Selected"
    bl_options = {"REGISTER", "UNDO"}

    _timer = None

    @classmethod
    def poll(cls, context):
        return any(o.type == "MESH" for o in context.selected_objects)

    def _setup(self, context):
        """The groups to paint and the binary; False (with a report) when matany is missing."""
        self.binary = _binary(context)
        if self.binary is None:
            self.report({"ERROR"}, core.INSTALL_HINT)
            return False
        settings = context.scene.matany
        objects = [o for o in context.selected_objects if o.type == "MESH"]
        self.groups = [[o] for o in objects] if settings.each_object else [objects]
        self.painted = []
        self.failed = []
        self.job = None
        return True

    def execute(self, context):
        """Paints without the modal loop, blocking until done: for scripts
        (`bpy.ops.matany.paint_selected()`) and background Blender."""
        if not self._setup(context):
            return {"CANCELLED"}
        while self.groups:
            if not self._start_next(context):
                continue
            self.job.wait()
            self._complete(context)
        return self._result(context)

    def invoke(self, context, event):
        if not self._setup(context):
            return {"CANCELLED"}
        while not self._start_next(context):
            if not self.groups:
                return self._result(context)
        self._timer = context.window_manager.event_timer_add(0.2, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _start_next(self, context):
        settings = context.scene.matany
        group = self.groups.pop(0)
        pins = [(p.name, p.material) for p in settings.pins]
        try:
            self.job = core.Job(context, group, self.binary, core.paint_arguments(settings.as_dict(), pins), settings.import_as_new)
        except (OSError, RuntimeError) as e:
            self.failed.append(f"{', '.join(o.name for o in group)}: {e}")
            return False
        return True

    def _complete(self, context):
        """Brings a finished run's painting into the scene, or records why it failed."""
        job, settings = self.job, context.scene.matany
        if job.succeeded:
            try:
                self.painted += job.apply(context)
                settings.findings = "\n".join(core.findings(job.report()))
            except RuntimeError as e:
                self.failed.append(f"{', '.join(job.names)}: the painted GLB could not be imported: {e}")
        else:
            settings.findings = ""
            self.failed.append(f"{', '.join(job.names)}: {job.error_text()}")
        job.cleanup()
        self.job = None

    def _result(self, context):
        settings = context.scene.matany
        settings.status = f"painted {len(self.painted)} object(s)" + (f", {len(self.failed)} failed" if self.failed else "")
        for f in self.failed:
            self.report({"ERROR"}, f"matany could not paint {f}")
        return {"FINISHED"} if self.painted else {"CANCELLED"}

    def modal(self, context, event):
        settings = context.scene.matany
        if event.type == "ESC":
            self.job.cancel()
            self.job = None
            self._finish(context)
            settings.status = "cancelled"
            self.report({"WARNING"}, "matany: cancelled; the scene is as it was")
            return {"FINISHED"} if self.painted else {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if self.job is not None and self.job.poll():
            settings.status = f"{self.job.stage} {round(100 * self.job.fraction)}%"
            context.workspace.status_text_set(f"matany: {settings.status} — Esc to cancel")
            _redraw(context)
            return {"RUNNING_MODAL"}
        if self.job is not None:
            self._complete(context)
        while self.groups:
            if self._start_next(context):
                return {"RUNNING_MODAL"}
        self._finish(context)
        return self._result(context)

    def _finish(self, context):
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        context.workspace.status_text_set(None)
        _redraw(context)


def _redraw(context):
    for area in context.screen.areas if context.screen else []:
        if area.type == "VIEW_3D":
            area.tag_redraw()


class MATANY_PT_panel(bpy.types.Panel):
    bl_label = "matany"
    bl_idname = "MATANY_PT_panel"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "matany"

    def draw(self, context):
        layout = self.layout
        s = context.scene.matany
        layout.prop(s, "prompt")
        layout.prop(s, "input_kind")
        col = layout.column(align=True)
        col.prop(s, "views")
        col.prop(s, "uv_size")
        col.prop(s, "seed")
        col = layout.column(align=True)
        col.prop(s, "model")
        if s.model not in ("", "compact"):
            col.prop(s, "preset")
            col.prop(s, "device")
        box = layout.box()
        row = box.row()
        row.label(text="Pinned materials")
        row.operator(MATANY_OT_sync_slots.bl_idname, text="", icon="FILE_REFRESH")
        for p in s.pins:
            box.prop(p, "material", text=p.name)
        layout.prop(s, "import_as_new")
        layout.prop(s, "each_object")
        layout.operator(MATANY_OT_paint_selected.bl_idname, icon="BRUSH_DATA")
        if s.status:
            layout.label(text=s.status)
        for line in s.findings.splitlines():
            layout.label(text=line)


CLASSES = (MatanyPreferences, MatanyPin, MatanySettings, MATANY_OT_sync_slots, MATANY_OT_paint_selected, MATANY_PT_panel)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.matany = PointerProperty(type=MatanySettings)


def unregister():
    del bpy.types.Scene.matany
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
