"""Key poses from the puppet and a timeline of them (issue 13).

keys      `Key`, `KeyedAnimation`: per-bone keys (time, local rotation, root translation,
          interpolation), immutable
curves    evaluation at any times: step, slerp, monotone cubic (`compile_keys`)
edits     the undoable edits (capture, delete, move, insert, interpolation)
project   `AnimationProject`: the state, undo/redo, the JSON project file
capture   `PoseHistory`: the last ~100 ms of live poses, averaged into a key
files     glTF (keys as keys: STEP/LINEAR/CUBICSPLINE samplers) and BVH out, glTF keys in
session   `AnimateSession`: the viewer's animate mode (live puppet, captures, playback)
"""
