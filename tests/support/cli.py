"""`rig` run as a user runs it from the checkout: `python -m rig ...` in a subprocess.

The wheel installed into a fresh venv is tests/install's business (tests/install/procs.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

from tests.support.paths import ROOT


def rig_env(base: Mapping[str, str] | None = None, **changes: str | None) -> dict[str, str]:
    """The environment of a `rig` child: `base` (default: this process's) with the checkout
    first on PYTHONPATH, RIG_DEBUG unset (errors are the user's one-line messages, no
    traceback), RIG_NO_PROGRESS set (no progress bars on stderr), then `changes` (None: unset
    that variable)."""
    env = dict(os.environ if base is None else base)
    env.pop("RIG_DEBUG", None)
    env["RIG_NO_PROGRESS"] = "1"
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    for name, value in changes.items():
        if value is None:
            env.pop(name, None)
        else:
            env[name] = value
    return env


def rig(
    *args: object,
    timeout: float = 120.0,
    stdin: str | None = None,
    env: Mapping[str, str] | None = None,
    cwd: Path = ROOT,
) -> subprocess.CompletedProcess[str]:
    """`python -m rig ARGS` in `cwd`: its exit status and text output. `env`: the child's
    environment (default `rig_env()`)."""
    return subprocess.run(
        [sys.executable, "-m", "rig", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=rig_env() if env is None else dict(env),
        input=stdin,
        check=False,
    )


def assert_clean_failure(result: subprocess.CompletedProcess[str], *words: str) -> None:
    """`rig` failed the way a user should see it: non-zero status, no traceback, a `rig:
    error:` (or usage) message on stderr that names every one of `words`."""
    assert result.returncode != 0, result
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout, result.stderr
    assert result.stderr.startswith("rig: error:") or "usage:" in result.stderr, result.stderr
    for word in words:
        assert word in result.stderr, result.stderr
