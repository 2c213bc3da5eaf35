"""The character: transforms, skeleton, FK/IK, skinning, weights, formats, mapping, live pipeline,
viewer and CLI. Conventions are stated once in `rig.transforms` and followed everywhere."""

__version__ = "0.1.0"
