"""The character a take is exported or replayed with: the one given, else the one recorded
with the take (its file, or the copy embedded in the take), else the default humanoid.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from device.recording import Take
from rig.errors import FormatError, RigError
from rig.session.metadata import CHARACTER_ATTACHMENT
from rig.session.settings import take_settings, take_settings_warning

if TYPE_CHECKING:
    from rig.character import Character

__all__ = ["EMBEDDED_SUFFIXES", "load_take_character"]


def load_take_character(spec: str | None, take: Take) -> tuple[Character, str]:
    """The character to export/replay with, and how to name it: `spec` (a file or
    "default"), else the one recorded with the take if its file still exists, else the one
    embedded in the take, else the default humanoid."""
    from rig.formats import default_character, load_character

    if spec:
        if spec == "default":
            return default_character(), "default"
        if not Path(spec).is_file():
            raise RigError(
                f"--character {spec}: no such file (give a .glb, .gltf or .bvh file, or "
                "'default' for the built-in humanoid)"
            )
        return load_character(spec), spec
    recorded = take_settings(take)
    path = recorded.character_path
    if path and path != "default" and Path(path).is_file():
        return load_character(path), str(path)
    embedded = sorted(n for n in take.attachments if n.startswith(CHARACTER_ATTACHMENT))
    if embedded:
        if recorded.character_error:
            take_settings_warning(take, f"{recorded.character_error}; the embedded one is used")
        return _load_embedded_character(take, embedded[0])
    if recorded.character_error:
        raise FormatError(
            f"{recorded.character_error}; give --character FILE (or 'default') to use "
            "another character"
        )
    return default_character(), "default"


EMBEDDED_SUFFIXES = (".glb", ".gltf", ".bvh")


def _load_embedded_character(take: Take, name: str) -> tuple[Character, str]:
    """The character file embedded in the take (attachment `name`).

    glTF/GLB bytes go only through `rig.formats.gltf.load_gltf_bytes`, which reads no file:
    a buffer or image URI that is not a data: URI (`../../etc/passwd`, an absolute path,
    file://) is a FormatError, never a read relative to wherever a copy would sit. A BVH
    (no URIs) is loaded from a temporary copy. The recorded name is shown escaped, and only
    as one harmless path component does it name the character (no NUL, "/" or "..")."""
    import re

    base = name[len(CHARACTER_ATTACHMENT) :].rsplit("/", 1)[-1]
    label = base.encode("unicode_escape").decode("ascii") or "(no name)"
    where = f"{take.path}: the embedded character {label}"
    stem, suffix = os.path.splitext(base)
    suffix = suffix.lower()
    if suffix not in EMBEDDED_SUFFIXES:
        raise FormatError(
            f"{where} is not a .glb, .gltf or .bvh file; give --character FILE (or 'default')"
        )
    # The stem names the character (and so the exported file's contents), so it is kept, but
    # as one harmless path component: no NUL, control character or separator, not too long.
    safe = (re.sub(r"[\x00-\x1f/\\]+", "_", stem)[:100] or "embedded") + suffix
    data = take.attachments[name]
    shown = f"{label} (embedded in the take)"
    if suffix in (".glb", ".gltf"):
        from rig.formats.gltf import load_gltf_bytes

        return _with_hint(lambda: load_gltf_bytes(data, safe, where)), shown
    import tempfile

    from rig.formats import load_character

    with tempfile.TemporaryDirectory() as folder:
        copy = Path(folder) / safe
        copy.write_bytes(data)
        character = _with_hint(lambda: load_character(copy), copy, where)
    return character, shown


def _with_hint(load: Callable[[], Any], copy: Path | None = None, where: str = "") -> Any:
    """Run `load`; an error names the take's embedded character (not a temporary `copy`) and
    says how to export anyway."""
    try:
        return load()
    except RigError as exc:
        message = str(exc)
        if copy is not None:
            message = message.replace(f"{copy}: ", "").replace(str(copy), "the file")
            message = message if message.startswith(where) else f"{where}: {message}"
        raise FormatError(
            f"{message}; give --character FILE (or 'default') to use another character"
        ) from None
