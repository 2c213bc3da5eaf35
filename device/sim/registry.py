"""Registry of running simulated armatures, so `rig devices` and a reconnecting driver find them.

One JSON file per serial number in `platformdirs.user_runtime_dir("tangible-rig")/sims/`:
`{"serial": str, "port": str | None, "usb": "cdc" | "hid", "pid": int}`. `pid` is the process
that owns the simulation's pseudo-terminals; entries whose process is dead are dropped when
listed. Stdlib only apart from platformdirs (with a temp-dir fallback when it refuses the
runtime folder).

The folders are 0700 and the files 0600 whatever the umask: without XDG_RUNTIME_DIR the
registry lives in the shared temp folder, where another user could otherwise plant entries,
and platformdirs refuses a runtime folder others may write to.
"""

from __future__ import annotations

import json
import os
import re
import stat
import tempfile
import warnings
from pathlib import Path
from typing import Any

from platformdirs import user_runtime_dir

from device.errors import DeviceError

__all__ = ["list_registered", "lookup", "register", "registry_dir", "unregister"]

APP = "tangible-rig"


def _runtime_base() -> Path | None:
    """platformdirs' runtime folder for the app (its parent exists or is ours to create), or
    None when platformdirs rejects the runtime folder (e.g. world-writable)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # XDG_RUNTIME_DIR unset: platformdirs picks /tmp
            return Path(user_runtime_dir(APP))
    except OSError:
        return None


def _private_dir(path: Path, own_from: Path) -> None:
    """Make `path` a folder only this user can use (0700), whatever the umask.

    Missing folders are created 0700 one by one (mkdir's `parents` would make the parents with
    the umask's mode); existing folders from `own_from` down to `path` (the app's own, e.g.
    made by an older version under umask 000) are repaired to 0700 if they are ours. A folder
    owned by another user, or a symlink, is refused with a DeviceError.
    path: the folder; own_from: `path` or one of its parents, the top of the app's folders."""
    missing = []
    p = path
    while not os.path.lexists(p):
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    for d in reversed(missing):
        try:
            os.mkdir(d, 0o700)
        except FileExistsError:  # another process made it meanwhile: checked below
            continue
        os.chmod(d, 0o700)  # a umask like 0277 would leave it 0500, unusable
    checked = [path, *path.parents]
    for d in checked[: checked.index(own_from) + 1] if own_from in checked else [path]:
        st = os.lstat(d)
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid():
            raise DeviceError(
                f"the simulation registry folder {d} is not a folder of this user: remove it, or "
                "set XDG_RUNTIME_DIR to a private folder"
            )
        if stat.S_IMODE(st.st_mode) != 0o700:
            os.chmod(d, 0o700)


def registry_dir() -> Path:
    """The folder holding one JSON file per running simulation (created on demand, 0700)."""
    base = _runtime_base()
    if base is not None:
        path = base / "sims"
        try:
            _private_dir(path, own_from=base)
            return path
        except (OSError, DeviceError):
            pass  # e.g. /run/user/UID missing and not ours to create: the temp-dir fallback
    base = Path(tempfile.gettempdir()) / f"{APP}-{os.getuid()}"
    path = base / "sims"
    _private_dir(path, own_from=base)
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
    data = json.dumps({"serial": serial, "port": port, "usb": usb, "pid": pid}).encode()
    # 0600 whatever the umask (O_CREAT's mode is masked by it, hence the fchmod); O_NOFOLLOW:
    # never write through a link planted in place of the temp name.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
    finally:
        os.close(fd)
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
