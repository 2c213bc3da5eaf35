"""The installable zip of the Blender add-on (`rig blender-addon -o tangible_rig.zip`).

The zip holds one folder, `tangible_rig/` (Blender's module name for the add-on): the add-on's
own files (rig/blender/tangible_rig_addon/) and, written here from their one source, what it
needs of our package, which Blender's Python does not have:

    stream_protocol.py   rig/stream/protocol.py, as it is (standard library and numpy only)
    stream_client.py     rig/stream/client.py, its one import of rig.stream.protocol made
                         relative (`from .stream_protocol import`)
    aliases.json         rig.formats.retarget.ALIASES (the bone-name alias table)
"""

from __future__ import annotations

import json
import zipfile
from importlib import resources
from pathlib import Path

from rig.errors import RigError

ADDON_MODULE = "tangible_rig"  # the folder in the zip: Blender's name for the add-on
ADDON_SOURCE = "tangible_rig_addon"  # its source package beside this module
_CLIENT_IMPORT = "from rig.stream.protocol import"


def addon_files() -> dict[str, bytes]:
    """{path inside the zip: contents} of the add-on, generated files included."""
    from rig.formats.retarget import ALIASES

    source = resources.files("rig.blender") / ADDON_SOURCE
    files: dict[str, bytes] = {}
    for entry in sorted(source.iterdir(), key=lambda e: e.name):
        if entry.is_file() and entry.name.endswith(".py"):
            files[f"{ADDON_MODULE}/{entry.name}"] = entry.read_bytes()
    stream = resources.files("rig.stream")
    files[f"{ADDON_MODULE}/stream_protocol.py"] = (stream / "protocol.py").read_bytes()
    client = (stream / "client.py").read_text(encoding="utf-8")
    if client.count(_CLIENT_IMPORT) != 1 or "import rig" in client.replace(_CLIENT_IMPORT, ""):
        raise RigError(
            "rig/stream/client.py must import our package only as one "
            f"`{_CLIENT_IMPORT} ...` (the add-on ships it without the package)"
        )
    files[f"{ADDON_MODULE}/stream_client.py"] = client.replace(
        _CLIENT_IMPORT, "from .stream_protocol import"
    ).encode("utf-8")
    files[f"{ADDON_MODULE}/aliases.json"] = json.dumps(ALIASES, indent=1).encode("utf-8")
    return files


def build_addon_zip(path: str | Path) -> Path:
    """Write the installable add-on zip to `path` (a .zip file name); returns the path."""
    path = Path(path)
    if path.is_dir():
        raise RigError(f"{path} is a folder; give the zip's file name")
    if path.suffix.lower() != ".zip":
        raise RigError(f"{path}: the add-on is a .zip file (Blender installs zips); name it *.zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in addon_files().items():
            zf.writestr(name, data)
    return path
