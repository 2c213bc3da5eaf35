"""Heads-up display: a font atlas made once with Pillow, and a quad batch (text and solid
rectangles) drawn in one call in pixel coordinates (origin top left).

The atlas covers what HUD text needs (ASCII, Latin-1, Latin Extended-A, common punctuation and
symbols such as · – — ° µ × → ✓): file and character names, mapping warnings and units are
not ASCII-only. The font is DejaVu Sans when the system has it (Debian's fonts-dejavu-core,
found by Pillow's font search), else Pillow's built-in FreeType font (Aileron, which lacks
most accented letters), else Pillow's old bitmap font. A character the font or the atlas does
not have draws as a visible hollow box (the replacement glyph), never as '?'.

The batch is a preallocated (MAX_QUADS, 6, 8) float32 array: x, y (pixels), u, v (atlas),
r, g, b, a (linear 0..1) per vertex; filling it allocates only small temporaries per string.
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass

import numpy as np

MAX_QUADS = 6000
_WHITE = 4  # side of the solid white block in the atlas corner (pixels)
FONT_FILES = ("DejaVuSans.ttf",)  # tried in order before Pillow's built-in font


def _ranges(*spans: tuple[int, int]) -> str:
    return "".join(chr(c) for a, b in spans for c in range(a, b + 1))


# Everything the atlas holds, space first (index 0: only advances). Latin-1 and Latin
# Extended-A cover the European names of files and characters; the rest are the punctuation,
# arrows and symbols HUD text and warnings use.
CHARSET: str = (
    _ranges((0x20, 0x7E), (0xA0, 0xFF), (0x100, 0x17F), (0x2010, 0x2027), (0x2030, 0x203A))
    + "\u20ac\u2122\u2190\u2191\u2192\u2193\u2194\u2212\u2248\u2260\u2264\u2265"
    + "\u221e\u221a\u2022\u25cf\u25cb\u25b6\u2713\u2717"
)
_CODE_LIMIT = 0x2800  # code points at or above it draw as the replacement glyph
# A font without a glyph (Pillow's built-in Aileron has few beyond ASCII) draws these, or an
# accented letter's base letter (é -> e), before resorting to the replacement box.
_SUBSTITUTES = {
    **dict.fromkeys("\u2010\u2011\u2012\u2013\u2014\u2015\u2212", "-"),
    **dict.fromkeys("\u2018\u2019\u201a\u201b\u2032", "'"),
    **dict.fromkeys("\u201c\u201d\u201e\u201f\u2033", '"'),
    "\u00b5": "u", "\u00d7": "x", "\u2022": "\u00b7", "\u00df": "s", "\u00a0": " ",
}  # fmt: skip


@dataclass(frozen=True)
class FontAtlas:
    """A glyph atlas of CHARSET plus the replacement glyph (the last one, `replacement`).

    image       (H, W) uint8 coverage
    advance     (N,) float32, pen advance per glyph (pixels)
    cell_width  (N,) float32, quad width per glyph (pixels)
    uv          (N, 4) float32, u0, v0, u1, v1 of each glyph's cell (v down, row 0 = top)
    blank       (N,) bool, glyphs that only advance (space, no-break space): no quad drawn
    lookup      (_CODE_LIMIT + 1,) int32, code point -> glyph index (replacement elsewhere)
    line_height float pixels; white_uv (2,) the centre of a solid white texel block
    font_name   what drew it (a font file name, "Pillow default" or "Pillow bitmap")
    missing     characters of CHARSET the font has no glyph for (drawn as a substitute: é as
                e, – as -; else as the replacement)
    """

    image: np.ndarray
    advance: np.ndarray
    cell_width: np.ndarray
    uv: np.ndarray
    line_height: float
    white_uv: np.ndarray
    blank: np.ndarray
    lookup: np.ndarray
    replacement: int
    font_name: str = ""
    missing: str = ""


def _load_font(size_px: int):
    """(font, name): the first of FONT_FILES Pillow finds, else its built-in font."""
    from PIL import ImageFont

    for name in FONT_FILES:
        try:
            return ImageFont.truetype(name, size_px), name
        except OSError:  # not installed: the next one
            continue
    try:
        return ImageFont.load_default(size=size_px), "Pillow default"
    except TypeError:  # Pillow < 10.1: fixed-size bitmap font
        return ImageFont.load_default(), "Pillow bitmap"


def _has_glyph(font, char: str, notdef: tuple) -> bool:
    """Whether `font` draws `char` itself rather than its missing-glyph box: Pillow has no
    coverage query, so the rendering is compared with that of a code point no font has."""
    if char.isspace():
        return True
    try:
        mask = font.getmask(char)
    except (UnicodeEncodeError, OSError):  # the bitmap font cannot even encode it
        return False
    return (mask.size, bytes(mask)) != notdef


def build_font_atlas(size_px: int = 14, font=None) -> FontAtlas:
    """Render CHARSET with `font` (default: see the module doc) into an atlas; characters
    the font lacks map to the replacement glyph, a hollow box drawn into the atlas."""
    from PIL import Image, ImageDraw, ImageFont

    path = font.path if isinstance(font, ImageFont.FreeTypeFont) else None
    name = path if isinstance(path, str) else "given"  # an in-memory font has no file name
    if font is None:
        font, name = _load_font(size_px)
    try:
        probe = font.getmask("\U0010ffff")
        notdef = (probe.size, bytes(probe))
    except (UnicodeEncodeError, OSError):  # the bitmap font: a failed encode means no glyph
        notdef = ((-1, -1), b"")
    chars = [c for c in CHARSET if _has_glyph(font, c, notdef)]
    have = set(chars)
    missing = "".join(c for c in CHARSET if c not in have)
    try:
        ascent, descent = font.getmetrics()
        line_height = ascent + descent
    except AttributeError:
        line_height = max(font.getbbox(c)[3] for c in chars)
    line_height = int(line_height) + 1
    advances = [float(font.getlength(c)) for c in chars]
    box_w = max(4, round(line_height * 0.45))  # the replacement glyph: a box, then a gap
    advances.append(float(box_w + 2))
    advance = np.array(advances, dtype=np.float32)
    widths = np.ceil(advance).astype(np.int32) + 2  # room for overhang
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
    for c, (ox, oy) in zip(chars, origins, strict=False):
        draw.text((ox + 1, oy), c, font=font, fill=255)
    # The replacement glyph: a hollow box from about the cap height to the baseline.
    ox, oy = origins[-1]
    try:
        top = font.getbbox("H")[1]
        base = font.getmetrics()[0]
    except (AttributeError, TypeError):
        top, base = 2, line_height - 3
    draw.rectangle((ox + 2, oy + top, ox + 1 + box_w, oy + base - 1), outline=255)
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
    replacement = len(chars)
    lookup = np.full(_CODE_LIMIT + 1, replacement, dtype=np.int32)
    for i, c in enumerate(chars):
        lookup[ord(c)] = i
    index = {c: i for i, c in enumerate(chars)}
    for c in missing:
        alt = _SUBSTITUTES.get(c) or unicodedata.normalize("NFKD", c)[:1]
        if alt in index:
            lookup[ord(c)] = index[alt]
    blank = np.zeros(len(advance), dtype=bool)
    blank[[i for i, c in enumerate(chars) if c.isspace()]] = True
    return FontAtlas(
        pixels, advance, widths.astype(np.float32), uv, float(line_height), white, blank,
        lookup, replacement, name, missing,
    )  # fmt: skip


def glyph_indices(text: str, atlas: FontAtlas) -> np.ndarray:
    """(N,) atlas glyph indices of the characters of `text` (the replacement glyph for any
    character the atlas does not hold, control characters and lone surrogates included)."""
    codes = np.frombuffer(text.encode("utf-32-le", "surrogatepass"), dtype="<u4")
    return atlas.lookup[np.minimum(codes, _CODE_LIMIT)]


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
        return float(self.atlas.advance[glyph_indices(text, self.atlas)].sum())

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
        full = glyph_indices(text, self.atlas)
        advance = self.atlas.advance[full]
        # Whole pixels: the atlas is sampled NEAREST, and fractional advances (DejaVu's) would
        # otherwise double or drop a texel column here and there.
        pen = np.rint(np.cumsum(advance) - advance + (x - np.floor(x)))
        x = float(np.floor(x))
        keep = ~self.atlas.blank[full]  # spaces only advance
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
