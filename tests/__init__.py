"""Tangible Rig test suite (run with `python3 -m pytest`)."""
