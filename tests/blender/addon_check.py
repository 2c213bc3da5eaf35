"""Run inside real Blender by tests/blender/test_blender_addon.py (not collected by pytest):

    blender --background --factory-startup --python-exit-code 1 --python addon_check.py --
        ZIP CHARACTER.glb HOST PORT TAKE.mcap RIG OUT.json

Installs and enables the add-on zip, imports the character (glTF), connects the add-on to the
`rig stream` at HOST:PORT, pumps its update function (timers do not run in --background), and
writes to OUT.json what the test compares with our own FK: the bone heads in world space for
frames it applied (by sequence number), the frames it received (a second client of the add-on's
own stream_client, connected at the same time: the server numbers frames for every client
alike), then 2 seconds recorded into an Action: its keys, and the bone heads at some keyed
scene frames with the Action evaluated; last, TAKE.mcap imported through the add-on (RIG is
the `rig` command it runs, set in its preferences): the armature and Action it made.
"""

import json
import sys
import time

import bpy

zip_path, glb, host, port, take, rig_command, out_path = sys.argv[sys.argv.index("--") + 1 :]
port = int(port)

bpy.ops.preferences.addon_install(filepath=zip_path, overwrite=True)
bpy.ops.preferences.addon_enable(module="tangible_rig")
import tangible_rig  # noqa: E402  (installed just above)
from tangible_rig.stream_client import PoseStreamClient  # noqa: E402

for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj)
# Debian's Blender 3.4.1 glTF importer needs numpy.bool back (the add-on's one fix for it)
tangible_rig.numpy_aliases_for_the_gltf_importer()
bpy.ops.import_scene.gltf(filepath=glb)
armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
scene = bpy.context.scene
scene.tangible_rig.armature = armature

frames = {}  # sequence -> what the second client received
watcher = PoseStreamClient(host, port, name="watcher")


def watch():
    for f in watcher.poll():
        frames[f.sequence] = {
            "time_ns": f.time_ns,
            "device_time_us": f.device_time_us,
            "rotations": f.rotations.tolist(),
            "root_translation": f.root_translation.tolist(),
        }


def heads():
    bpy.context.view_layer.update()
    world = armature.matrix_world
    return {pb.name: list(world @ pb.head) for pb in armature.pose.bones}


def pump_until(done, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > deadline:
            raise TimeoutError("the add-on received no frames in time")
        watch()
        tangible_rig.pump(scene)
        time.sleep(0.004)


link = tangible_rig.connect(host, port)
applied = []  # (sequence, heads) for a few frames a while apart, the armature moving
pump_until(lambda: link.last_frame is not None and link.last_frame.device_time_us >= 0)
for _ in range(3):
    seen = link.frames
    pump_until(lambda seen=seen: link.frames >= seen + 20)
    applied.append({"sequence": link.last_frame.sequence, "heads": heads()})

scene.render.fps, scene.render.fps_base = 24, 1.0
scene.frame_current = 10
scene.tangible_rig.recording = True
first = {}


def recorded_two_seconds():
    rec = link.recorder
    if rec is None or not rec.keys:
        return False
    first.setdefault("ns", frames.get(rec.keys[0][1], {}).get("time_ns"))
    last = link.last_frame
    return first["ns"] is not None and last.time_ns - first["ns"] >= 2.0e9


pump_until(recorded_two_seconds)
recorder = link.recorder
driven = list(link.driver.driven)
scene.tangible_rig.recording = False
watch()
tangible_rig.disconnect()
watcher.close()

action = armature.animation_data.action
curves = {}
for fc in action.fcurves:
    curves.setdefault(fc.data_path, {})[fc.array_index] = [list(k.co) for k in fc.keyframe_points]
keyed_heads = []
for frame, sequence in recorder.keys[:: max(1, len(recorder.keys) // 5)]:
    scene.frame_set(frame)
    keyed_heads.append({"frame": frame, "sequence": sequence, "heads": heads()})

bpy.context.preferences.addons["tangible_rig"].preferences.rig_executable = rig_command
imported = tangible_rig.import_take(take, fps=24.0)
imported_action = imported.animation_data.action
imported_frames = sorted({k.co[0] for fc in imported_action.fcurves for k in fc.keyframe_points})

with open(out_path, "w", encoding="utf-8") as f:
    json.dump(
        {
            "blender": bpy.app.version_string,
            "fps": scene.render.fps / scene.render.fps_base,
            "start_frame": recorder.start_frame,
            "driven": driven,
            "applied": applied,
            "keys": recorder.keys,
            "curves": curves,
            "keyed_heads": keyed_heads,
            "frames": frames,
            "action": action.name,
            "imported": {
                "bones": [b.name for b in imported.data.bones],
                "action": imported_action.name,
                "frames": imported_frames,
                "curves": sorted({fc.data_path for fc in imported_action.fcurves}),
            },
        },
        f,
    )
