"""The glTF container: GLB chunks, buffers and the files URIs name, read within bounds.

Files are trusted only as far as their own folder: a buffer or image URI is a data: URI or a
relative path that resolves (symlinks included) inside the model's folder; a document without
a folder (`parse_document(..., folder=None)`, as `load_gltf_bytes` makes for characters
embedded in a take) allows data: URIs only. Every allocation a length field drives is bounded
by bytes that exist (GLB chunks by the file, buffers by `byteLength` and their files; the
accessors and images check theirs in `rig.formats.gltf.accessors` and `.materials`).
"""

from __future__ import annotations

import base64
import binascii
import errno
import os
import stat
import struct
import urllib.parse
from pathlib import Path

from rig.errors import FormatError
from rig.fileio import parse_json
from rig.formats.gltf.document import GltfDocument, format_error, shown

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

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


def _parse_glb(path: object, data: bytes | memoryview) -> tuple[memoryview, memoryview | None]:
    """JSON chunk and BIN chunk (or None) of a GLB container, as views of `data`."""
    data = memoryview(data)
    if len(data) < 12:
        raise format_error(path, f"truncated GLB: {len(data)} bytes, a GLB header needs 12")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        raise format_error(path, f"not a GLB file (magic {bytes(magic)!r}, expected b'glTF')")
    if version != 2:
        raise format_error(path, f"GLB version {version} is not supported (only glTF 2.0)")
    if length > len(data):
        raise format_error(
            path, f"truncated GLB: header says {length} bytes, the file has {len(data)}"
        )
    if length < 20:
        raise format_error(path, f"bad GLB length {length} in the header")
    json_chunk: memoryview | None = None
    bin_chunk: memoryview | None = None
    offset = 12
    while offset < length:
        if offset + 8 > length:
            raise format_error(path, f"truncated GLB: chunk header at byte {offset} cut off")
        chunk_len, chunk_type = struct.unpack_from("<II", data, offset)
        start = offset + 8
        if start + chunk_len > length:
            raise format_error(
                path,
                f"truncated GLB: chunk at byte {offset} needs {chunk_len} bytes, "
                f"{length - start} remain",
            )
        chunk = data[start : start + chunk_len]  # a view: no copy, bounded by the file
        if json_chunk is None:
            if chunk_type != CHUNK_JSON:
                raise format_error(path, "bad GLB: the first chunk is not JSON")
            json_chunk = chunk
        elif chunk_type == CHUNK_BIN and bin_chunk is None:
            bin_chunk = chunk
        offset = start + ((chunk_len + 3) & ~3)
    if json_chunk is None:
        raise format_error(path, "bad GLB: no JSON chunk")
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
        raise format_error(label, f"{what} {target} is missing") from None
    except OSError as exc:
        raise format_error(
            label, f"{what} {target} cannot be read: {exc.strerror or exc}"
        ) from None
    with os.fdopen(fd, "rb") as f:
        info = os.fstat(f.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise format_error(label, f"{what} {target} is not a regular file")
        if exact is not None:
            if info.st_size < exact:
                raise format_error(
                    label,
                    f"{what} {target} has {info.st_size} bytes but byteLength says {exact} "
                    "(truncated?)",
                )
            size = exact
        else:
            if info.st_size > limit:
                raise format_error(
                    label, f"{what} {target} has {info.st_size} bytes, more than {limit}"
                )
            size = info.st_size
        data = f.read(size)  # at most `size` bytes, even if the file grew meanwhile
    if len(data) < size:
        raise format_error(label, f"{what} {target} is truncated ({len(data)} of {size} bytes)")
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
    quoted = shown(uri)
    if doc.folder is None:
        raise doc.fail(
            f"{what} refers to the file {quoted}; this glTF must be self-contained (its buffers "
            "and images in the GLB or in data: URIs)"
        )
    parts = urllib.parse.urlsplit(uri)
    if parts.scheme or parts.netloc:
        raise doc.fail(
            f"{what}: the URI {quoted} is not a relative file name (only files beside the "
            "model and data: URIs are read)"
        )
    rel = urllib.parse.unquote(parts.path)
    if not rel or "\0" in rel or rel.startswith(("/", "\\")) or os.path.isabs(rel):
        raise doc.fail(
            f"{what}: the URI {quoted} is an absolute path; only files inside the model's "
            f"folder {doc.folder} are read"
        )
    try:
        base = doc.folder.resolve()
        target = (base / rel).resolve()  # follows symlinks: a link may not lead out either
    except (OSError, RuntimeError) as exc:  # a symlink loop, an unreadable folder
        raise doc.fail(f"{what}: the URI {quoted} cannot be resolved ({exc})") from None
    if target != base and base not in target.parents:
        raise doc.fail(
            f"{what}: the URI {quoted} leads outside the model's folder {base}; only files "
            "inside it are read"
        )
    return target


def load_uri(doc: GltfDocument, uri: str, what: str, exact: int | None, limit: int) -> bytes:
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
            raise doc.fail(f"{key} must be an array of strings, not {shown(value)}")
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
            raise format_error(label, f"bad GLB: the JSON chunk is not UTF-8 ({exc})") from None
        raise format_error(label, "not a glTF file (neither GLB nor UTF-8 JSON)") from None
    root = parse_json(text, f"{label}: bad glTF JSON", FormatError)
    if type(root) is not dict or "asset" not in root:
        raise format_error(label, "not a glTF file (no 'asset' object in the JSON)")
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
            blob = load_uri(doc, uri, f"buffer {i}", exact=length, limit=length)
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
        raise format_error(path, "is not a regular file (a device or pipe?)")
    data = _read_regular_file(path, path, "the model", MAX_MODEL_BYTES)
    folder = path.parent if allow_external_uris else None
    return parse_document(data, path, folder, glb=path.suffix.lower() == ".glb" or None)
