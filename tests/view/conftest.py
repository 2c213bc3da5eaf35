"""Fixtures of the viewer tests: one EGL context per session (never a GLX one in this process:
window tests run `rig view` in a subprocess, on `x_display`), test characters and a
twisted-cylinder rig."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from rig.character import Character, SkinnedMesh
from rig.skeleton import Skeleton


@pytest.fixture(scope="session")
def gl():
    moderngl = pytest.importorskip("moderngl")
    try:
        ctx = moderngl.create_standalone_context(require=330, backend="egl")
    except Exception as exc:  # no EGL / Mesa on this machine
        if os.environ.get("CI"):  # CI installs Mesa: a missing context there is a failure
            pytest.fail(f"no EGL OpenGL 3.3 context: {exc}")
        pytest.skip(f"no EGL OpenGL 3.3 context: {exc}")
    yield ctx
    ctx.release()


def cylinder_character(
    segments: int = 32, rings: int = 61, height: float = 1.2, radius: float = 0.12
) -> Character:
    """An upright open cylinder (Y up, base at y=0) on a 3-joint chain at y = 0, h/2, h; the
    vertices blend smoothly between the lower and the middle bone around the middle joint."""
    ys = np.linspace(0.0, height, rings)
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    y, a = np.meshgrid(ys, angles, indexing="ij")
    positions = np.stack([radius * np.cos(a), y, radius * np.sin(a)], -1).reshape(-1, 3)
    normals = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], -1).reshape(-1, 3)
    r, s = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    v00 = r * segments + s
    v01 = r * segments + (s + 1) % segments
    v10, v11 = v00 + segments, v01 + segments
    faces = np.concatenate(
        [np.stack([v00, v10, v01], -1).reshape(-1, 3), np.stack([v01, v10, v11], -1).reshape(-1, 3)]
    )
    half = height / 2.0
    # weight of the middle bone ramps from 0 to 1 over [0.3 h, 0.7 h]
    upper = np.clip((positions[:, 1] - 0.3 * height) / (0.4 * height), 0.0, 1.0)
    joints = np.tile(np.array([0, 1], dtype=np.uint16), (len(positions), 1))
    weights = np.stack([1.0 - upper, upper], -1)
    inverse_bind = np.tile(np.eye(4), (3, 1, 1))
    inverse_bind[:, 1, 3] = [0.0, -half, -height]
    skeleton = Skeleton(
        names=("base", "middle", "tip"),
        parents=np.array([-1, 0, 1]),
        rest_translations=np.array([[0.0, 0.0, 0.0], [0.0, half, 0.0], [0.0, half, 0.0]]),
        rest_rotations=np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)),
        rest_scales=np.ones((3, 3)),
        inverse_bind=inverse_bind,
    )
    mesh = SkinnedMesh(
        "cylinder",
        positions.astype(np.float32),
        normals.astype(np.float32),
        faces.astype(np.uint32),
        joints,
        weights.astype(np.float32),
        base_color=np.array([0.7, 0.5, 0.4, 1.0], dtype=np.float32),
    )
    return Character("twist cylinder", skeleton, [mesh])


@pytest.fixture(scope="session")
def cylinder() -> Character:
    return cylinder_character()


@pytest.fixture(scope="module")
def x_display():
    """A display for window tests: $DISPLAY if set, else an Xvfb started here."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        if os.environ.get("CI"):  # .ci/run installs xvfb: a missing one there is a failure
            pytest.fail("no DISPLAY and no Xvfb")
        pytest.skip("no DISPLAY and no Xvfb (apt install xvfb xauth)")
    for number in range(91, 120):
        if (
            not Path(f"/tmp/.X11-unix/X{number}").exists()
            and not Path(f"/tmp/.X{number}-lock").exists()
        ):
            break
    proc = subprocess.Popen(
        [xvfb, f":{number}", "-screen", "0", "1600x1000x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 10
        while not Path(f"/tmp/.X11-unix/X{number}").exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.skip("Xvfb did not start")
            time.sleep(0.05)
        yield f":{number}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)
