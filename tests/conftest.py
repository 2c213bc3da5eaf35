"""Shared test fixtures. Tests use the real assets in ../shared/assets by that relative path."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.support.paths import ASSETS


@pytest.fixture(scope="session")
def assets() -> Path:
    """The shared real-world assets folder (glTF, BVH, mesh files made by others)."""
    if not ASSETS.is_dir():
        raise RuntimeError(
            f"test assets not found at {ASSETS}: the project expects ../shared/assets beside it"
        )
    return ASSETS


@pytest.fixture(scope="session")
def gl():
    """One EGL OpenGL 3.3 context for the session (never a GLX one in this process: window
    tests run `rig view` in a subprocess). Where EGL is missing the tests that need it skip,
    and under CI that skip is a failure (below)."""
    import moderngl  # a dependency: only a missing EGL skips

    try:
        ctx = moderngl.create_standalone_context(require=330, backend="egl")
    except Exception as exc:  # no EGL / Mesa on this machine
        pytest.skip(f"no EGL OpenGL 3.3 context: {exc}")
    yield ctx
    ctx.release()


@pytest.fixture
def cfg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty user config folder for this test (RIG_CONFIG_DIR; not created): a developer's
    stored calibration or mapping never reaches a test. tests/live and tests/view use it for
    every test."""
    monkeypatch.setenv("RIG_CONFIG_DIR", str(tmp_path / "cfg"))
    return tmp_path / "cfg"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """With CI set (.ci/run sets it), a skipped test is a failure: CI installs everything the
    tests need (EGL, Xvfb, fonts, micropython, the glTF validator), so a skip there means an
    environment guard hid a broken setup. Locally a missing Xvfb still just skips."""
    outcome = yield
    report = outcome.get_result()
    if os.environ.get("CI") and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = f"skipped under CI (CI installs what this needs): {reason}"
