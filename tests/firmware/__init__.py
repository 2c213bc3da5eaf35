"""The firmware under the real micropython binary, and the simulated armature (firmware/, device.sim)."""
