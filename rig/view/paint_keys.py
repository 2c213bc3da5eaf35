"""The keys of the weight-paint mode (`rig.view.paint_view.WeightPainter`), merged into
`rig.view.keys`' table. W turns the mode on (building the painter the first time) or off;
the other keys act on the painter and say "W starts weight painting" while the mode is off:

W paint mode   N / B next / previous bone   O add, subtract, smooth   - / = radius
9 / 0 strength   X mirror   Z undo   Y redo   E save the painted character (.glb, here)

Importing this module loads no numpy-heavy code: the painter is imported when W is pressed.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rig.view.app import Viewer
    from rig.view.paint_view import WeightPainter

__all__ = ["PAINT_ACTIONS", "PAINT_HELP", "painted_file_name"]

PAINT_HELP: tuple[tuple[str | None, str], ...] = (
    (None, "Weight painting (W)"),
    ("W", "paint mode on / off"),
    ("click joint", "paint its bone (or N / B)"),
    ("drag on skin", "paint"),
    ("O", "add / subtract / smooth"),
    ("- =", "brush radius"),
    ("9 0", "brush strength"),
    ("X", "mirror left / right"),
    ("Z, Y", "undo, redo"),
    ("E", "save the painted character"),
)


def painted_file_name(viewer: Viewer) -> Path:
    """Where E saves: NAME-painted.glb in the current folder (NAME: the source file's stem,
    else the character's name)."""
    character = viewer.character
    stem = character.source.stem if character.source is not None else character.name
    safe = re.sub(r"[^A-Za-z0-9._-]+", "-", stem).strip("-") or "character"
    return Path.cwd() / f"{safe}-painted.glb"


def _toggle(viewer: Viewer, key: str) -> None:
    painter = viewer.weight_painter
    if painter is None:
        from rig.view.paint_view import WeightPainter

        painter = WeightPainter(viewer)
        viewer.weight_painter = painter
        viewer.tools.insert(0, painter)  # in paint mode a press on the skin paints first
        viewer.overlays.append(painter)
    on = painter.toggle(viewer)
    viewer.notify(
        f"weight paint: bone {painter.bone_name} (click a joint, drag on the skin)"
        if on
        else "weight paint off"
    )


def _painter(viewer: Viewer) -> WeightPainter | None:
    painter = viewer.weight_painter
    if painter is None or not painter.enabled:
        viewer.notify("W starts weight painting")
        return None
    return painter


def _bone(viewer: Viewer, key: str) -> None:
    if (painter := _painter(viewer)) is not None:
        painter.step_bone(1 if key == "n" else -1)
        viewer.notify(f"painting bone {painter.bone_name}")


def _operation(viewer: Viewer, key: str) -> None:
    if (painter := _painter(viewer)) is not None:
        viewer.notify(f"brush: {painter.cycle_operation().value}")


def _radius(viewer: Viewer, key: str) -> None:
    if (painter := _painter(viewer)) is not None:
        viewer.notify(f"brush radius {painter.scale_radius(key == '='):.3f} m")


def _strength(viewer: Viewer, key: str) -> None:
    if (painter := _painter(viewer)) is not None:
        viewer.notify(f"brush strength {painter.step_strength(key == '0'):.1f}")


def _mirror(viewer: Viewer, key: str) -> None:
    if (painter := _painter(viewer)) is not None:
        painter.mirror_on = not painter.mirror_on
        viewer.notify(f"mirror {'on' if painter.mirror_on else 'off'} (across x = "
                      f"{painter.mirror.plane_x:.3f} m)")  # fmt: skip


def _undo(viewer: Viewer, key: str) -> None:
    if (painter := _painter(viewer)) is not None:
        done = painter.undo() if key == "z" else painter.redo()
        what = "undo" if key == "z" else "redo"
        viewer.notify(what if done else f"nothing to {what}")


def _save(viewer: Viewer, key: str) -> None:
    if (painter := _painter(viewer)) is not None:
        target = painted_file_name(viewer)
        try:
            path = painter.save(target)
        except OSError as exc:  # a read-only folder, a full disk: say so, keep painting
            viewer.notify(f"could not save {target}: {exc.strerror or exc}", seconds=6.0)
            return
        viewer.notify(f"weights saved: {path}", seconds=5.0)
        if viewer.options.announce is not None:
            viewer.options.announce(f"weights saved: {path}")


PAINT_ACTIONS: dict[str, Callable[[Viewer, str], None]] = {
    "w": _toggle,
    "n": _bone,
    "b": _bone,
    "o": _operation,
    "-": _radius,
    "=": _radius,
    "9": _strength,
    "0": _strength,
    "x": _mirror,
    "z": _undo,
    "y": _undo,
    "e": _save,
}
