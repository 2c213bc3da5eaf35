"""glTF materials as the viewer uses them: the base colour, its texture (decoded once per
image, its size checked from the header before any pixel is decoded) and the texture's
KHR_texture_transform as a UV matrix (baked into each mesh's UVs by `.meshes`).
"""

from __future__ import annotations

import io
import math
from concurrent.futures import Executor, Future
from dataclasses import dataclass

import numpy as np

from rig.errors import FormatError
from rig.formats.gltf.accessors import buffer_view
from rig.formats.gltf.container import load_uri
from rig.formats.gltf.document import GltfDocument

MAX_IMAGE_FILE_BYTES = 1 << 28  # 256 MiB for one image file
MAX_TEXTURE_SIDE = 16384  # pixels; what GPUs accept
MAX_TEXTURE_PIXELS = 8192 * 8192  # 256 MiB as RGBA


def _image(doc: GltfDocument, image_index: int, cache: dict) -> np.ndarray | None:
    """Image `image_index` decoded (see `_decode_image`), once per file: the result of its
    `prefetch_images` decode when one was started, else decoded now."""
    found = cache.get(image_index)
    if isinstance(found, Future):
        found = cache[image_index] = found.result()  # its FormatError, if any, raised here
    elif image_index not in cache:
        found = cache[image_index] = _decode_image(doc, image_index)
    return found


def _decode_image(doc: GltfDocument, image_index: int) -> np.ndarray | None:
    """Image `image_index` as read-only (H, W, 4) uint8 RGBA (None without data); its size
    is checked from the header before any pixel is decoded."""
    from PIL import Image

    img = doc.table("images")[image_index]
    where = f"images[{image_index}]"
    what = f"image {image_index}"
    view = doc.ref(img, "bufferView", where, "bufferViews")
    uri = doc.string(img, "uri", where)
    if view is not None:
        buf, start, length, _ = buffer_view(doc, view, what)
        blob = bytes(buf[start : start + length])
    elif uri:
        blob = load_uri(doc, uri, what, exact=None, limit=MAX_IMAGE_FILE_BYTES)
    else:
        return None
    try:
        with Image.open(io.BytesIO(blob)) as im:
            w, h = im.size
            if w > MAX_TEXTURE_SIDE or h > MAX_TEXTURE_SIDE or w * h > MAX_TEXTURE_PIXELS:
                raise doc.fail(
                    f"{what} is {w} x {h} pixels; at most {MAX_TEXTURE_SIDE} per side and "
                    f"{MAX_TEXTURE_PIXELS} pixels are loaded"
                )
            im.decodermaxblock = max(len(blob), 65536)  # decode in one call, not per 64 kB
            rgba = im if im.mode == "RGBA" else im.convert("RGBA")  # in C: ~5x numpy's fill
            # a view of Pillow's bytes: one copy of the pixels fewer than np.array (4 MB)
            return np.frombuffer(rgba.tobytes(), dtype=np.uint8).reshape(h, w, 4)
    except FormatError:
        raise
    except Exception as exc:  # Pillow raises many types for undecodable data
        raise doc.fail(f"{what} cannot be decoded ({exc})") from None


def base_color_images(doc: GltfDocument) -> list[int]:
    """The images the materials use as base colour textures (the only images the viewer
    shows), for decoding ahead: see `prefetch_images`. References are only followed here where
    well-formed; `read_material` checks them and reports what is wrong."""
    images = doc.table("images")
    textures = doc.table("textures")
    found: list[int] = []
    for mat in doc.table("materials"):
        pbr = mat.get("pbrMetallicRoughness") if type(mat) is dict else None
        info = pbr.get("baseColorTexture") if type(pbr) is dict else None
        tex = info.get("index") if type(info) is dict else None
        if type(tex) is not int or not 0 <= tex < len(textures) or type(textures[tex]) is not dict:
            continue
        source = textures[tex].get("source")
        if type(source) is int and 0 <= source < len(images) and source not in found:
            found.append(source)
    return found


def prefetch_images(doc: GltfDocument, images: list[int], pool: Executor, cache: dict) -> None:
    """Start decoding `images` on `pool`, their futures in `cache` for `_image`. Pillow decodes
    and converts without the GIL, so the decoding overlaps the reading of nodes, skins and
    animations (CesiumMan: a 1024 x 1024 JPEG, ~10 ms, most of its load)."""
    for index in images:
        cache[index] = pool.submit(_decode_image, doc, index)


@dataclass
class Material:
    """What the viewer uses of a material: base colour, its texture (H, W, 4) RGBA, which
    TEXCOORD set the texture reads and the KHR_texture_transform UV matrix (3, 3) (None:
    identity)."""

    color: np.ndarray
    texture: np.ndarray | None = None
    tex_coord: int = 0
    uv_matrix: np.ndarray | None = None


def _texture_transform(doc: GltfDocument, ext: dict, where: str) -> tuple[np.ndarray, int | None]:
    """KHR_texture_transform -> (UV matrix (3, 3) = T R S acting on (u, v, 1), texCoord
    override or None); offset in UV units, rotation radians, scale factors."""
    offset = doc.nums(ext, "offset", where, 2) or [0.0, 0.0]
    rotation = doc.num(ext, "rotation", where, 0.0)
    scale = doc.nums(ext, "scale", where, 2) or [1.0, 1.0]
    tex_coord = doc.integer(ext, "texCoord", where)
    c, s = math.cos(rotation), math.sin(rotation)
    translate = np.array([[1.0, 0.0, offset[0]], [0.0, 1.0, offset[1]], [0.0, 0.0, 1.0]])
    # u' = c u + s v, v' = -s u + c v: counter-clockwise in glTF's v-down UV space, as the
    # Khronos sample viewer, Babylon.js, three.js and Blender rotate (and the sample model
    # TextureTransformTest expects); the README's GLSL listing has this matrix transposed
    # (KhronosGroup/glTF#1563).
    rotate = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    scaling = np.diag([float(scale[0]), float(scale[1]), 1.0])
    return translate @ rotate @ scaling, tex_coord


def read_material(doc: GltfDocument, index: int | None, cache: dict) -> Material:
    """Material `index` (None: the default grey), read once per file into `cache` (shared
    with the decoded images)."""
    key = ("material", index)
    if key in cache:
        return cache[key]
    out = Material(np.array([0.8, 0.8, 0.8, 1.0], dtype=np.float32))
    cache[key] = out
    if index is None:
        return out
    where = f"materials[{index}]"
    mat = doc.table("materials")[index]
    pbr = doc.obj(mat, "pbrMetallicRoughness", where)
    if pbr is None:
        return out
    where += ".pbrMetallicRoughness"
    factor = doc.nums(pbr, "baseColorFactor", where, 4, 0.0, 1.0)
    if factor is not None:
        out.color = np.asarray(factor, dtype=np.float32)
    info = doc.obj(pbr, "baseColorTexture", where)
    if info is None:
        return out
    where += ".baseColorTexture"
    tex = doc.ref(info, "index", where, "textures")
    if tex is None:
        raise doc.fail(f"{where}.index is missing")
    out.tex_coord = doc.integer(info, "texCoord", where, 0)
    exts = doc.obj(info, "extensions", where) or {}
    transform = doc.obj(exts, "KHR_texture_transform", f"{where}.extensions")
    if transform is not None:
        matrix, override = _texture_transform(
            doc, transform, f"{where}.extensions.KHR_texture_transform"
        )
        out.uv_matrix = None if np.array_equal(matrix, np.eye(3)) else matrix
        if override is not None:
            out.tex_coord = override
    source = doc.ref(doc.table("textures")[tex], "source", f"textures[{tex}]", "images")
    if source is not None:
        out.texture = _image(doc, source, cache)
    return out
