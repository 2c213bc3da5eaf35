"""The viewer's mouse tools and overlays: the contracts a mode plugs into `Viewer`.

A `MouseTool` (weight painting, an IK handle, the key timeline) is offered every mouse press
in `Viewer.tools` order, before the camera; the first whose `press` returns True owns that
gesture: it gets the drags and the release, and the camera does not move. Pixels are from
the top left of the viewport; buttons are 1 left, 2 right, 3 middle.

An `Overlay` draws after the character and the skeleton, before the HUD, into the
framebuffer in use, with the camera's view-projection. Both run on the frame loop's thread.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from rig.view.app import Viewer

__all__ = ["MouseTool", "Overlay"]


class MouseTool(Protocol):
    """One mouse mode of the viewer."""

    def press(self, viewer: Viewer, x: float, y: float, button: int, shift: bool) -> bool:
        """A button went down at (x, y): True takes the gesture (drags and release)."""
        ...

    def drag(
        self, viewer: Viewer, x: float, y: float, dx: float, dy: float, button: int, shift: bool
    ) -> None:
        """The mouse moved by (dx, dy) pixels to (x, y) with the gesture's button held."""
        ...

    def release(self, viewer: Viewer, x: float, y: float, button: int) -> None:
        """The gesture's button went up."""
        ...


class Overlay(Protocol):
    """Something drawn over the character each frame (brush cursor, handles, ghosts)."""

    def draw(self, viewer: Viewer) -> None:
        """Draw into the framebuffer in use; `viewer.camera`, `viewer.viewport` and
        `viewer.frame` say what the frame shows."""
        ...
