"""The HUD's font atlas draws what HUD text needs beyond ASCII (issue 8 #25): accented names,
· – ° µ and friends; anything else is a visible replacement box, never '?'."""

from __future__ import annotations

import numpy as np
import pytest

from rig.view.hud import CHARSET, QuadBatch, build_font_atlas, glyph_indices


@pytest.fixture(scope="module")
def atlas():
    return build_font_atlas()


def glyph_pixels(atlas, char: str) -> np.ndarray:
    """The atlas texels of the glyph `char` draws with."""
    (i,) = glyph_indices(char, atlas)
    h, w = atlas.image.shape
    u0, v0, u1, v1 = atlas.uv[i]
    return atlas.image[round(v0 * h) : round(v1 * h), round(u0 * w) : round(u1 * w)]


def test_the_text_the_hud_shows_gets_its_own_glyphs(atlas):
    """With DejaVu Sans (on Debian with fontconfig) every character of the set is drawn by
    the font; "Unicode Test" used to come out as "Unicode??Test"."""
    if atlas.font_name != "DejaVuSans.ttf":
        pytest.skip(f"DejaVu Sans is not installed (font: {atlas.font_name})")
    assert atlas.missing == ""
    text = "Ünïcødé Łódź · 20 °C – 5 µs → ✓ “quoted” …"
    idx = glyph_indices(text, atlas)
    assert atlas.replacement not in idx
    assert idx[0] != glyph_indices("U", atlas)[0]  # Ü is not drawn as U
    for char in "Üé°µ·–→✓":
        assert glyph_pixels(atlas, char).max() > 200, char  # it has ink


def test_characters_without_a_glyph_draw_a_visible_box(atlas):
    question = glyph_indices("?", atlas)[0]
    for text in ("中", "\x07", "\udcff", "\U0001f600"):  # CJK, control, lone surrogate, emoji
        (i,) = glyph_indices(text, atlas)
        assert i == atlas.replacement and i != question
    box = glyph_pixels(atlas, "中")
    assert box.max() == 255 and (box == 255).sum() > 10  # an outline, drawn


def test_pillows_built_in_font_substitutes_what_it_lacks():
    """Pillow's Aileron has no accented letters: é draws as e, – as -, the rest as the box."""
    from PIL import ImageFont

    try:
        font = ImageFont.load_default(size=14)
    except TypeError:
        pytest.skip("Pillow < 10.1 has no FreeType default font")
    atlas = build_font_atlas(font=font)
    assert "é" in atlas.missing and "a" not in atlas.missing
    e, dash, plain = glyph_indices("e-?", atlas)
    assert list(glyph_indices("é–", atlas)) == [e, dash]
    (box,) = glyph_indices("Ł", atlas)  # no decomposition, no glyph
    assert box == atlas.replacement != plain


def test_text_width_and_quads_cover_non_ascii(atlas):
    batch = QuadBatch(atlas)
    width = batch.text(0, 0, "° µ ·", (1, 1, 1, 1), shadow=False)
    assert width == pytest.approx(batch.text_width("° µ ·"))
    assert batch.count == 3  # spaces only advance
    assert set(CHARSET[:95]) == {chr(c) for c in range(32, 127)}
