# A .blend with the example barrel, for screenshot.py (opening a file skips the splash).
import bpy, sys
argv = sys.argv[sys.argv.index("--") + 1:]
OBJ, BLEND = argv
for o in list(bpy.data.objects): bpy.data.objects.remove(o)
bpy.ops.wm.obj_import(filepath=OBJ)
b = bpy.context.selected_objects[0]
b.name = "Barrel"
bpy.ops.wm.save_as_mainfile(filepath=BLEND)
