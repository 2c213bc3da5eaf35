"""glTF accessors: typed, strided, normalized and sparse reads out of the buffer views.

A read is checked before anything is copied: the view inside its buffer, the accessor's
elements inside its view (byteStride, matrix column alignment), float data finite. The
result of each accessor and view is cached in the document, so accessors shared among many
primitives or animation channels are read once.
"""

from __future__ import annotations

import numpy as np

from rig.formats.gltf.document import GltfDocument, shown

COMPONENT_DTYPES: dict[int, np.dtype] = {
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

MAX_ZERO_ACCESSOR_BYTES = 1 << 28  # an accessor without a bufferView is allocated as zeros


def describe_accessor(acc: dict, index: int) -> str:
    """What accessor `index` (its JSON `acc`) is, for a message refusing it in some role."""
    parts = [f"{k} {shown(acc.get(k))}" for k in ("type", "componentType") if k in acc]
    if acc.get("normalized") is not None:
        parts.append(f"normalized {shown(acc.get('normalized'))}")
    return f"accessors[{index}] has " + (", ".join(parts) or "no type")


def buffer_view(
    doc: GltfDocument, index: int, what: str
) -> tuple[memoryview, int, int, int | None]:
    """(buffer, offset of bufferView `index` in it, its byteLength, byteStride or None), the
    view's fields checked and its bytes inside the buffer."""
    views = doc.table("bufferViews")
    if type(index) is not int or not 0 <= index < len(views):
        raise doc.fail(f"{what}: bufferView {shown(index)} does not exist")
    cached = doc.view_cache.get(index)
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
    doc.view_cache[index] = out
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
    buf, view_start, view_len, stride = buffer_view(doc, view_index, what)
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
        raise doc.fail(f"{what}: accessor {shown(index)} does not exist")
    acc = accessors[index]
    name = acc.get("name")
    label = f"accessor {index}" + (f" {shown(name)}" if type(name) is str and name else "")
    return acc, f"{what} ({label})"


def read_accessor(doc: GltfDocument, index: int, what: str = "accessor") -> np.ndarray:
    """Accessor `index` as an array (count, n) (SCALAR gives (count,)); normalized integer
    accessors become float64 in [0, 1] / [-1, 1]; sparse substitution applied. Float data must
    be finite (FormatError naming the accessor otherwise). The result is cached per accessor
    and read-only: callers copy (astype, arithmetic) before changing it."""
    acc, what = accessor_info(doc, index, what)
    cached = doc.accessor_cache.get(index)
    if cached is not None:
        return cached
    where = f"accessors[{index}]"
    component = doc.integer(acc, "componentType", where)
    if component not in COMPONENT_DTYPES:
        raise doc.fail(f"{where}.componentType = {shown(acc.get('componentType'))} is unknown")
    kind = doc.string(acc, "type", where)
    if kind not in _TYPE:
        raise doc.fail(f"{where}.type = {shown(acc.get('type'))} is unknown")
    count = doc.integer(acc, "count", where)
    if count is None:
        raise doc.fail(f"{where}.count is missing")
    normalized = doc.flag(acc, "normalized", where)
    dtype = COMPONENT_DTYPES[component]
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
    doc.accessor_cache[index] = out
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
        raise doc.fail(f"{where}.indices.componentType = {shown(itype)} must be 5121, 5123 or 5125")
    iview = doc.ref(indices, "bufferView", f"{where}.indices", "bufferViews")
    vview = doc.ref(values, "bufferView", f"{where}.values", "bufferViews")
    if iview is None or vview is None:
        raise doc.fail(f"{where}: indices and values need a bufferView")
    idx = _read_strided(
        doc,
        iview,
        doc.integer(indices, "byteOffset", f"{where}.indices", 0),
        k,
        COMPONENT_DTYPES[itype],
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


def mat4_from_columns(cols: np.ndarray) -> np.ndarray:
    """Column-major (..., 16) -> (..., 4, 4) for column vectors."""
    return np.swapaxes(np.asarray(cols, dtype=np.float64).reshape(*cols.shape[:-1], 4, 4), -1, -2)
