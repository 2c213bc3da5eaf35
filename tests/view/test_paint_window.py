"""Weight painting in `rig view` as a user runs it (subprocesses): W under a real window on
Xvfb shows the heat map, and a scripted W then E saves the painted character as a .glb that
loads again."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from tests.support.cli import rig, rig_env


def _heat_pixels(path: Path) -> dict[str, int]:
    """Counts of the heat map's saturated colours (blue: weight 0, green: 0.5) in a snapshot."""
    image = np.asarray(Image.open(path).convert("RGB")).astype(int)
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return {
        "blue": int(((b > 140) & (r < 30) & (g < 40)).sum()),
        "green": int(((g > 120) & (r < 80) & (b < 100)).sum()),
    }


def test_w_shows_the_heat_map_in_a_window_under_xvfb(tmp_path, x_display) -> None:
    env = rig_env(DISPLAY=x_display, WAYLAND_DISPLAY=None)
    plain = rig("view", "--frames", "8", "--size", "640x360", "--snapshot", "plain.png",
                cwd=tmp_path, env=env, timeout=180)  # fmt: skip
    assert plain.returncode == 0, plain.stderr
    painted = rig("view", "--frames", "8", "--size", "640x360", "--snapshot", "paint.png",
                  "--keys", "2:w", cwd=tmp_path, env=env, timeout=180)  # fmt: skip
    assert painted.returncode == 0, painted.stderr
    before, after = _heat_pixels(tmp_path / "plain.png"), _heat_pixels(tmp_path / "paint.png")
    assert before["blue"] < 50, before  # the lit skin has no heat-map blue
    assert after["blue"] > 2000 and after["green"] > 50, after


def test_scripted_keys_paint_mode_and_save_offscreen(tmp_path) -> None:
    from rig.formats import default_character, load_character
    from tests.session.gltf_validator import validate

    env = rig_env(DISPLAY=None, WAYLAND_DISPLAY=None)
    r = rig("view", "--offscreen", "--frames", "6", "--size", "320x240", "--keys", "1:w,2:x,3:e",
            cwd=tmp_path, env=env, timeout=180)  # fmt: skip
    assert r.returncode == 0, r.stderr
    saved = list(tmp_path.glob("*-painted.glb"))
    assert len(saved) == 1 and f"weights saved: {saved[0]}" in r.stderr
    reloaded, original = load_character(saved[0]), default_character()
    assert reloaded.skeleton.names == original.skeleton.names
    assert reloaded.num_vertices == original.num_vertices
    issues = validate(saved[0])
    assert issues["numErrors"] == 0, issues["messages"]
