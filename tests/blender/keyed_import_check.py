"""Run inside Blender (background): import a .glb with Blender's own glTF importer and write,
per fcurve of the imported actions, its data path, array index, keyframe count, key frames,
values and interpolation modes, and the armature's bone heads in world space at the frames
asked for (Blender's own evaluation of the imported curves), as JSON. argv after `--`: the
add-on zip (`rig blender-addon`: its fix for Debian's numpy is what lets the importer run),
the .glb, the output path, then the frames (floats) at which to read the heads."""

import json
import sys

import bpy

zip_path, glb, out, *frames = sys.argv[sys.argv.index("--") + 1 :]
bpy.ops.preferences.addon_install(filepath=zip_path, overwrite=True)
bpy.ops.preferences.addon_enable(module="tangible_rig")
import tangible_rig  # noqa: E402  (installed just above)

for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj)
tangible_rig.numpy_aliases_for_the_gltf_importer()
bpy.ops.import_scene.gltf(filepath=glb)
scene = bpy.context.scene
fps = scene.render.fps / scene.render.fps_base
curves = []
for action in bpy.data.actions:
    for fc in action.fcurves:
        points = fc.keyframe_points
        curves.append(
            {
                "action": action.name,
                "data_path": fc.data_path,
                "index": fc.array_index,
                "count": len(points),
                "frames": [p.co[0] for p in points],
                "values": [p.co[1] for p in points],
                "interpolation": [p.interpolation for p in points],
            }
        )
armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
heads = []
for frame in map(float, frames):
    scene.frame_set(int(frame), subframe=frame - int(frame))
    world = armature.matrix_world
    heads.append({pb.name: list(world @ pb.head) for pb in armature.pose.bones})
with open(out, "w", encoding="utf-8") as f:
    json.dump({"fps": fps, "curves": curves, "heads": heads}, f)
