"""Shared test fixtures. Tests use the real assets in ../shared/assets by that relative path."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ASSETS = (ROOT / ".." / "shared" / "assets").resolve()


@pytest.fixture(scope="session")
def assets() -> Path:
    """The shared real-world assets folder (glTF, BVH, mesh files made by others)."""
    if not ASSETS.is_dir():
        raise RuntimeError(
            f"test assets not found at {ASSETS}: the project expects ../shared/assets beside it"
        )
    return ASSETS
