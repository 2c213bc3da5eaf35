"""Registry of running simulated armatures, so `rig devices` and a reconnecting driver find them.

One JSON file per serial number in `platformdirs.user_runtime_dir("tangible-rig")/sims/`:
`{"serial": str, "port": str | None, "usb": "cdc" | "hid", "pid": int}`. `pid` is the process
that owns the simulation's pseudo-terminals; entries whose process is dead are dropped when
listed. Stdlib only apart from platformdirs (with a temp-dir fallback).
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["list_registered", "lookup", "register", "registry_dir", "unregister"]


def registry_dir() -> Path:
    """The folder holding one JSON file per running simulation (created on demand)."""
    try:
        import warnings

        from platformdirs import user_runtime_dir

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # XDG_RUNTIME_DIR unset: platformdirs picks /tmp
            base = Path(user_runtime_dir("tangible-rig"))
    except ImportError:
        base = Path(tempfile.gettempdir()) / f"tangible-rig-{os.getuid()}"
    path = base / "sims"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        path = Path(tempfile.gettempdir()) / f"tangible-rig-{os.getuid()}" / "sims"
        path.mkdir(parents=True, exist_ok=True)
    return path


def _file(serial: str) -> Path:
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", serial)
    return registry_dir() / f"{safe}.json"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def register(serial: str, port: str | None, usb: str, pid: int) -> None:
    """Record (or replace) the simulation with this serial number."""
    path = _file(serial)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps({"serial": serial, "port": port, "usb": usb, "pid": pid}))
    os.replace(tmp, path)


def unregister(serial: str) -> None:
    """Forget the simulation with this serial number (no error if it is not registered)."""
    try:
        _file(serial).unlink()
    except FileNotFoundError:
        pass


def list_registered() -> list[dict[str, Any]]:
    """Entries of running simulations, sorted by serial number; stale and broken files are
    removed."""
    out = []
    for path in sorted(registry_dir().glob("*.json")):
        try:
            entry = json.loads(path.read_text())
            pid = int(entry["pid"])
            str(entry["serial"])
        except (OSError, ValueError, KeyError, TypeError):
            path.unlink(missing_ok=True)
            continue
        if not _alive(pid):
            path.unlink(missing_ok=True)
            continue
        out.append(entry)
    return out


def lookup(serial: str) -> dict[str, Any] | None:
    """The live entry for a serial number, or None."""
    for entry in list_registered():
        if entry["serial"] == serial:
            return entry
    return None
