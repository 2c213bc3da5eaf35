"""The Blender add-on (`rig blender-addon -o tangible_rig.zip`).

`tangible_rig_addon/` is the add-on's own source, shipped as package data; it runs inside
Blender's Python, where our package is not installed, so `addon_zip.build_addon_zip` writes
into the zip, at build time and from their one source, what it needs of ours: the pose stream
codec and client (rig/stream/protocol.py, client.py) and the joint alias table
(rig.formats.retarget.ALIASES). Nothing here imports `bpy`; only the add-on's files do.
"""
