"""Sessions: record, replay, export (device/recording.py, rig/session.py)."""
