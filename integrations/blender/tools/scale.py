# Scales a PNG by 0.6 with Blender (docs images are kept small).
import bpy, sys
a = sys.argv[sys.argv.index("--") + 1:]
img = bpy.data.images.load(a[0])
w, h = img.size
img.scale(int(w * 0.6), int(h * 0.6))
img.filepath_raw = a[1]
img.file_format = "PNG"
img.save()
