# blender -b --factory-startup --python check.py -- DIR : imports each export and prints what Blender made of it
import numpy
if not hasattr(numpy, "bool"): numpy.bool = bool  # Debian numpy 1.24 vs Blender 3.4 glTF importer
import bpy, sys, os
d = sys.argv[sys.argv.index("--") + 1]
def clear():
    bpy.ops.wm.read_factory_settings(use_empty=True)
def report(name):
    for ob in bpy.context.scene.objects:
        if ob.type == 'MESH':
            me = ob.data
            cols = [a.name + ":" + a.domain + ":" + a.data_type for a in me.color_attributes] if hasattr(me, "color_attributes") else []
            print(f"RESULT {name}: object {ob.name} mesh verts={len(me.vertices)} faces={len(me.polygons)} colours={cols}")
        elif ob.type == 'CAMERA':
            pass
    cams = [ob for ob in bpy.context.scene.objects if ob.type == 'CAMERA']
    if cams:
        c = cams[0]
        print(f"RESULT {name}: {len(cams)} cameras, first at {tuple(round(v,3) for v in c.matrix_world.translation)} looking {tuple(round(v,3) for v in (c.matrix_world.to_3x3() @ __import__('mathutils').Vector((0,0,-1))))} fov {round(c.data.angle_y,4)}")
for f, op in [("mesh.ply", lambda p: bpy.ops.import_mesh.ply(filepath=p)), ("points.ply", lambda p: bpy.ops.import_mesh.ply(filepath=p)),
              ("mesh.obj", lambda p: bpy.ops.wm.obj_import(filepath=p)), ("mesh.glb", lambda p: bpy.ops.import_scene.gltf(filepath=p)),
              ("points.glb", lambda p: bpy.ops.import_scene.gltf(filepath=p)), ("analytic.glb", lambda p: bpy.ops.import_scene.gltf(filepath=p))]:
    p = os.path.join(d, f)
    if not os.path.exists(p):
        continue
    clear()
    try:
        op(p)
        report(f)
    except Exception as e:
        print(f"RESULT {f}: FAILED {e}")
