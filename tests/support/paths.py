"""Where things are: the checkout, the shared assets beside it, the protocol vectors."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the repository root
ASSETS = (ROOT / ".." / "shared" / "assets").resolve()  # real-world files made by others
VECTORS = ROOT / "tests" / "vectors"  # protocol.json, invalid_frames.json, constants.json
FIRMWARE = ROOT / "firmware"
