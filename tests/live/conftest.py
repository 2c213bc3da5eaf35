"""Fixtures of the live-pipeline tests: an empty config folder for every test, the humanoid."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.character import Character
from tests.support.humanoid import humanoid_character


@pytest.fixture(autouse=True)
def _empty_config(cfg: Path) -> Path:
    return cfg


@pytest.fixture
def character() -> Character:
    """The hand-built humanoid skeleton (tests/support/humanoid.py), no meshes."""
    return humanoid_character()
