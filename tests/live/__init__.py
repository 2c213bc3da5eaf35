"""The live pipeline: mapping, calibration, filters, pins, LivePipeline (rig.live, rig.mapping)."""
