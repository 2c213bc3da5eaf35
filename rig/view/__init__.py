"""The live viewer: GPU-skinned character, floor grid, overlays and HUD.

Modules:

    contracts   what the viewer needs from a pose source, a playback and a recorder (Protocols)
    app         `Viewer` (state, input, the frame) and `run_viewer`, the entry point
    keys        the key bindings and the help panel's rows
    hud_panel   what the HUD says: status lines, message, help, timeline
    stats       per-frame statistics and the `--stats` JSON
    loop        `FrameLoop` (scripted keys, end, frame-rate cap) and PNG snapshots
    sources     pose sources without a device: rest pose, animation clips, take playback
    renderer    GPU skinning (transform feedback), shading, overlays
    geometry    what the renderer uploads, prepared on the CPU (vertex layout, triangle order)
    camera      orbit camera; hud: font atlas and text quads
    offscreen   EGL, snapshot, video, stats; window: moderngl-window (the only module that
                opens a window)

Importing `rig.view` or `rig.view.renderer` never creates an OpenGL context.
"""
