"""Heads-up display: a bitmap font atlas made once from Pillow's default font, and a quad batch
(text and solid rectangles) drawn in one call in pixel coordinates (origin top left).

The batch is a preallocated (MAX_QUADS, 6, 8) float32 array: x, y (pixels), u, v (atlas),
r, g, b, a (linear 0..1) per vertex; filling it allocates only small temporaries per string.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FIRST_CHAR = 32
LAST_CHAR = 126
MAX_QUADS = 6000
_WHITE = 4  # side of the solid white block in the atlas corner (pixels)


@dataclass(frozen=True)
class FontAtlas:
    """A glyph atlas for ASCII 32..126 (anything else draws as '?').

    image       (H, W) uint8 coverage
    advance     (95,) float32, pen advance per glyph (pixels)
    cell_width  (95,) float32, quad width per glyph (pixels)
    uv          (95, 4) float32, u0, v0, u1, v1 of each glyph's cell (v down, row 0 = top)
    line_height float pixels; white_uv (2,) the centre of a solid white texel block
    """

    image: np.ndarray
    advance: np.ndarray
    cell_width: np.ndarray
    uv: np.ndarray
    line_height: float
    white_uv: np.ndarray


def build_font_atlas(size_px: int = 14) -> FontAtlas:
    """Render Pillow's built-in font (Aileron via FreeType on Pillow >= 10.1; the old bitmap
    font otherwise) into an atlas."""
    from PIL import Image, ImageDraw, ImageFont

    try:
        font = ImageFont.load_default(size=size_px)
    except TypeError:  # Pillow < 10.1: fixed-size bitmap font
        font = ImageFont.load_default()
    chars = [chr(c) for c in range(FIRST_CHAR, LAST_CHAR + 1)]
    try:
        ascent, descent = font.getmetrics()
        line_height = ascent + descent
    except AttributeError:
        line_height = max(font.getbbox(c)[3] for c in chars)
    line_height = int(line_height) + 1
    advances = np.array([float(font.getlength(c)) for c in chars], dtype=np.float32)
    widths = np.ceil(advances).astype(np.int32) + 2  # room for overhang
    atlas_width = 512
    x, y = _WHITE + 2, 0
    origins = []
    for w in widths:
        if x + w > atlas_width:
            x, y = 0, y + line_height + 1
        origins.append((x, y))
        x += int(w) + 1
    atlas_height = 1 << int(np.ceil(np.log2(y + line_height + 1)))
    image = Image.new("L", (atlas_width, atlas_height), 0)
    draw = ImageDraw.Draw(image)
    for c, (ox, oy) in zip(chars, origins, strict=True):
        draw.text((ox + 1, oy), c, font=font, fill=255)
    pixels = np.array(image, dtype=np.uint8)
    pixels[:_WHITE, :_WHITE] = 255
    org = np.array(origins, dtype=np.float32)
    uv = np.stack(
        [
            org[:, 0] / atlas_width,
            org[:, 1] / atlas_height,
            (org[:, 0] + widths) / atlas_width,
            (org[:, 1] + line_height) / atlas_height,
        ],
        axis=1,
    ).astype(np.float32)
    white = np.array([_WHITE / 2 / atlas_width, _WHITE / 2 / atlas_height], dtype=np.float32)
    return FontAtlas(pixels, advances, widths.astype(np.float32), uv, float(line_height), white)


def glyph_indices(text: str) -> np.ndarray:
    """(N,) int64 atlas indices of the characters of `text` ('?' for anything not ASCII)."""
    codes = np.frombuffer(text.encode("ascii", "replace"), dtype=np.uint8).astype(np.int64)
    codes[(codes < FIRST_CHAR) | (codes > LAST_CHAR)] = ord("?")
    return codes - FIRST_CHAR


class QuadBatch:
    """Text and rectangles collected into a preallocated vertex array."""

    def __init__(self, atlas: FontAtlas, capacity: int = MAX_QUADS) -> None:
        self.atlas = atlas
        self.vertices = np.zeros((capacity, 6, 8), dtype=np.float32)
        self.count = 0
        # Corner order of the two triangles of a quad: (x, y) in {0, 1}.
        self._corners = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], dtype=np.float32)

    def clear(self) -> None:
        self.count = 0

    def text_width(self, text: str) -> float:
        return float(self.atlas.advance[glyph_indices(text)].sum())

    def rect(self, x: float, y: float, w: float, h: float, color) -> None:
        if self.count >= len(self.vertices):
            return
        q = self.vertices[self.count]
        q[:, 0] = x + self._corners[:, 0] * w
        q[:, 1] = y + self._corners[:, 1] * h
        q[:, 2:4] = self.atlas.white_uv
        q[:, 4:8] = color
        self.count += 1

    def text(self, x: float, y: float, text: str, color, shadow: bool = True) -> float:
        """Draw one line of `text` with its top-left at (x, y) pixels; returns its width."""
        full = glyph_indices(text)
        advance = self.atlas.advance[full]
        pen = np.cumsum(advance) - advance  # pen position of each glyph
        keep = full != 0  # spaces only advance
        idx, pen = full[keep], pen[keep]
        if shadow:
            self._glyphs(x + 1, y + 1, idx, pen, (0.0, 0.0, 0.0, 0.85))
        self._glyphs(x, y, idx, pen, color)
        return float(advance.sum())

    def _glyphs(self, x: float, y: float, idx: np.ndarray, pen: np.ndarray, color) -> None:
        n = min(len(idx), len(self.vertices) - self.count)
        if n <= 0:
            return
        idx, pen = idx[:n], pen[:n]
        q = self.vertices[self.count : self.count + n]
        cx, cy = self._corners[:, 0], self._corners[:, 1]
        width = self.atlas.cell_width[idx][:, None]
        uv = self.atlas.uv[idx]
        q[:, :, 0] = x - 1 + pen[:, None] + cx * width
        q[:, :, 1] = y + cy * self.atlas.line_height
        q[:, :, 2] = uv[:, 0:1] + cx * (uv[:, 2:3] - uv[:, 0:1])
        q[:, :, 3] = uv[:, 1:2] + cy * (uv[:, 3:4] - uv[:, 1:2])
        q[:, :, 4:8] = color
        self.count += n

    def panel(
        self, x: float, y: float, lines: list[tuple[str, tuple]], pad: float = 6.0
    ) -> tuple[float, float]:
        """A translucent box with one text line per entry (text, rgba); returns its (w, h)."""
        lh = self.atlas.line_height
        w = max((self.text_width(t) for t, _ in lines), default=0.0) + 2 * pad
        h = lh * len(lines) + 2 * pad
        self.rect(x, y, w, h, (0.0, 0.0, 0.0, 0.55))
        for i, (t, color) in enumerate(lines):
            self.text(x + pad, y + pad + i * lh, t, color)
        return w, h


class HudRenderer:
    """GPU side of the HUD: the atlas texture, a dynamic vertex buffer and one draw call."""

    def __init__(self, ctx, program, atlas: FontAtlas | None = None) -> None:
        import moderngl

        self.ctx = ctx
        self.atlas = atlas or build_font_atlas()
        self.batch = QuadBatch(self.atlas)
        h, w = self.atlas.image.shape
        self.texture = ctx.texture((w, h), 1, self.atlas.image.tobytes())
        self.texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.program = program
        self.vbo = ctx.buffer(reserve=self.batch.vertices.nbytes, dynamic=True)
        self.vao = ctx.vertex_array(
            program, [(self.vbo, "2f 2f 4f", "in_position", "in_uv", "in_color")]
        )
        self._viewport: tuple[int, int] | None = None

    def draw(self, viewport: tuple[int, int], upload: bool = True) -> None:
        """Draw the batch; upload=False redraws what was uploaded last time."""
        import moderngl

        n = self.batch.count
        if n == 0:
            return
        if upload:
            self.vbo.write(self.batch.vertices[:n])
        if viewport != self._viewport:  # uniforms keep their value: written on change only
            self._viewport = viewport
            self.program["u_viewport"].value = (float(viewport[0]), float(viewport[1]))
        self.program["u_atlas"].value = 0
        self.texture.use(0)
        self.ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.enable(moderngl.BLEND)
        self.ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        self.vao.render(moderngl.TRIANGLES, vertices=n * 6)
        self.ctx.disable(moderngl.BLEND)

    def release(self) -> None:
        for obj in (self.vao, self.vbo, self.texture):
            obj.release()
