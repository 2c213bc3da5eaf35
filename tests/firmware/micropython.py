"""Run a test script of this folder (mp_*.py) in the real `micropython` binary."""

from __future__ import annotations

import subprocess
from pathlib import Path

from device.sim import find_micropython

HERE = Path(__file__).resolve().parent


def run_script(name: str, *args: object, timeout: float = 60.0) -> str:
    """The standard output of tests/firmware/NAME run by micropython with ARGS; fails the test
    with the script's stderr when it exits non-zero."""
    out = subprocess.run(
        [find_micropython(), str(HERE / name), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout
