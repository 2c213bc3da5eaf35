"""Rig core: transforms, skeleton, IK, skinning, weights; formats in tests/rig/formats."""
