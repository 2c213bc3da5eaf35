"""Session fixtures of the install tests: the project built as a wheel (from a copy of the
checkout, so the build leaves nothing in it) and a fresh venv with that wheel and its
dependencies from the package index (no extras), shared by every test that needs one."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.install.procs import ROOT, private_dir

PIP_ENV = {"PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_NO_INPUT": "1"}


@dataclass(frozen=True)
class BuiltWheel:
    path: Path  # the .whl
    source: Path  # the copy of the checkout it was built from


@dataclass(frozen=True)
class WheelVenv:
    root: Path
    bin: Path  # venv/bin: rig, python, micropython

    def env(self, tmp_path: Path, **extra: str) -> dict[str, str]:
        """An environment as a user's unactivated shell has it: a PATH without the venv's bin
        (and without this interpreter's, so no other micropython or rig is found), no
        PYTHONPATH, and temp/runtime/config folders in `tmp_path`."""
        env = {
            "HOME": os.environ.get("HOME", str(tmp_path)),
            "PATH": "/usr/bin:/bin",
            "LANG": "C.UTF-8",
            "TMPDIR": str(private_dir(tmp_path / "tmp")),
            "XDG_RUNTIME_DIR": str(private_dir(tmp_path / "run")),
            "RIG_CONFIG_DIR": str(private_dir(tmp_path / "config")),
            "RIG_NO_PROGRESS": "1",
        }
        env.update(extra)
        return env


def _run(cmd: list[str], what: str, **kwargs) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True, **kwargs)
    if done.returncode != 0:
        pytest.fail(
            f"{what} failed ({done.returncode}):\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        )


@pytest.fixture(scope="session")
def built_wheel(tmp_path_factory) -> BuiltWheel:
    base = tmp_path_factory.mktemp("wheel")
    source = base / "source"
    shutil.copytree(
        ROOT,
        source,
        ignore=shutil.ignore_patterns(
            ".*", "__pycache__", "*.pyc", "*.egg-info", "build", "dist", "tests"
        ),
    )
    out = base / "dist"
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(source)],
        "building the wheel",
        cwd=base,
        env={**os.environ, **PIP_ENV},
        timeout=600,
    )
    (wheel,) = out.glob("tangible_rig-*.whl")
    return BuiltWheel(wheel, source)


@pytest.fixture(scope="session")
def wheel_venv(built_wheel, tmp_path_factory) -> WheelVenv:
    root = tmp_path_factory.mktemp("venv") / "venv"
    _run([sys.executable, "-m", "venv", str(root)], "python -m venv", timeout=300)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    _run(
        [str(root / "bin" / "python"), "-m", "pip", "install", "-q", str(built_wheel.path)],
        "installing the wheel with its dependencies",
        cwd=root.parent,
        env={**env, **PIP_ENV},
        timeout=900,
    )
    return WheelVenv(root, root / "bin")
