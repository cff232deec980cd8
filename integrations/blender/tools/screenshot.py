# The docs/blender-panel.png screenshot: the example barrel painted from the panel in a real
# Blender under Xvfb (docs/blender.md gives the commands).
import bpy, sys
argv = sys.argv[sys.argv.index("--") + 1:]
ZIP, BIN, OUT = argv
bpy.ops.preferences.addon_install(filepath=ZIP, overwrite=True)
bpy.ops.preferences.addon_enable(module="matany")
bpy.context.preferences.addons["matany"].preferences.binary = BIN
import matany
# For the picture only: the panel at the top of the sidebar's first tab (it has a tab of its own).
for tab in ("Item", "Tool"):
    bpy.utils.register_class(type(f"MATANY_PT_shot_{tab}", (matany.MATANY_PT_panel,), {"bl_idname": f"MATANY_PT_shot_{tab}", "bl_category": tab, "bl_order": 0}))
barrel = bpy.data.objects["Barrel"]
for o in bpy.context.view_layer.objects: o.select_set(o == barrel)
bpy.context.view_layer.objects.active = barrel
s = bpy.context.scene.matany
s.prompt = "a wooden barrel with rusty iron bands"
s.uv_size = 1024
def setup():
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                space = area.spaces.active
                space.show_region_ui = True
                ui = next(r for r in area.regions if r.type == "UI")
                win = next(r for r in area.regions if r.type == "WINDOW")
                with bpy.context.temp_override(window=window, area=area, region=ui):
                    bpy.ops.matany.sync_slots()
                s.pins["iron"].material = "rusty iron"
                with bpy.context.temp_override(window=window, area=area, region=win):
                    bpy.ops.matany.paint_selected()
                    bpy.ops.view3d.view_selected()
                space.shading.type = "MATERIAL"
    return None
def shoot():
    bpy.ops.screen.screenshot(filepath=OUT)
    bpy.ops.wm.quit_blender()
    return None
bpy.app.timers.register(setup, first_interval=1.0)
bpy.app.timers.register(shoot, first_interval=25.0)
