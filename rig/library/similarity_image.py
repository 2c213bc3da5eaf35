"""The pose similarity matrix as a picture (pillow): darker is more similar.

Each pixel is the RMS pose distance (metres, `rig.library.distance`) between the windows of
its row and column, mapped from 0 (black) to `vmax_m` (white); clip boundaries are drawn as
thin blue lines and the motion graph's transitions (row: source, column: target) as red
dots. Matrices larger than `max_pixels` a side are shrunk by taking the minimum over each
block (a transition's dark valley stays visible).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["similarity_image"]

BOUNDARY_RGB = (40, 110, 255)
TRANSITION_RGB = (255, 40, 40)


def _shrink(values: np.ndarray, factor: int) -> np.ndarray:
    if factor <= 1:
        return values
    rows = -(-values.shape[0] // factor) * factor
    cols = -(-values.shape[1] // factor) * factor
    padded = np.full((rows, cols), np.inf, dtype=values.dtype)
    padded[: values.shape[0], : values.shape[1]] = values
    return padded.reshape(rows // factor, factor, cols // factor, factor).min(axis=(1, 3))


def similarity_image(
    path: str | Path,
    distance_m: np.ndarray,
    row_bounds: np.ndarray,
    col_bounds: np.ndarray,
    transitions: np.ndarray,
    vmax_m: float | None = None,
    max_pixels: int = 2048,
) -> Path:
    """Write `distance_m` (R, C) RMS metres as a PNG at `path` with clip boundaries at the
    row indices `row_bounds` and column indices `col_bounds`, and `transitions` (M, 2) (row,
    column) marked (module doc). vmax_m: the distance drawn white (default: the 95th
    percentile)."""
    from PIL import Image, ImageDraw

    path = Path(path)
    factor = max(1, -(-max(distance_m.shape) // max_pixels))
    small = _shrink(np.asarray(distance_m, dtype=np.float32), factor)
    top = float(np.percentile(distance_m, 95)) if vmax_m is None else vmax_m
    grey = np.clip(small / max(top, 1e-9), 0.0, 1.0)
    pixels = (np.sqrt(grey) * 255).astype(np.uint8)  # sqrt: more contrast near 0
    image = Image.fromarray(pixels, mode="L").convert("RGB")
    draw = ImageDraw.Draw(image)
    h, w = pixels.shape
    for r in np.asarray(row_bounds) // factor:
        draw.line([(0, int(r)), (w - 1, int(r))], fill=BOUNDARY_RGB)
    for c in np.asarray(col_bounds) // factor:
        draw.line([(int(c), 0), (int(c), h - 1)], fill=BOUNDARY_RGB)
    radius = max(1, 3 // factor)
    for r, c in np.asarray(transitions, dtype=np.int64).reshape(-1, 2) // factor:
        draw.ellipse([c - radius, r - radius, c + radius, r + radius], fill=TRANSITION_RGB)
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path, format="PNG")
    return path
