"""The live viewer: GPU-skinned character, floor grid, overlays and HUD.

Modules: `renderer` (GPU skinning, shading, transform feedback), `camera` (orbit camera),
`hud` (font atlas and text), `sources` (rest pose / animation pose sources), `app` (the frame
loop shared by the window and offscreen: keys, HUD, stats), `offscreen` (EGL, snapshot, video,
stats), `window` (moderngl-window; the only module that opens a window).

Importing `rig.view` or `rig.view.renderer` never creates an OpenGL context.
"""
