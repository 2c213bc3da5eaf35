"""Tests of rig.stream (the pose stream, VMC, --to) and `rig stream`."""
