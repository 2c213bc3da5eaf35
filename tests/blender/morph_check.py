"""Run inside real Blender by tests/blender/test_morph_blender.py (not collected by pytest):

    blender --background --factory-startup --python-exit-code 1 --python morph_check.py --
        MODEL.gltf|glb TIMES_JSON OUT.json

Imports MODEL with Blender's own glTF importer (morph targets become shape keys, the weights
animation an Action on the shape keys), then for each time (seconds) sets the scene there
(frame and subframe at the scene's frame rate) and writes to OUT.json, per mesh object, the
evaluated mesh's vertices in world space (Blender's axes, Z up) and the shape key values: the
independent evaluation the test compares with ours.
"""

import json
import math
import sys
import warnings

import bpy

model, times_json, out_path = sys.argv[sys.argv.index("--") + 1 :]
times = json.loads(times_json)

for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj)
import numpy  # noqa: E402

with warnings.catch_warnings():  # Debian's numpy 1.24 under Blender 3.4.1's importer
    warnings.simplefilter("ignore")
    if not hasattr(numpy, "bool"):
        numpy.bool = numpy.bool_
bpy.ops.import_scene.gltf(filepath=model)
scene = bpy.context.scene
fps = scene.render.fps / scene.render.fps_base
meshes = [o for o in bpy.data.objects if o.type == "MESH"]
result = {"fps": fps, "objects": []}
for obj in meshes:
    keys = obj.data.shape_keys
    entry = {
        "name": obj.name,
        "shape_keys": [] if keys is None else [k.name for k in keys.key_blocks[1:]],
        "frames": [],
    }
    for t in times:
        frame = t * fps
        whole = math.floor(frame)
        scene.frame_set(int(whole), subframe=frame - whole)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        world = evaluated.matrix_world
        points = [list(world @ v.co) for v in mesh.vertices]
        evaluated.to_mesh_clear()
        values = [] if keys is None else [k.value for k in keys.key_blocks[1:]]
        entry["frames"].append({"time": t, "points": points, "values": values})
    result["objects"].append(entry)
with open(out_path, "w", encoding="utf-8") as f:
    json.dump(result, f)
