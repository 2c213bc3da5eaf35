"""Sessions: record, replay, export (device.recording, rig.session)."""
