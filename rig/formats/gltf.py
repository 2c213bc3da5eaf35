"""glTF 2.0 (.glb and .gltf) characters: skins, skinned meshes, materials and animations.

Loading reads the JSON with `rig.fileio.parse_json` and works on the parsed dicts directly:
every value is checked where it is read (its type, range and finiteness), so a broken file
raises one `FormatError` naming the file, the key and the value. pygltflib is used only for
writing (its dataclass decoding costs ~0.1 ms per JSON object, 29 s for 100k nodes), and
trimesh not at all (it drops skins). Node transforms and the hierarchy are handled in arrays
with loops that are linear in the node count and never recursive (100k-deep chains load).

Files are trusted only as far as their own folder: a buffer or image URI is a data: URI or a
relative path that resolves (symlinks included) inside the model's folder; `load_gltf_bytes`
(for characters embedded in a take) allows data: URIs only. Every allocation a length field
drives is bounded by bytes that exist (GLB chunks by the file, buffers by `byteLength` and
their files, accessors by their buffer views, images by `MAX_TEXTURE_PIXELS`).

Model space of the returned `Character` is glTF's scene space: joint world transforms include
the transforms of the skeleton root's ancestors (baked into the root's rest transform), and
skinned vertex data is used as stored (the spec ignores the skinned mesh node's transform).
Unskinned mesh nodes are bound rigidly to their nearest ancestor joint (the node transform is
baked into their positions); a file without skins gets one joint per node.
`KHR_texture_transform` of the base colour texture is baked into the mesh's UVs (each
`SkinnedMesh` has its own UVs and one texture, so that is exact) and `COLOR_0` becomes the
mesh's vertex colours.
"""

from __future__ import annotations

import base64
import binascii
import errno
import gc
import io
import itertools
import json
import math
import os
import stat
import struct
import urllib.parse
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.animation import Animation, Channel
from rig.character import Character, SkinnedMesh
from rig.errors import FormatError, RigError
from rig.fileio import parse_json
from rig.skeleton import Skeleton
from rig.transforms import matrix_to_trs, quat_mul, trs_to_matrix

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

_COMPONENT = {
    5120: np.dtype("i1"),
    5121: np.dtype("u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
# type -> (columns, rows)
_TYPE = {
    "SCALAR": (1, 1),
    "VEC2": (1, 2),
    "VEC3": (1, 3),
    "VEC4": (1, 4),
    "MAT2": (2, 2),
    "MAT3": (3, 3),
    "MAT4": (4, 4),
}
_NORMALIZE = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0, 5125: 4294967295.0}

# Required extensions the loader honours: quantized attributes are dequantized, the texture
# transform is applied; the material extensions only refine shading the viewer does not do.
SUPPORTED_REQUIRED = frozenset(
    {
        "KHR_mesh_quantization",
        "KHR_materials_unlit",
        "KHR_texture_transform",
        "KHR_materials_emissive_strength",
        "KHR_materials_ior",
        "KHR_materials_specular",
    }
)
# What to do about a required extension the loader cannot honour (the refusal says it).
_UNSUPPORTED_ADVICE = {
    "KHR_draco_mesh_compression": "Draco-compressed meshes cannot be read; re-export without "
    "Draco compression (Blender's glTF exporter: untick Compression)",
    "EXT_meshopt_compression": "meshopt-compressed buffers cannot be read; re-export without "
    "meshopt compression (gltfpack without -c/-cc)",
    "KHR_materials_pbrSpecularGlossiness": "the specular-glossiness material model is not "
    "supported; convert it to metallic-roughness (`gltf-transform metalrough IN OUT`)",
    "KHR_texture_basisu": "KTX2/Basis Universal textures cannot be decoded; re-export the "
    "textures as PNG or JPEG",
    "EXT_texture_webp": "WebP textures are only read when PNG or JPEG fallbacks exist; re-export "
    "the textures as PNG or JPEG (or make the extension optional)",
    "EXT_texture_avif": "AVIF textures cannot be decoded; re-export the textures as PNG or JPEG",
}

# Bounds on what a file may make the loader allocate beyond the bytes it really has.
MAX_MODEL_BYTES = 1 << 32  # a GLB's length field is 32 bits
MAX_IMAGE_FILE_BYTES = 1 << 28  # 256 MiB for one image file
MAX_TEXTURE_SIDE = 16384  # pixels; what GPUs accept
MAX_TEXTURE_PIXELS = 8192 * 8192  # 256 MiB as RGBA
MAX_ZERO_ACCESSOR_BYTES = 1 << 28  # an accessor without a bufferView is allocated as zeros
MAX_MESH_JOINT = 65535  # SkinnedMesh.joints is uint16

_TABLES = (
    "accessors",
    "animations",
    "buffers",
    "bufferViews",
    "images",
    "materials",
    "meshes",
    "nodes",
    "samplers",
    "scenes",
    "skins",
    "textures",
)


def _err(path: object, msg: str) -> FormatError:
    return FormatError(f"{path}: {msg}")


def _show(value: Any) -> str:
    """A JSON value for an error message, shortened."""
    if isinstance(value, float) and not math.isfinite(value):
        text = repr(value)
    else:
        try:
            text = json.dumps(value)
        except (TypeError, ValueError):
            text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _kind(value: Any) -> str:
    """The JSON type name of a parsed value."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    return {dict: "an object", list: "an array", str: "a string", type(None): "null"}.get(
        type(value), type(value).__name__
    )


def _has(acc: dict, index: int) -> str:
    """What accessor `index` (its JSON `acc`) is, for a message refusing it in some role."""
    parts = [f"{k} {_show(acc.get(k))}" for k in ("type", "componentType") if k in acc]
    if acc.get("normalized") is not None:
        parts.append(f"normalized {_show(acc.get('normalized'))}")
    return f"accessors[{index}] has " + (", ".join(parts) or "no type")


def _at(where: str, key: str) -> str:
    """The JSON path of `key` in the object at `where` ("" for the top level)."""
    return f"{where}.{key}" if where else key


def _is_number(x: Any) -> bool:
    return (type(x) is float or type(x) is int) and not isinstance(x, bool)


# ----------------------------------------------------------------------------- document


@dataclass
class GltfDocument:
    """A parsed glTF file: its JSON (plain dicts and lists from `parse_json`), its buffers and
    where it came from. `path` labels every error; `folder` is where relative URIs resolve
    (None: only data: URIs are allowed). Readers of values check them (`obj`, `ref`, ...)."""

    path: Path | str
    json: dict
    buffers: list[memoryview] = field(default_factory=list)
    folder: Path | None = None
    _views: dict = field(default_factory=dict, repr=False)
    _accessors: dict = field(default_factory=dict, repr=False)

    # -- checked reads of JSON values (`where` is the JSON path of `parent`) ----------------
    def fail(self, msg: str) -> FormatError:
        return _err(self.path, msg)

    def table(self, name: str) -> list[dict]:
        """The top-level array `name` (checked to be an array of objects when read)."""
        return self.json.get(name) or []

    def obj(self, parent: dict, key: str, where: str) -> dict | None:
        value = parent.get(key)
        if value is None:
            return None
        if type(value) is not dict:
            raise self.fail(f"{_at(where, key)} must be an object, not {_kind(value)}")
        return value

    def objects(self, parent: dict, key: str, where: str) -> list[dict]:
        value = parent.get(key)
        if value is None:
            return []
        if type(value) is not list:
            raise self.fail(f"{_at(where, key)} must be an array, not {_kind(value)}")
        for i, item in enumerate(value):
            if type(item) is not dict:
                raise self.fail(f"{_at(where, key)}[{i}] must be an object, not {_kind(item)}")
        return value

    def integer(
        self,
        parent: dict,
        key: str,
        where: str,
        default: int | None = None,
        low: int = 0,
        high: int | None = None,
    ) -> int | None:
        value = parent.get(key)
        if value is None:
            return default
        if type(value) is not int:
            if type(value) is float and value.is_integer():
                value = int(value)  # 3.0 is the integer 3 in JSON
            else:
                raise self.fail(f"{_at(where, key)} must be an integer, not {_show(value)}")
        if value < low or (high is not None and value > high):
            top = "" if high is None else f" to {high}"
            raise self.fail(f"{_at(where, key)} = {value} is out of range ({low}{top})")
        return value

    def ref(self, parent: dict, key: str, where: str, table: str) -> int | None:
        """An index into the top-level array `table`, or None when the key is absent."""
        value = self.integer(parent, key, where)
        if value is not None and value >= len(self.table(table)):
            raise self.fail(
                f"{_at(where, key)} = {value}, but {table}[{value}] does not exist "
                f"(there are {len(self.table(table))})"
            )
        return value

    def refs(self, parent: dict, key: str, where: str, table: str) -> list[int]:
        value = parent.get(key)
        if value is None:
            return []
        if type(value) is not list:
            raise self.fail(f"{_at(where, key)} must be an array, not {_kind(value)}")
        n = len(self.table(table))
        for i, v in enumerate(value):
            if type(v) is not int or not 0 <= v < n:
                raise self.fail(
                    f"{_at(where, key)}[{i}] = {_show(v)} is not an index of {table} (0 to {n - 1})"
                )
        return value

    def num(
        self,
        parent: dict,
        key: str,
        where: str,
        default: float,
        low: float | None = None,
        high: float | None = None,
    ) -> float:
        value = parent.get(key)
        if value is None:
            return default
        if not _is_number(value):
            raise self.fail(f"{_at(where, key)} must be a number, not {_show(value)}")
        out = float(value)
        if not math.isfinite(out):
            raise self.fail(f"{_at(where, key)} = {_show(value)} is not a finite number")
        if (low is not None and out < low) or (high is not None and out > high):
            raise self.fail(f"{_at(where, key)} = {_show(value)} is out of range [{low}, {high}]")
        return out

    def nums(
        self,
        parent: dict,
        key: str,
        where: str,
        n: int,
        low: float | None = None,
        high: float | None = None,
    ) -> list[float] | None:
        """`n` finite numbers (in [low, high]) at `key`, or None when the key is absent."""
        value = parent.get(key)
        if value is None:
            return None
        if type(value) is not list or len(value) != n:
            raise self.fail(
                f"{_at(where, key)} must be an array of {n} numbers, not {_show(value)}"
            )
        for i, x in enumerate(value):
            if not _is_number(x):
                raise self.fail(f"{_at(where, key)}[{i}] must be a number, not {_show(x)}")
            if not math.isfinite(x):
                raise self.fail(f"{_at(where, key)}[{i}] = {_show(x)} is not a finite number")
            if (low is not None and x < low) or (high is not None and x > high):
                raise self.fail(
                    f"{_at(where, key)}[{i}] = {_show(x)} is out of range [{low}, {high}]"
                )
        return value

    def string(self, parent: dict, key: str, where: str, default: str | None = None) -> str | None:
        value = parent.get(key)
        if value is None:
            return default
        if type(value) is not str:
            raise self.fail(f"{_at(where, key)} must be a string, not {_show(value)}")
        return value

    def flag(self, parent: dict, key: str, where: str, default: bool = False) -> bool:
        value = parent.get(key)
        if value is None:
            return default
        if type(value) is not bool:
            raise self.fail(f"{_at(where, key)} must be true or false, not {_show(value)}")
        return value


def _parse_glb(path: object, data: bytes | memoryview) -> tuple[memoryview, memoryview | None]:
    """JSON chunk and BIN chunk (or None) of a GLB container, as views of `data`."""
    data = memoryview(data)
    if len(data) < 12:
        raise _err(path, f"truncated GLB: {len(data)} bytes, a GLB header needs 12")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        raise _err(path, f"not a GLB file (magic {bytes(magic)!r}, expected b'glTF')")
    if version != 2:
        raise _err(path, f"GLB version {version} is not supported (only glTF 2.0)")
    if length > len(data):
        raise _err(path, f"truncated GLB: header says {length} bytes, the file has {len(data)}")
    if length < 20:
        raise _err(path, f"bad GLB length {length} in the header")
    json_chunk: memoryview | None = None
    bin_chunk: memoryview | None = None
    offset = 12
    while offset < length:
        if offset + 8 > length:
            raise _err(path, f"truncated GLB: chunk header at byte {offset} cut off")
        chunk_len, chunk_type = struct.unpack_from("<II", data, offset)
        start = offset + 8
        if start + chunk_len > length:
            raise _err(
                path,
                f"truncated GLB: chunk at byte {offset} needs {chunk_len} bytes, "
                f"{length - start} remain",
            )
        chunk = data[start : start + chunk_len]  # a view: no copy, bounded by the file
        if json_chunk is None:
            if chunk_type != CHUNK_JSON:
                raise _err(path, "bad GLB: the first chunk is not JSON")
            json_chunk = chunk
        elif chunk_type == CHUNK_BIN and bin_chunk is None:
            bin_chunk = chunk
        offset = start + ((chunk_len + 3) & ~3)
    if json_chunk is None:
        raise _err(path, "bad GLB: no JSON chunk")
    return json_chunk, bin_chunk


def _read_regular_file(
    target: Path, label: object, what: str, limit: int, exact: int | None = None
) -> bytes:
    """The bytes of the regular file `target`: `exact` bytes (FormatError if it has fewer),
    else the whole file if it has at most `limit`. Devices, FIFOs and folders are refused
    before anything is read (opened non-blocking, so a FIFO cannot hang the loader)."""
    try:
        fd = os.open(
            target, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
        )
    except FileNotFoundError:
        raise _err(label, f"{what} {target} is missing") from None
    except OSError as exc:
        raise _err(label, f"{what} {target} cannot be read: {exc.strerror or exc}") from None
    with os.fdopen(fd, "rb") as f:
        info = os.fstat(f.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise _err(label, f"{what} {target} is not a regular file")
        if exact is not None:
            if info.st_size < exact:
                raise _err(
                    label,
                    f"{what} {target} has {info.st_size} bytes but byteLength says {exact} "
                    "(truncated?)",
                )
            size = exact
        else:
            if info.st_size > limit:
                raise _err(label, f"{what} {target} has {info.st_size} bytes, more than {limit}")
            size = info.st_size
        data = f.read(size)  # at most `size` bytes, even if the file grew meanwhile
    if len(data) < size:
        raise _err(label, f"{what} {target} is truncated ({len(data)} of {size} bytes)")
    return data


def _decode_data_uri(doc: GltfDocument, uri: str, what: str) -> bytes:
    """The payload of a data: URI (no bigger than the URI text, which is in memory already)."""
    head, comma, payload = uri.partition(",")
    if not comma:
        raise doc.fail(f"{what}: bad data URI (no ',' before the data)")
    try:
        if head.endswith(";base64"):
            return base64.b64decode(payload, validate=False)
        return urllib.parse.unquote_to_bytes(payload)
    except (ValueError, binascii.Error) as exc:
        raise doc.fail(f"{what}: bad data URI ({exc})") from None


def _uri_target(doc: GltfDocument, uri: str, what: str) -> Path:
    """The file a relative URI names, inside the model's folder (symlinks resolved); refuses
    absolute paths, `..` escapes, URI schemes, and every file URI when there is no folder."""
    shown = _show(uri)
    if doc.folder is None:
        raise doc.fail(
            f"{what} refers to the file {shown}; this glTF must be self-contained (its buffers "
            "and images in the GLB or in data: URIs)"
        )
    parts = urllib.parse.urlsplit(uri)
    if parts.scheme or parts.netloc:
        raise doc.fail(
            f"{what}: the URI {shown} is not a relative file name (only files beside the "
            "model and data: URIs are read)"
        )
    rel = urllib.parse.unquote(parts.path)
    if not rel or "\0" in rel or rel.startswith(("/", "\\")) or os.path.isabs(rel):
        raise doc.fail(
            f"{what}: the URI {shown} is an absolute path; only files inside the model's "
            f"folder {doc.folder} are read"
        )
    try:
        base = doc.folder.resolve()
        target = (base / rel).resolve()  # follows symlinks: a link may not lead out either
    except (OSError, RuntimeError) as exc:  # a symlink loop, an unreadable folder
        raise doc.fail(f"{what}: the URI {shown} cannot be resolved ({exc})") from None
    if target != base and base not in target.parents:
        raise doc.fail(
            f"{what}: the URI {shown} leads outside the model's folder {base}; only files "
            "inside it are read"
        )
    return target


def _load_uri(doc: GltfDocument, uri: str, what: str, exact: int | None, limit: int) -> bytes:
    """Bytes a buffer (`exact` = byteLength bytes) or image (at most `limit`) URI names."""
    if uri.startswith("data:"):
        data = _decode_data_uri(doc, uri, what)
        if exact is not None and len(data) < exact:
            raise doc.fail(f"{what} has {len(data)} bytes but byteLength says {exact} (truncated?)")
        return data
    target = _uri_target(doc, uri, what)
    return _read_regular_file(target, doc.path, f"{what} file", limit, exact)


def _check_extensions(doc: GltfDocument) -> None:
    for key in ("extensionsRequired", "extensionsUsed"):
        value = doc.json.get(key)
        if value is None:
            continue
        if type(value) is not list or not all(type(x) is str for x in value):
            raise doc.fail(f"{key} must be an array of strings, not {_show(value)}")
    required = doc.json.get("extensionsRequired") or []
    unsupported = sorted(set(required) - SUPPORTED_REQUIRED)
    if unsupported:
        advice = "; ".join(
            f"{name}: {_UNSUPPORTED_ADVICE.get(name, 'not supported; re-export without it')}"
            for name in unsupported
        )
        raise doc.fail(f"requires the unsupported extension(s) {', '.join(unsupported)} ({advice})")


def parse_document(
    data: bytes | memoryview, label: object, folder: Path | None, glb: bool | None = None
) -> GltfDocument:
    """Parse glTF or GLB `data` (GLB when it starts with the magic or `glb` is True) and load
    its buffers. `label` names it in errors; `folder` is where relative URIs resolve (None:
    only data: URIs). FormatError on any container, JSON or buffer problem."""
    data = memoryview(data)
    bin_chunk = None
    is_glb = bytes(data[:4]) == GLB_MAGIC or bool(glb)
    if is_glb:
        json_bytes, bin_chunk = _parse_glb(label, data)
        encoding = "utf-8"
    else:
        json_bytes, encoding = data, "utf-8-sig"
    try:
        text = str(json_bytes, encoding)
    except UnicodeDecodeError as exc:
        if is_glb:
            raise _err(label, f"bad GLB: the JSON chunk is not UTF-8 ({exc})") from None
        raise _err(label, "not a glTF file (neither GLB nor UTF-8 JSON)") from None
    root = parse_json(text, f"{label}: bad glTF JSON", FormatError)
    if type(root) is not dict or "asset" not in root:
        raise _err(label, "not a glTF file (no 'asset' object in the JSON)")
    doc = GltfDocument(label, root, [], folder)
    asset = doc.obj(root, "asset", "")
    version = doc.string(asset or {}, "version", "asset", "")
    if not version.startswith("2"):
        raise doc.fail(f"glTF version {version!r} is not supported (only 2.0)")
    for name in _TABLES:
        doc.objects(root, name, "")
    _check_extensions(doc)
    for i, buf in enumerate(doc.table("buffers")):
        where = f"buffers[{i}]"
        length = doc.integer(buf, "byteLength", where, low=1)
        if length is None:
            raise doc.fail(f"{where}.byteLength is missing")
        uri = doc.string(buf, "uri", where)
        if uri is None:
            if i != 0 or bin_chunk is None:
                raise doc.fail(f"buffer {i} has no uri and there is no GLB BIN chunk")
            if len(bin_chunk) < length:
                raise doc.fail(
                    f"buffer {i} has {len(bin_chunk)} bytes but byteLength says {length} "
                    "(truncated?)"
                )
            blob: bytes | memoryview = bin_chunk
        else:
            blob = _load_uri(doc, uri, f"buffer {i}", exact=length, limit=length)
        # Only byteLength bytes exist for the accessors (the chunk may carry padding).
        doc.buffers.append(memoryview(blob)[:length])
    return doc


def read_document(path: str | Path, allow_external_uris: bool = True) -> GltfDocument:
    """Parse a .glb or .gltf file and load its buffers; FormatError on any container problem.
    With `allow_external_uris=False` only data: URIs are followed (no file is read but `path`)."""
    path = Path(path)
    info = path.stat()  # a missing file raises FileNotFoundError, as open() would
    if stat.S_ISDIR(info.st_mode):
        raise IsADirectoryError(errno.EISDIR, "Is a directory", str(path))
    if not stat.S_ISREG(info.st_mode):
        raise _err(path, "is not a regular file (a device or pipe?)")
    data = _read_regular_file(path, path, "the model", MAX_MODEL_BYTES)
    folder = path.parent if allow_external_uris else None
    return parse_document(data, path, folder, glb=path.suffix.lower() == ".glb" or None)


# ----------------------------------------------------------------------------- accessors


def _view(doc: GltfDocument, index: int, what: str) -> tuple[memoryview, int, int, int | None]:
    """(buffer, offset of bufferView `index` in it, its byteLength, byteStride or None), the
    view's fields checked and its bytes inside the buffer."""
    views = doc.table("bufferViews")
    if type(index) is not int or not 0 <= index < len(views):
        raise doc.fail(f"{what}: bufferView {_show(index)} does not exist")
    cached = doc._views.get(index)
    if cached is not None:
        return cached
    view = views[index]
    where = f"bufferViews[{index}]"
    buffer = doc.ref(view, "buffer", where, "buffers")
    if buffer is None:
        raise doc.fail(f"{where}.buffer is missing")
    start = doc.integer(view, "byteOffset", where, 0)
    length = doc.integer(view, "byteLength", where, low=1)
    if length is None:
        raise doc.fail(f"{where}.byteLength is missing")
    stride = doc.integer(view, "byteStride", where, None, low=4, high=252)
    if stride is not None and stride % 4:
        raise doc.fail(f"{where}.byteStride = {stride} must be a multiple of 4 (4 to 252)")
    buf = doc.buffers[buffer]
    if start + length > len(buf):
        raise doc.fail(
            f"{what}: bufferView {index} (bytes {start}..{start + length}) is outside buffer "
            f"{buffer} ({len(buf)} bytes)"
        )
    out = (buf, start, length, stride)
    doc._views[index] = out
    return out


def _read_strided(
    doc: GltfDocument,
    view_index: int,
    byte_offset: int,
    count: int,
    dtype: np.dtype,
    cols: int,
    rows: int,
    what: str,
    vertex_stride: bool = True,
) -> np.ndarray:
    """(count, cols * rows) raw components, column-major per element, copied out of the view
    (the copy is at most the view's size: the range is checked first)."""
    buf, view_start, view_len, stride = _view(doc, view_index, what)
    size = dtype.itemsize
    col_bytes = rows * size
    col_stride = (col_bytes + 3) & ~3 if cols > 1 else col_bytes  # matrix columns: 4-aligned
    elem_bytes = col_stride * (cols - 1) + col_bytes
    if stride is not None and vertex_stride:
        if stride < elem_bytes or stride % size:
            raise doc.fail(
                f"{what}: bufferViews[{view_index}].byteStride = {stride} does not fit its "
                f"elements ({elem_bytes} bytes of {size}-byte components)"
            )
    else:
        stride = (elem_bytes + 3) & ~3 if cols > 1 else elem_bytes
    if count == 0:
        return np.zeros((0, cols * rows), dtype=dtype)
    end = byte_offset + stride * (count - 1) + elem_bytes
    if end > view_len:
        raise doc.fail(
            f"{what}: needs bytes {byte_offset}..{end} of bufferView {view_index}, "
            f"which has only {view_len} (accessor out of bounds)"
        )
    arr = np.ndarray(
        shape=(count, cols, rows),
        dtype=dtype,
        buffer=buf,
        offset=view_start + byte_offset,
        strides=(stride, col_stride, size),
    )
    return arr.reshape(count, cols * rows).copy()


def accessor_info(doc: GltfDocument, index: int, what: str) -> tuple[dict, str]:
    """(accessor `index`'s JSON, `what` extended with its index and name) or FormatError."""
    accessors = doc.table("accessors")
    if type(index) is not int or not 0 <= index < len(accessors):
        raise doc.fail(f"{what}: accessor {_show(index)} does not exist")
    acc = accessors[index]
    name = acc.get("name")
    label = f"accessor {index}" + (f" {_show(name)}" if type(name) is str and name else "")
    return acc, f"{what} ({label})"


def read_accessor(doc: GltfDocument, index: int, what: str = "accessor") -> np.ndarray:
    """Accessor `index` as an array (count, n) (SCALAR gives (count,)); normalized integer
    accessors become float64 in [0, 1] / [-1, 1]; sparse substitution applied. Float data must
    be finite (FormatError naming the accessor otherwise). The result is cached per accessor
    and read-only: callers copy (astype, arithmetic) before changing it."""
    acc, what = accessor_info(doc, index, what)
    cached = doc._accessors.get(index)
    if cached is not None:
        return cached
    where = f"accessors[{index}]"
    component = doc.integer(acc, "componentType", where)
    if component not in _COMPONENT:
        raise doc.fail(f"{where}.componentType = {_show(acc.get('componentType'))} is unknown")
    kind = doc.string(acc, "type", where)
    if kind not in _TYPE:
        raise doc.fail(f"{where}.type = {_show(acc.get('type'))} is unknown")
    count = doc.integer(acc, "count", where)
    if count is None:
        raise doc.fail(f"{where}.count is missing")
    normalized = doc.flag(acc, "normalized", where)
    dtype = _COMPONENT[component]
    cols, rows = _TYPE[kind]
    n = cols * rows
    view = doc.ref(acc, "bufferView", where, "bufferViews")
    offset = doc.integer(acc, "byteOffset", where, 0)
    if view is not None:
        out = _read_strided(doc, view, offset, count, dtype, cols, rows, what)
    else:
        if count * n * dtype.itemsize > MAX_ZERO_ACCESSOR_BYTES:
            raise doc.fail(
                f"{where}.count = {count} without a bufferView would allocate "
                f"{count * n * dtype.itemsize} bytes of zeros (at most {MAX_ZERO_ACCESSOR_BYTES})"
            )
        out = np.zeros((count, n), dtype=dtype)
    sparse = doc.obj(acc, "sparse", where)
    if sparse is not None:
        out = _apply_sparse(doc, sparse, out, count, dtype, cols, rows, where, what)
    if component == 5126 and out.size:
        finite = np.isfinite(out)
        if not finite.all():
            bad = int(np.flatnonzero(~finite.all(axis=1))[0])
            raise doc.fail(
                f"{what}: element {bad} is {out[bad].tolist()}; accessor data must be finite"
            )
    if normalized and component in _NORMALIZE:
        out = np.maximum(out.astype(np.float64) / _NORMALIZE[component], -1.0)
    out = out[:, 0] if n == 1 else out
    out.setflags(write=False)
    doc._accessors[index] = out
    return out


def _apply_sparse(
    doc: GltfDocument,
    sparse: dict,
    out: np.ndarray,
    count: int,
    dtype: np.dtype,
    cols: int,
    rows: int,
    where: str,
    what: str,
) -> np.ndarray:
    where = f"{where}.sparse"
    k = doc.integer(sparse, "count", where, low=1)
    indices = doc.obj(sparse, "indices", where)
    values = doc.obj(sparse, "values", where)
    if k is None or indices is None or values is None:
        raise doc.fail(f"{where} needs count, indices and values")
    if k > count:
        raise doc.fail(f"{where}.count = {k} is more than the accessor's count {count}")
    itype = doc.integer(indices, "componentType", f"{where}.indices")
    if itype not in (5121, 5123, 5125):
        raise doc.fail(f"{where}.indices.componentType = {_show(itype)} must be 5121, 5123 or 5125")
    iview = doc.ref(indices, "bufferView", f"{where}.indices", "bufferViews")
    vview = doc.ref(values, "bufferView", f"{where}.values", "bufferViews")
    if iview is None or vview is None:
        raise doc.fail(f"{where}: indices and values need a bufferView")
    idx = _read_strided(
        doc,
        iview,
        doc.integer(indices, "byteOffset", f"{where}.indices", 0),
        k,
        _COMPONENT[itype],
        1,
        1,
        what + " sparse indices",
        vertex_stride=False,
    )[:, 0].astype(np.int64)
    if np.any(idx >= count):
        raise doc.fail(f"{what}: sparse index {int(idx.max())} >= count {count}")
    vals = _read_strided(
        doc,
        vview,
        doc.integer(values, "byteOffset", f"{where}.values", 0),
        k,
        dtype,
        cols,
        rows,
        what + " sparse values",
        vertex_stride=False,
    )
    out = out.copy() if not out.flags.writeable else out
    out[idx] = vals
    return out


def _mat4(cols: np.ndarray) -> np.ndarray:
    """Column-major (..., 16) -> (..., 4, 4) for column vectors."""
    return np.swapaxes(np.asarray(cols, dtype=np.float64).reshape(*cols.shape[:-1], 4, 4), -1, -2)


# ----------------------------------------------------------------------------- nodes


@dataclass
class _Nodes:
    """The node hierarchy in arrays (N nodes).

    local    (N, 4, 4) local transforms; world (N, 4, 4) scene-space transforms (metres)
    parents  N parent nodes or -1; depth: N depths, 0 for roots (lists: read one at a time)
    order    the N nodes, parents before children (breadth first from the roots)
    mesh, skin  N indices or -1; names: N node names (None where unnamed)
    children    per node, its child nodes
    """

    local: np.ndarray
    world: np.ndarray
    parents: list[int]
    depth: list[int]
    order: list[int]
    mesh: list[int]
    skin: list[int]
    names: list[str | None]
    children: list[list[int]]


def _nodes(doc: GltfDocument) -> _Nodes:
    """Check every node and build the hierarchy and transforms in time linear in N."""
    nodes = doc.table("nodes")
    n = len(nodes)
    parents = [-1] * n
    children: list[list[int]] = [[]] * n
    mesh: list = [None] * n  # raw JSON values until checked, then -1 for none
    skin: list = [None] * n
    names: list[str | None] = [None] * n
    trs_t = [[0.0, 0.0, 0.0]] * n
    trs_r = [[0.0, 0.0, 0.0, 1.0]] * n
    trs_s = [[1.0, 1.0, 1.0]] * n
    matrices: dict[int, list] = {}
    # The loop does only what must be per node (the hierarchy, shapes); value types are
    # checked for all nodes at once afterwards, and the slow per-node checks run only to word
    # an error naming the node, the key and the value.
    for i, node in enumerate(nodes):
        kids = node.get("children")
        if kids is not None:
            if type(kids) is not list:
                raise doc.fail(f"nodes[{i}].children must be an array, not {_kind(kids)}")
            for c in kids:
                if type(c) is not int or not 0 <= c < n:
                    raise doc.fail(f"node {i} has child {_show(c)}, which does not exist")
                if parents[c] >= 0:
                    raise doc.fail(f"node {c} has two parents ({parents[c]} and {i})")
                parents[c] = i
            children[i] = kids
        v = node.get("translation")
        if v is not None:
            if type(v) is not list or len(v) != 3:
                doc.nums(node, "translation", f"nodes[{i}]", 3)  # raises
            trs_t[i] = v
        v = node.get("rotation")
        if v is not None:
            if type(v) is not list or len(v) != 4:
                doc.nums(node, "rotation", f"nodes[{i}]", 4)
            trs_r[i] = v
        v = node.get("scale")
        if v is not None:
            if type(v) is not list or len(v) != 3:
                doc.nums(node, "scale", f"nodes[{i}]", 3)
            trs_s[i] = v
        if "matrix" in node:
            mat = doc.nums(node, "matrix", f"nodes[{i}]", 16)
            if mat is not None:
                matrices[i] = mat
        v = node.get("mesh")
        if v is not None:
            mesh[i] = v
        v = node.get("skin")
        if v is not None:
            skin[i] = v
        names[i] = node.get("name")

    for key, store in (("translation", trs_t), ("rotation", trs_r), ("scale", trs_s)):
        if not set(map(type, itertools.chain.from_iterable(store))) <= {int, float}:
            size = len(store[0])
            for i, node in enumerate(nodes):
                doc.nums(node, key, f"nodes[{i}]", size)
    for key, values, table in (("mesh", mesh, "meshes"), ("skin", skin, "skins")):
        present = [v for v in values if v is not None]
        count = len(doc.table(table))
        if not (
            set(map(type, present)) <= {int}
            and (not present or (min(present) >= 0 and max(present) < count))
        ):
            for i, node in enumerate(nodes):
                doc.ref(node, key, f"nodes[{i}]", table)  # raises at the first bad one
        values[:] = [-1 if v is None else v for v in values]
    if not set(map(type, names)) <= {str, type(None)}:
        for i, node in enumerate(nodes):
            doc.string(node, "name", f"nodes[{i}]")
    t = np.array(trs_t, dtype=np.float64).reshape(n, 3)
    r = np.array(trs_r, dtype=np.float64).reshape(n, 4)
    s = np.array(trs_s, dtype=np.float64).reshape(n, 3)
    for key, arr in (("translation", t), ("rotation", r), ("scale", s)):
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():  # 1e999 in the JSON reads as infinity
            i = int(np.flatnonzero(bad)[0])
            doc.nums(nodes[i], key, f"nodes[{i}]", arr.shape[1])  # raises, naming the element
    length = np.linalg.norm(r, axis=1)
    if np.any(length < 1e-6):
        i = int(np.flatnonzero(length < 1e-6)[0])
        raise doc.fail(f"nodes[{i}].rotation = {_show(nodes[i]['rotation'])} is not a rotation")
    local = trs_to_matrix(t, r / length[:, None], s) if n else np.zeros((0, 4, 4))
    for i, m in matrices.items():
        mat = _mat4(np.asarray(m, dtype=np.float64))
        if np.abs(mat[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
            raise doc.fail(
                f"nodes[{i}].matrix = {_show(m)} is not an affine transform "
                "(its last row must be 0, 0, 0, 1)"
            )
        local[i] = mat

    # Breadth first from the roots: every node is reached exactly once unless it is on a
    # cycle (a node has at most one parent), so this is linear and never recursive.
    order = [i for i in range(n) if parents[i] < 0]
    depth = [0] * n
    k = 0
    while k < len(order):
        i = order[k]
        k += 1
        d = depth[i] + 1
        for c in children[i]:
            depth[c] = d
        order.extend(children[i])
    if len(order) != n:
        reached = bytearray(n)
        for i in order:
            reached[i] = 1
        first = reached.index(0)
        raise doc.fail(f"the node hierarchy has a cycle through node {first}")
    return _Nodes(local, _node_worlds(local, parents, depth, order), parents, depth, order,
                  mesh, skin, names, children)  # fmt: skip


def _node_worlds(
    local: np.ndarray, parents: list[int], depth: list[int], order: list[int]
) -> np.ndarray:
    """World transforms (N, 4, 4) = world[parent] @ local, composed level by level (one batched
    matmul per depth) or, for deep narrow hierarchies, node by node in `order`: linear in N
    either way, no recursion."""
    world = local.copy()
    n = len(local)
    levels = max(depth, default=0) + 1
    if levels * 8 > n:  # few nodes per level: one matmul per node is cheaper
        for i in order:
            p = parents[i]
            if p >= 0:
                np.matmul(world[p], local[i], out=world[i])
        return world
    d = np.asarray(depth)
    by_depth = np.argsort(d, kind="stable")
    ends = np.cumsum(np.bincount(d))
    p = np.asarray(parents)
    for level in range(1, levels):
        idx = by_depth[ends[level - 1] : ends[level]]
        world[idx] = world[p[idx]] @ local[idx]
    return world


def _unique_names(nodes: _Nodes, picked: list[int]) -> list[str]:
    """Joint names of the nodes `picked`: the node's name, "node<i>" when it has none, and a
    suffix "_<i>" on a repeated name."""
    raw = [nodes.names[i] or f"node{i}" for i in picked]
    if len(set(raw)) == len(raw):
        return raw
    names: list[str] = []
    seen: set[str] = set()
    for i in picked:
        base = nodes.names[i] or f"node{i}"
        name = base
        k = 0
        while name in seen:  # "a", "a" -> "a", "a_7" (never a clash with a later "a_7")
            name = f"{base}_{i}" if k == 0 else f"{base}_{i}_{k}"
            k += 1
        seen.add(name)
        names.append(name)
    return names


def _preorder(parents: list[int]) -> np.ndarray:
    """(J,) the depth-first preorder of a forest given by `parents` (roots and children in
    index order), as `Skeleton.from_unordered` orders joints; iterative, linear in J."""
    n = len(parents)
    children: list[list[int]] = [[] for _ in range(n)]
    roots = []
    for i, p in enumerate(parents):
        (roots if p < 0 else children[p]).append(i)
    order: list[int] = []
    stack = roots[::-1]
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(children[i][::-1])
    return np.array(order, dtype=np.int64)


def _skeleton_nodes(doc: GltfDocument, nodes: _Nodes, joint_nodes: list[int], animated: set[int]):
    """The nodes that become joints of a skinned file: everything from the skin joints' common
    ancestor down to each joint (from each root when there is none), plus an animated ancestor
    of that common ancestor (root motion on an "Armature" node) and what lies between. Linear:
    every walk up stops at a node an earlier walk passed."""
    parents, depth = nodes.parents, nodes.depth
    n = len(parents)
    on_path = bytearray(n)
    x = joint_nodes[0]
    while x >= 0:
        on_path[x] = 1
        x = parents[x]
    meet = [-2] * n  # the node of the first joint's path each visited node leads up to
    lca_depth = depth[joint_nodes[0]]
    common = True
    for j in joint_nodes[1:]:
        walk = []
        x = j
        while x >= 0 and not on_path[x] and meet[x] == -2:
            walk.append(x)
            x = parents[x]
        hit = -1 if x < 0 else (x if on_path[x] else meet[x])
        for w in walk:
            meet[w] = hit
        if hit < 0:
            common = False
        else:
            lca_depth = min(lca_depth, depth[hit])
    top = 0
    if common:
        top = lca_depth
        x = joint_nodes[0]
        while depth[x] > lca_depth:
            x = parents[x]
        x = parents[x]  # strictly above the common ancestor
        while x >= 0:
            if x in animated:
                top = depth[x]
            x = parents[x]
    included = bytearray(n)
    for j in joint_nodes:
        x = j
        while x >= 0 and not included[x] and depth[x] >= top:
            included[x] = 1
            x = parents[x]
    return included


# ----------------------------------------------------------------------------- meshes


def vertex_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) float32 of triangles `faces` (F, 3)."""
    p = positions.astype(np.float64)
    normals = np.zeros_like(p)
    if len(faces):
        a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
        fn = np.cross(b - a, c - a)
        for k in range(3):
            np.add.at(normals, faces[:, k], fn)
    n = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(n > 1e-20, normals / np.where(n > 1e-20, n, 1.0), [0.0, 1.0, 0.0])
    return normals.astype(np.float32)


def _triangles(doc: GltfDocument, prim: dict, count: int, where: str, what: str):
    mode = doc.integer(prim, "mode", where, 4, high=6)
    indices = doc.ref(prim, "indices", where, "accessors")
    if indices is not None:
        acc, _ = accessor_info(doc, indices, what)
        if acc.get("componentType") not in (5121, 5123, 5125) or acc.get("type") != "SCALAR":
            raise doc.fail(
                f"{what}: indices must be SCALAR unsigned byte, short or int ({_has(acc, indices)})"
            )
        idx = read_accessor(doc, indices, what + " indices").astype(np.int64).reshape(-1)
    else:
        idx = np.arange(count, dtype=np.int64)
    if len(idx) and idx.max() >= count:
        raise doc.fail(f"{what}: vertex index {int(idx.max())} >= vertex count {count}")
    if mode == 4:
        tris = idx[: len(idx) // 3 * 3].reshape(-1, 3)
    elif mode == 5:  # strip: alternate the winding so every triangle faces the same way
        k = np.arange(max(len(idx) - 2, 0))
        tris = np.stack([idx[k], idx[k + 1 + (k % 2)], idx[k + 2 - (k % 2)]], axis=1)
    elif mode == 6:
        k = np.arange(1, max(len(idx) - 1, 1))
        tris = np.stack([np.full(len(k), idx[0]), idx[k], idx[k + 1]], axis=1) if len(idx) else idx
    else:
        return None  # points and lines are not drawn as a skin
    return tris.reshape(-1, 3).astype(np.uint32)


def _image(doc: GltfDocument, image_index: int, cache: dict) -> np.ndarray | None:
    """Image `image_index` decoded (see `_decode_image`), once per file."""
    if image_index not in cache:
        cache[image_index] = _decode_image(doc, image_index)
    return cache[image_index]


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
        buf, start, length, _ = _view(doc, view, what)
        blob = bytes(buf[start : start + length])
    elif uri:
        blob = _load_uri(doc, uri, what, exact=None, limit=MAX_IMAGE_FILE_BYTES)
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


@dataclass
class _Material:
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


def _material(doc: GltfDocument, index: int | None, cache: dict) -> _Material:
    key = ("material", index)
    if key in cache:
        return cache[key]
    out = _Material(np.array([0.8, 0.8, 0.8, 1.0], dtype=np.float32))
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


def _attribute(
    doc: GltfDocument,
    attrs: dict,
    name: str,
    count: int,
    what: str,
    where: str,
    kinds: tuple[str, ...],
) -> tuple[np.ndarray, dict] | None:
    """Vertex attribute `name` of the primitive at JSON path `where` (None if absent), checked
    to be one of `kinds` with `count` elements (any count if negative); also returns the
    accessor's JSON (component type, normalized)."""
    index = doc.ref(attrs, name, f"{where}.attributes", "accessors")
    if index is None:
        return None
    acc, _ = accessor_info(doc, index, f"{what} {name}")
    if acc.get("type") not in kinds:
        raise doc.fail(f"{what}: {name} must be {' or '.join(kinds)} ({_has(acc, index)})")
    data = read_accessor(doc, index, f"{what} {name}")
    if count >= 0 and len(data) != count:
        raise doc.fail(f"{what}: {name} has {len(data)} elements but POSITION has {count}")
    return data, acc | {"index": index}


def _influences(
    doc: GltfDocument, attrs: dict, count: int, skin_joints: np.ndarray, what: str, where: str
) -> tuple[np.ndarray, np.ndarray]:
    """(joints (V, K) uint16 skeleton indices, weights (V, K) float32 normalized)."""
    sets = []
    for n in range(2):
        j_name, w_name = f"JOINTS_{n}", f"WEIGHTS_{n}"
        has_j, has_w = attrs.get(j_name) is not None, attrs.get(w_name) is not None
        if not has_j and not has_w:
            break
        if not has_j or not has_w:
            raise doc.fail(f"{what}: JOINTS_{n} and WEIGHTS_{n} must come together")
        j, ja = _attribute(doc, attrs, j_name, count, what, where, ("VEC4",))
        if ja.get("componentType") not in (5121, 5123) or ja.get("normalized") is True:
            raise doc.fail(
                f"{what}: JOINTS_{n} must be UNSIGNED_BYTE or UNSIGNED_SHORT "
                f"({_has(ja, ja['index'])})"
            )
        w, wa = _attribute(doc, attrs, w_name, count, what, where, ("VEC4",))
        if not (
            wa.get("componentType") == 5126
            or (wa.get("componentType") in (5121, 5123) and wa.get("normalized") is True)
        ):
            raise doc.fail(
                f"{what}: WEIGHTS_{n} must be FLOAT or normalized UNSIGNED_BYTE/UNSIGNED_SHORT "
                f"({_has(wa, wa['index'])})"
            )
        sets.append((j.astype(np.int64), w.astype(np.float64)))
    if not sets:
        raise doc.fail(f"{what}: a skinned mesh needs JOINTS_0 and WEIGHTS_0")
    joints = np.concatenate([s[0] for s in sets], axis=1)
    weights = np.concatenate([s[1] for s in sets], axis=1)
    weights = np.where(weights > 0, weights, 0.0)
    used = weights > 0
    if np.any(joints[used] >= len(skin_joints)):
        bad = int(joints[used].max())
        raise doc.fail(
            f"{what}: joint index {bad} is out of range (the skin has {len(skin_joints)} joints)"
        )
    joints = np.where(used, joints, 0)
    mapped = skin_joints[np.clip(joints, 0, len(skin_joints) - 1)]
    total = weights.sum(axis=1, keepdims=True)
    empty = total[:, 0] <= 0
    weights = np.where(total > 0, weights / np.where(total > 0, total, 1.0), 0.0)
    weights[empty, 0] = 1.0  # an unweighted vertex follows the skin's first joint
    mapped = np.where(weights > 0, mapped, 0)
    return mapped.astype(np.uint16), weights.astype(np.float32)


def _vertex_colors(
    doc: GltfDocument, attrs: dict, count: int, what: str, where: str
) -> np.ndarray | None:
    """COLOR_0 as (V, 4) float32 linear RGBA (alpha 1 for VEC3), or None."""
    got = _attribute(doc, attrs, "COLOR_0", count, what, where, ("VEC3", "VEC4"))
    if got is None:
        return None
    data, acc = got
    component = acc.get("componentType")
    if not (component == 5126 or (component in (5121, 5123) and acc.get("normalized") is True)):
        raise doc.fail(
            f"{what}: COLOR_0 must be FLOAT or normalized UNSIGNED_BYTE/UNSIGNED_SHORT "
            f"({_has(acc, acc['index'])})"
        )
    colors = np.ones((count, 4), dtype=np.float32)
    colors[:, : data.shape[1]] = np.clip(data, 0.0, 1.0)
    return colors


# ----------------------------------------------------------------------------- loading


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector while loading: a large file's JSON is millions of
    objects, and every few hundred new ones (each node's lists, each array) make the collector
    walk them all again (half of a 100k-node load). Loading makes no reference cycles; the
    pause is process-wide, but short, and reference counting still frees memory."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def load_gltf(path: str | Path, allow_external_uris: bool = True) -> Character:
    """A `Character` from a .glb/.gltf file (see the module docstring for the model space).
    Buffer and image URIs resolve inside the file's folder only; `allow_external_uris=False`
    refuses every URI that is not a data: URI."""
    with _gc_paused():
        doc = read_document(path, allow_external_uris)
        return _load_checked(doc, Path(path).stem, Path(path))


def load_gltf_bytes(data: bytes, name: str, where: str | None = None) -> Character:
    """A `Character` from the bytes of a .glb or self-contained .gltf that has no folder (e.g.
    a character embedded in a take): no file is ever read, so every buffer or image must be in
    the GLB BIN chunk, a bufferView or a data: URI (FormatError otherwise).

    name   the file name it had (its stem names the character; ".glb" forces GLB parsing)
    where  what errors start with (default `name`)"""
    label = where or name
    glb = Path(name).suffix.lower() == ".glb" or None
    with _gc_paused():
        doc = parse_document(data, label, None, glb=glb)
        return _load_checked(doc, Path(name).stem, None)


def _load_checked(doc: GltfDocument, name: str, source: Path | None) -> Character:
    try:
        return _load_document(doc, name, source)
    except FormatError:
        raise
    except RigError as exc:  # a Skeleton, SkinnedMesh or Channel refusing what it was given
        raise doc.fail(str(exc)) from None
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:
        # a case the checks above missed: still one line naming the file
        raise doc.fail(
            f"malformed glTF: a property is missing or has the wrong type ({exc})"
        ) from None


def _animated_nodes(doc: GltfDocument) -> set[int]:
    out = set()
    for ai, anim in enumerate(doc.table("animations")):
        for ci, ch in enumerate(doc.objects(anim, "channels", f"animations[{ai}]")):
            target = doc.obj(ch, "target", f"animations[{ai}].channels[{ci}]")
            if target is None:
                continue
            where = f"animations[{ai}].channels[{ci}].target"
            node = doc.ref(target, "node", where, "nodes")
            if node is not None and doc.string(target, "path", where) in (
                "translation",
                "rotation",
                "scale",
            ):
                out.add(node)
    return out


def _load_document(doc: GltfDocument, name: str, source: Path | None) -> Character:
    nodes = _nodes(doc)
    local, world, parents = nodes.local, nodes.world, nodes.parents
    n_nodes = len(parents)
    skins = doc.table("skins")
    skin_joint_lists = [
        doc.refs(skin, "joints", f"skins[{si}]", "nodes") for si, skin in enumerate(skins)
    ]

    # --- which nodes become joints
    if skins:
        joint_nodes = list(dict.fromkeys(n for sj in skin_joint_lists for n in sj))
        if not joint_nodes:
            raise doc.fail("the skin has no joints")
        included = _skeleton_nodes(doc, nodes, joint_nodes, _animated_nodes(doc))
    else:
        _animated_nodes(doc)  # checks the channels' targets like the skinned path does
        scene_index = doc.integer(doc.json, "scene", "", 0)
        scenes = doc.table("scenes")
        if 0 <= scene_index < len(scenes):
            roots = doc.refs(scenes[scene_index], "nodes", f"scenes[{scene_index}]", "nodes")
        else:
            roots = [i for i in range(n_nodes) if parents[i] < 0]
        included = bytearray(n_nodes)
        stack = list(roots)
        while stack:
            i = stack.pop()
            if not included[i]:
                included[i] = 1
                stack.extend(nodes.children[i])
        if not any(included):
            raise doc.fail("has no nodes to build a skeleton from")
    order_nodes = np.flatnonzero(np.frombuffer(bytes(included), dtype=np.uint8))
    position = np.full(n_nodes, -1, dtype=np.int64)
    position[order_nodes] = np.arange(len(order_nodes))
    node_parents = np.asarray(parents, dtype=np.int64)[order_nodes]
    sk_parents = np.where(node_parents >= 0, position[np.maximum(node_parents, 0)], -1)
    # a skeleton root carries its ancestors' transforms
    rest_local = np.where((sk_parents >= 0)[:, None, None], local[order_nodes], world[order_nodes])
    t, q, s = matrix_to_trs(rest_local)
    bind_world = world[order_nodes].copy()
    for si in reversed(range(len(skins))):  # the first skin wins on conflicts
        sj = skin_joint_lists[si]
        where = f"skins[{si}]"
        ibm_index = doc.ref(skins[si], "inverseBindMatrices", where, "accessors")
        if ibm_index is None or not sj:
            mats = np.broadcast_to(np.eye(4), (len(sj), 4, 4))
        else:
            ibm = read_accessor(doc, ibm_index, f"skin {si} inverseBindMatrices")
            if ibm.shape != (len(sj), 16):
                raise doc.fail(f"skin {si}: inverseBindMatrices must be {len(sj)} MAT4")
            mats = _mat4(ibm)
        if len(sj):
            det = np.linalg.det(mats)
            if np.any(~(np.abs(det) > 1e-30)):
                k = int(np.flatnonzero(~(np.abs(det) > 1e-30))[0])
                raise doc.fail(f"inverse bind matrix of joint node {sj[k]} is singular")
            bind_world[position[sj]] = np.linalg.inv(mats)
    # Exporters often put the whole rig under a node (Z-up to Y-up, armature scale) that the
    # inverse bind matrices do not include: then every skin joint's rest @ inverse bind is the
    # same matrix C. Baking C into the skinned vertices (and out of the inverse binds) makes the
    # bind mesh the mesh seen at the rest pose, with an identity palette; skinning is unchanged.
    bake = np.eye(4)
    if skins:
        skin_nodes = np.array([n for sj in skin_joint_lists for n in sj], dtype=np.int64)
        rb = world[skin_nodes] @ np.linalg.inv(bind_world[position[skin_nodes]])
        size = max(1.0, float(np.abs(rb[:, :3, 3]).max()))
        if np.allclose(rb, rb[0], atol=1e-4 * size, rtol=0) and abs(np.linalg.det(rb[0])) > 1e-12:
            bake = rb[0]
            unique = np.unique(position[skin_nodes])
            bind_world[unique] = bake @ bind_world[unique]
    singular = ~(np.abs(np.linalg.det(bind_world)) > 1e-30)
    if np.any(singular):
        node = int(order_nodes[int(np.flatnonzero(singular)[0])])
        raise doc.fail(
            f"node {node}: its transform is singular (a zero scale?), so it cannot be a joint"
        )
    inverse_bind = np.linalg.inv(bind_world)
    for what, arr in (("rest transform", t), ("rest transform", q), ("rest transform", s),
                      ("bind transform", inverse_bind)):  # fmt: skip
        bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
        if bad.any():
            node = int(order_nodes[int(np.flatnonzero(bad)[0])])
            raise doc.fail(f"node {node}: its {what} is degenerate (a zero or huge scale?)")
    names = _unique_names(nodes, order_nodes.tolist())
    order = _preorder(sk_parents.tolist())
    new_index = np.empty(len(order), dtype=np.int64)
    new_index[order] = np.arange(len(order))
    picked = sk_parents[order]
    skeleton = Skeleton(  # the joint order of Skeleton.from_unordered, built in O(J)
        names=tuple(names[i] for i in order.tolist()),
        parents=np.where(picked >= 0, new_index[np.maximum(picked, 0)], -1),
        rest_translations=t[order],
        rest_rotations=q[order],
        rest_scales=s[order],
        inverse_bind=inverse_bind[order],
    )
    node_to_joint = np.full(n_nodes, -1, dtype=np.int64)
    node_to_joint[order_nodes[order]] = np.arange(len(order))
    joint_rest_world = world[order_nodes[order]]
    joint_bind_world = np.linalg.inv(skeleton.inverse_bind)

    # --- meshes
    meshes: list[SkinnedMesh] = []
    cache: dict = {}  # materials and decoded images, shared by the primitives using them
    mesh_table = doc.table("meshes")
    for ni in range(n_nodes):
        mi = nodes.mesh[ni]
        if mi < 0:
            continue
        mesh = mesh_table[mi]
        skin_joints = None
        rigid = 0
        if nodes.skin[ni] >= 0:
            skin_joints = node_to_joint[np.asarray(skin_joint_lists[nodes.skin[ni]], np.int64)]
            vertex_xform = None
        else:
            anc = ni
            while anc >= 0 and node_to_joint[anc] < 0:
                anc = parents[anc]
            rigid = int(node_to_joint[anc]) if anc >= 0 else 0
            # the node's rest placement, carried into the bind pose of the joint it follows
            rest = joint_rest_world[rigid]
            if not abs(np.linalg.det(rest[:3, :3])) > 1e-30:
                raise doc.fail(
                    f"node {ni}: the joint its mesh follows has a singular rest transform"
                )
            vertex_xform = joint_bind_world[rigid] @ np.linalg.inv(rest) @ world[ni]
        prims = doc.objects(mesh, "primitives", f"meshes[{mi}]")
        mesh_name = doc.string(mesh, "name", f"meshes[{mi}]") or f"mesh{mi}"
        for pi, prim in enumerate(prims):
            part = _primitive(doc, mi, pi, prim, skin_joints, bake, vertex_xform, rigid, cache)
            if part is None:
                continue
            part.name = mesh_name if len(prims) == 1 else f"{mesh_name}.{pi}"
            meshes.append(part)

    # skeleton roots carry their (non-joint) ancestors' transform in their rest pose; their
    # animation channels get it too
    baked = {
        int(node_to_joint[n]): world[parents[n]]
        for n in order_nodes.tolist()
        if parents[n] >= 0 and position[parents[n]] < 0
    }
    animations = [
        _animation(doc, ai, anim, node_to_joint, skeleton, baked)
        for ai, anim in enumerate(doc.table("animations"))
    ]
    return Character(name, skeleton, meshes, [a for a in animations if a.channels], source)


def _primitive(
    doc: GltfDocument,
    mi: int,
    pi: int,
    prim: dict,
    skin_joints: np.ndarray | None,
    bake: np.ndarray,
    vertex_xform: np.ndarray | None,
    rigid: int,
    cache: dict,
) -> SkinnedMesh | None:
    """Primitive `pi` of mesh `mi` as a SkinnedMesh (None for points and lines), its vertices
    in bind-pose model space (`bake` for skinned, `vertex_xform` (4, 4) for rigid meshes)."""
    what = f"mesh {mi} primitive {pi}"
    where = f"meshes[{mi}].primitives[{pi}]"
    top = rigid if skin_joints is None else int(skin_joints.max(initial=0))
    if top > MAX_MESH_JOINT:
        raise doc.fail(
            f"{what} is bound to joint {top}, but a mesh's joint indices end at {MAX_MESH_JOINT} "
            "(16 bits); the skeleton is too large to skin meshes"
        )
    attrs = doc.obj(prim, "attributes", where)
    got = None if attrs is None else _attribute(doc, attrs, "POSITION", -1, what, where, ("VEC3",))
    if got is None:
        raise doc.fail(f"{what} has no POSITION")
    pos = got[0]
    pos = pos.astype(np.float64)
    count = len(pos)
    faces = _triangles(doc, prim, count, where, what)
    if faces is None:
        return None
    got = _attribute(doc, attrs, "NORMAL", count, what, where, ("VEC3",))
    nrm = None if got is None else got[0].astype(np.float64)
    if skin_joints is not None:
        joints, weights = _influences(doc, attrs, count, skin_joints, what, where)
        xform = bake
    else:
        joints = np.full((count, 1), rigid, dtype=np.uint16)
        weights = np.ones((count, 1), dtype=np.float32)
        xform = vertex_xform
    pos = pos @ xform[:3, :3].T + xform[:3, 3]
    if nrm is not None:
        nrm = nrm @ np.linalg.inv(xform[:3, :3])  # the inverse transpose, for row vectors
    if nrm is None:
        normals = vertex_normals(pos, faces)
    else:
        ln = np.linalg.norm(nrm, axis=1, keepdims=True)
        normals = np.where(ln > 1e-20, nrm / np.where(ln > 1e-20, ln, 1), [0, 1, 0])
    material = _material(doc, doc.ref(prim, "material", where, "materials"), cache)
    uvs = None
    uv_set = f"TEXCOORD_{material.tex_coord}"
    got = _attribute(doc, attrs, uv_set, count, what, where, ("VEC2",))
    if got is not None:
        uv = got[0].astype(np.float64)
        if material.uv_matrix is not None:  # KHR_texture_transform, exact when baked: affine
            m = material.uv_matrix
            uv = uv @ m[:2, :2].T + m[:2, 2]
        uvs = _float32(doc, uv, f"{what} {uv_set} after KHR_texture_transform")
    colors = _vertex_colors(doc, attrs, count, what, where)
    return SkinnedMesh(
        name=f"mesh{mi}",
        positions=_float32(doc, pos, f"{what} POSITION in model space"),
        normals=normals.astype(np.float32),
        faces=faces,
        joints=joints,
        weights=weights,
        uvs=uvs,
        base_color=material.color,
        base_color_texture=material.texture,
        colors=colors,
    )


def _float32(doc: GltfDocument, values: np.ndarray, what: str) -> np.ndarray:
    """`values` as float32, FormatError if a huge transform took them beyond float32's range
    (finite float32 data times finite matrices can still overflow)."""
    if values.size and not np.abs(values).max() < 3.0e38:
        raise doc.fail(f"{what}: values reach {np.abs(values).max():g}, beyond float32")
    return values.astype(np.float32)


def _bake_parent(path: str, values: np.ndarray, parent: np.ndarray, cubic: bool) -> np.ndarray:
    """Channel values (N, k) or (N, 3, k) of a root joint re-expressed with its baked parent
    transform `parent` (4, 4) applied: M = parent @ T R S. Exact for a parent with uniform
    scale; interpolation commutes with these linear maps (tangents take the linear part)."""
    t, q, s = matrix_to_trs(parent)
    if path == "rotation":
        return quat_mul(np.broadcast_to(q, values.shape), values)
    if path == "scale":
        return values * np.abs(s).mean()
    out = values @ parent[:3, :3].T
    if cubic:
        out[:, 1] += parent[:3, 3]  # only the values move; tangents are directions
    else:
        out += parent[:3, 3]
    return out


def _key_times(doc: GltfDocument, inp: int, what: str, cache: dict):
    """(times (N,) float64 without repeats, which keys to keep (N0,) bool or None for all, N0)
    of sampler input accessor `inp`, checked once per accessor (exporters share key times
    among the channels of a clip). Repeated key times keep the first key of each run."""
    key = ("times", inp)
    if key not in cache:
        times = read_accessor(doc, inp, what + " input").astype(np.float64).reshape(-1)
        step = np.diff(times)
        if len(step) and step.min() < 0:
            raise doc.fail(f"{what}: key times are not increasing")
        if len(step) and not step.min() > 0:
            keep = np.concatenate([[True], step > 0])
            cache[key] = (times[keep], keep, len(times))
        else:
            cache[key] = (times, None, len(times))
    return cache[key]


def _sampler_keys(
    doc: GltfDocument, inp: int, out: int, path: str, interp: str, what: str, cache: dict
) -> tuple[np.ndarray, np.ndarray] | None:
    """(times (N,), values (N, k) or (N, 3, k)) float64 of a sampler, checked, with repeated
    key times dropped; None for a sampler without keys."""
    times, keep, n = _key_times(doc, inp, what, cache)
    values = read_accessor(doc, out, what + " output").astype(np.float64)
    k = 4 if path == "rotation" else 3
    values = values.reshape(len(values), -1)
    if values.shape[1] != k:
        raise doc.fail(f"{what}: {path} output must have {k} components")
    if interp == "CUBICSPLINE":
        if len(values) != 3 * n:
            raise doc.fail(f"{what}: CUBICSPLINE output needs 3 x {n} elements")
        values = values.reshape(n, 3, k)
    elif len(values) != n:
        raise doc.fail(f"{what}: {len(values)} output values for {n} key times")
    if n == 0:
        return None
    return times, values if keep is None else values[keep]


def _animation(
    doc: GltfDocument,
    ai: int,
    anim: dict,
    node_to_joint: np.ndarray,
    skeleton: Skeleton,
    baked: dict[int, np.ndarray] | None = None,
) -> Animation:
    channels: list[Channel] = []
    seen: set[tuple[int, str]] = set()
    cache: dict = {}
    where = f"animations[{ai}]"
    samplers = doc.objects(anim, "samplers", where)
    for ci, ch in enumerate(doc.objects(anim, "channels", where)):
        what = f"animation {ai} channel {ci}"
        cw = f"{where}.channels[{ci}]"
        target = doc.obj(ch, "target", cw)
        if target is None:
            continue
        node = doc.ref(target, "node", f"{cw}.target", "nodes")
        path = doc.string(target, "path", f"{cw}.target")
        if node is None or path not in ("translation", "rotation", "scale"):
            continue  # morph weights and pointer targets are not skeleton motion
        joint = int(node_to_joint[node])
        if joint < 0 or (joint, path) in seen:
            continue
        sampler_index = doc.integer(ch, "sampler", cw)
        if sampler_index is None or not 0 <= sampler_index < len(samplers):
            raise doc.fail(f"{what}: sampler {_show(ch.get('sampler'))} does not exist")
        sampler = samplers[sampler_index]
        sw = f"{where}.samplers[{sampler_index}]"
        interp = doc.string(sampler, "interpolation", sw, "LINEAR")
        if interp not in ("STEP", "LINEAR", "CUBICSPLINE"):
            raise doc.fail(f"{what}: unknown interpolation {interp!r}")
        inp = doc.ref(sampler, "input", sw, "accessors")
        out = doc.ref(sampler, "output", sw, "accessors")
        if inp is None or out is None:
            raise doc.fail(f"{sw} needs input and output")
        key = (inp, out, path, interp)
        if key not in cache:  # exporters share samplers and key times among many channels
            cache[key] = _sampler_keys(doc, inp, out, path, interp, what, cache)
        keyed = cache[key]
        if keyed is None:
            continue
        times, values = keyed
        seen.add((joint, path))
        if baked and joint in baked:
            values = _bake_parent(path, values, baked[joint], interp == "CUBICSPLINE")
        channels.append(Channel(skeleton.names[joint], path, times, values, interp))
    name = doc.string(anim, "name", where) or f"animation{ai}"
    return Animation(name, tuple(channels))


# ----------------------------------------------------------------------------- saving


class _BinWriter:
    """Accumulates bufferViews and accessors of one GLB buffer (every view 4-byte aligned)."""

    def __init__(self, gltf) -> None:
        self.gltf = gltf
        self.blob = bytearray()

    def view(self, data: bytes, target: int | None = None) -> int:
        import pygltflib

        offset = len(self.blob)
        self.blob += data
        self.blob += b"\0" * ((4 - len(self.blob) % 4) % 4)
        self.gltf.bufferViews.append(
            pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=len(data), target=target)
        )
        return len(self.gltf.bufferViews) - 1

    def accessor(
        self,
        array: np.ndarray,
        kind: str,
        component: int,
        target: int | None = None,
        bounds: bool = False,
        normalized: bool = False,
    ) -> int:
        import pygltflib

        arr = np.ascontiguousarray(array, dtype=_COMPONENT[component])
        count = len(arr)
        flat = arr.reshape(count, -1)
        view = self.view(arr.tobytes(), target)
        acc = pygltflib.Accessor(
            bufferView=view,
            byteOffset=0,
            componentType=component,
            count=count,
            type=kind,
            normalized=True if normalized else None,
        )
        if bounds:
            acc.min = [float(v) if component == 5126 else int(v) for v in flat.min(axis=0)]
            acc.max = [float(v) if component == 5126 else int(v) for v in flat.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def _unit_f32(v: np.ndarray, fallback) -> np.ndarray:
    """Unit vectors as float32 whose float32 length is 1 to the validator's tolerance."""
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), fallback)
    return out.astype(np.float32)


def _export_influences(joints: np.ndarray, weights: np.ndarray, sets: int):
    """Merge duplicate joints, sort by weight, pad/truncate to 4 * sets slots, renormalise so
    the float32 sum is 1 and zero-weight slots have joint 0 (glTF validator rules)."""
    v, k = joints.shape
    slots = 4 * sets
    j = joints.astype(np.int64)
    w = np.where(np.isfinite(weights) & (weights > 0), weights.astype(np.float64), 0.0)
    # merge duplicates: add a later slot's weight into the first slot with the same joint
    for a in range(k):
        for b in range(a + 1, k):
            same = (j[:, a] == j[:, b]) & (w[:, b] > 0)
            w[same, a] += w[same, b]
            w[same, b] = 0.0
    order = np.argsort(-w, axis=1, kind="stable")
    j = np.take_along_axis(j, order, axis=1)
    w = np.take_along_axis(w, order, axis=1)
    if k < slots:
        j = np.concatenate([j, np.zeros((v, slots - k), np.int64)], axis=1)
        w = np.concatenate([w, np.zeros((v, slots - k))], axis=1)
    j, w = j[:, :slots], w[:, :slots]
    total = w.sum(axis=1, keepdims=True)
    w = np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)
    w[total[:, 0] <= 0, 0] = 1.0
    w32 = w.astype(np.float32)
    # put the float32 rounding error on the largest weight
    w32[:, 0] += (np.float32(1.0) - w32.sum(axis=1, dtype=np.float32)).astype(np.float32)
    j = np.where(w32 > 0, j, 0)
    return j.astype(np.uint16), w32


def save_gltf(
    path: str | Path,
    character: Character,
    animations: list[Animation] | None = None,
    embed_texture: bool = True,
) -> Path:
    """Write `character` (skeleton, skinned meshes, materials) and its animation clips
    (`animations`, or the character's own) as a binary glTF (.glb). Returns the path."""
    import pygltflib

    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise FormatError(f"{path}: save_gltf writes binary glTF; use a .glb file name")
    sk = character.skeleton
    anims = character.animations if animations is None else animations
    g = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator="tangible-rig"),
        scene=0,
        scenes=[],
        nodes=[],
        meshes=[],
        skins=[],
        accessors=[],
        bufferViews=[],
        buffers=[],
        materials=[],
        animations=[],
    )
    w = _BinWriter(g)
    j_count = sk.num_joints
    rot = _unit_f32(sk.rest_rotations, [0.0, 0.0, 0.0, 1.0])
    for j in range(j_count):
        node = pygltflib.Node(name=sk.names[j])
        children = sk.children(j)
        if children:
            node.children = children
        t = sk.rest_translations[j]
        if np.any(t != 0):
            node.translation = [float(x) for x in t]
        if np.any(rot[j] != np.float32([0, 0, 0, 1])):
            node.rotation = [float(x) for x in rot[j]]
        s = sk.rest_scales[j]
        if np.any(s != 1):
            node.scale = [float(x) for x in s]
        g.nodes.append(node)
    roots = [j for j in range(j_count) if sk.parents[j] < 0]
    ibm = np.swapaxes(sk.inverse_bind, -1, -2).astype(np.float32).copy()  # column-major
    ibm[:, :3, 3] = 0.0
    ibm[:, 3, 3] = 1.0
    ibm_acc = w.accessor(ibm.reshape(j_count, 16), "MAT4", 5126)
    skin = pygltflib.Skin(joints=list(range(j_count)), inverseBindMatrices=ibm_acc)
    if len(roots) == 1:
        skin.skeleton = roots[0]
    g.skins.append(skin)

    textures: list = []
    primitives = []
    for mi, mesh in enumerate(character.meshes):
        pos = np.asarray(mesh.positions, dtype=np.float32)
        attrs = pygltflib.Attributes()
        attrs.POSITION = w.accessor(pos, "VEC3", 5126, 34962, bounds=True)
        attrs.NORMAL = w.accessor(_unit_f32(mesh.normals, [0.0, 1.0, 0.0]), "VEC3", 5126, 34962)
        if mesh.uvs is not None:
            attrs.TEXCOORD_0 = w.accessor(np.asarray(mesh.uvs, np.float32), "VEC2", 5126, 34962)
        if mesh.colors is not None:
            colors = np.clip(np.asarray(mesh.colors, np.float32), 0.0, 1.0)
            attrs.COLOR_0 = w.accessor(colors, "VEC4", 5126, 34962)
        sets = 1 if mesh.joints.shape[1] <= 4 else 2
        jj, ww = _export_influences(mesh.joints, mesh.weights, sets)
        attrs.JOINTS_0 = w.accessor(jj[:, :4], "VEC4", 5123, 34962)
        attrs.WEIGHTS_0 = w.accessor(ww[:, :4], "VEC4", 5126, 34962)
        if sets == 2:
            attrs.JOINTS_1 = w.accessor(jj[:, 4:], "VEC4", 5123, 34962)
            attrs.WEIGHTS_1 = w.accessor(ww[:, 4:], "VEC4", 5126, 34962)
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1)
        itype = 5123 if len(pos) <= 65535 else 5125
        indices = w.accessor(faces, "SCALAR", itype, 34963)
        pbr = pygltflib.PbrMetallicRoughness(
            baseColorFactor=[float(x) for x in np.clip(mesh.base_color, 0.0, 1.0)],
            metallicFactor=0.0,
            roughnessFactor=0.8,
        )
        if embed_texture and mesh.base_color_texture is not None and mesh.uvs is not None:
            from PIL import Image

            png = io.BytesIO()
            Image.fromarray(np.asarray(mesh.base_color_texture, np.uint8)).save(png, "PNG")
            if not g.images:
                g.images, g.textures, g.samplers = [], [], [pygltflib.Sampler()]
            g.images.append(
                pygltflib.Image(bufferView=w.view(png.getvalue()), mimeType="image/png")
            )
            g.textures.append(pygltflib.Texture(source=len(g.images) - 1, sampler=0))
            pbr.baseColorTexture = pygltflib.TextureInfo(index=len(g.textures) - 1)
            textures.append(len(g.textures) - 1)
        g.materials.append(pygltflib.Material(name=mesh.name, pbrMetallicRoughness=pbr))
        primitives.append(
            pygltflib.Primitive(attributes=attrs, indices=indices, material=mi, mode=4)
        )
    if primitives:
        mesh_name = character.meshes[0].name if len(character.meshes) == 1 else character.name
        g.meshes.append(pygltflib.Mesh(name=mesh_name, primitives=primitives))
        g.nodes.append(pygltflib.Node(name=character.name, mesh=0, skin=0))
        roots = roots + [len(g.nodes) - 1]
    g.scenes.append(pygltflib.Scene(nodes=roots))

    index = {n: i for i, n in enumerate(sk.names)}
    for anim in anims:
        samplers, channels = [], []
        for ch in anim.channels:
            j = ch.joint if isinstance(ch.joint, (int, np.integer)) else index.get(ch.joint)
            if j is None or not 0 <= int(j) < j_count:
                continue
            times = ch.times.astype(np.float32)
            if len(times) > 1 and not np.all(np.diff(times) > 0):
                raise FormatError(
                    f"{path}: animation {anim.name!r} channel {ch.joint}/{ch.path}: key times "
                    "collapse in float32; resample the clip at a lower rate"
                )
            values = ch.values
            if ch.path == "rotation":
                values = _unit_f32(values, [0.0, 0.0, 0.0, 1.0])
            k = values.shape[-1]
            out = np.asarray(values, np.float32).reshape(-1, k)
            inp = w.accessor(times, "SCALAR", 5126, bounds=True)
            outp = w.accessor(out, "VEC4" if k == 4 else "VEC3", 5126)
            samplers.append(
                pygltflib.AnimationSampler(input=inp, output=outp, interpolation=ch.interpolation)
            )
            channels.append(
                pygltflib.AnimationChannel(
                    sampler=len(samplers) - 1,
                    target=pygltflib.AnimationChannelTarget(node=int(j), path=ch.path),
                )
            )
        if channels:
            g.animations.append(
                pygltflib.Animation(name=anim.name, samplers=samplers, channels=channels)
            )
    for key in ("animations", "materials", "meshes"):
        if not getattr(g, key):
            setattr(g, key, [])
    blob = bytes(w.blob)
    g.buffers.append(pygltflib.Buffer(byteLength=len(blob)))
    json_bytes = _clean_json(g).encode("utf-8")
    json_bytes += b" " * ((4 - len(json_bytes) % 4) % 4)
    total = 12 + 8 + len(json_bytes) + (8 + len(blob) if blob else 0)
    out = io.BytesIO()
    out.write(struct.pack("<4sII", GLB_MAGIC, 2, total))
    out.write(struct.pack("<II", len(json_bytes), CHUNK_JSON))
    out.write(json_bytes)
    if blob:
        out.write(struct.pack("<II", len(blob), CHUNK_BIN))
        out.write(blob)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(out.getvalue())
    return path


def _clean_json(g) -> str:
    """The glTF JSON without nulls, empty arrays/objects (the schema rejects empty arrays)."""

    def clean(x):
        if isinstance(x, dict):
            out = {}
            for k, v in x.items():
                v = clean(v)
                if v is None or v == [] or v == {}:
                    continue
                out[k] = v
            return out
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x

    data = clean(json.loads(g.to_json()))
    return json.dumps(data, separators=(",", ":"))
