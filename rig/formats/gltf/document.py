"""The parsed glTF document and its checked reads of JSON values.

`GltfDocument` holds the JSON exactly as `rig.fileio.parse_json` returned it (plain dicts and
lists: pygltflib's dataclass decoding costs ~0.1 ms per JSON object, 29 s for 100k nodes) and
the file's buffers. Every value is checked where it is read (its type, range and finiteness),
so a broken file raises one `FormatError` naming the file, the JSON path and the value.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

from rig.errors import FormatError


def format_error(path: object, msg: str) -> FormatError:
    """The FormatError of the file `path` (any label) saying `msg`."""
    return FormatError(f"{path}: {msg}")


def shown(value: Any) -> str:
    """A JSON value for an error message, shortened."""
    if isinstance(value, float) and not math.isfinite(value):
        text = repr(value)
    else:
        try:
            text = json.dumps(value)
        except (TypeError, ValueError):
            text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def json_kind(value: Any) -> str:
    """The JSON type name of a parsed value."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    return {dict: "an object", list: "an array", str: "a string", type(None): "null"}.get(
        type(value), type(value).__name__
    )


def _at(where: str, key: str) -> str:
    """The JSON path of `key` in the object at `where` ("" for the top level)."""
    return f"{where}.{key}" if where else key


def _is_number(x: Any) -> bool:
    return (type(x) is float or type(x) is int) and not isinstance(x, bool)


@dataclass
class GltfDocument:
    """A parsed glTF file: its JSON (plain dicts and lists from `parse_json`), its buffers and
    where it came from. `path` labels every error; `folder` is where relative URIs resolve
    (None: only data: URIs are allowed). Readers of values check them (`obj`, `ref`, ...).

    view_cache      bufferView index -> (buffer, byte offset, byteLength, byteStride or None),
                    checked once (`rig.formats.gltf.accessors.buffer_view`)
    accessor_cache  accessor index -> its read-only array (`accessors.read_accessor`)
    """

    path: object
    json: dict
    buffers: list[memoryview] = field(default_factory=list)
    folder: Path | None = None
    view_cache: dict = field(default_factory=dict, repr=False)
    accessor_cache: dict = field(default_factory=dict, repr=False)

    # -- checked reads of JSON values (`where` is the JSON path of `parent`) ----------------
    def fail(self, msg: str) -> FormatError:
        return format_error(self.path, msg)

    def table(self, name: str) -> list[dict]:
        """The top-level array `name` (checked to be an array of objects when read)."""
        return self.json.get(name) or []

    def obj(self, parent: dict, key: str, where: str) -> dict | None:
        value = parent.get(key)
        if value is None:
            return None
        if type(value) is not dict:
            raise self.fail(f"{_at(where, key)} must be an object, not {json_kind(value)}")
        return value

    def objects(self, parent: dict, key: str, where: str) -> list[dict]:
        value = parent.get(key)
        if value is None:
            return []
        if type(value) is not list:
            raise self.fail(f"{_at(where, key)} must be an array, not {json_kind(value)}")
        for i, item in enumerate(value):
            if type(item) is not dict:
                raise self.fail(f"{_at(where, key)}[{i}] must be an object, not {json_kind(item)}")
        return value

    @overload
    def integer(
        self,
        parent: dict,
        key: str,
        where: str,
        default: int,
        low: int = 0,
        high: int | None = None,
    ) -> int: ...

    @overload
    def integer(
        self,
        parent: dict,
        key: str,
        where: str,
        default: None = None,
        low: int = 0,
        high: int | None = None,
    ) -> int | None: ...

    def integer(
        self,
        parent: dict,
        key: str,
        where: str,
        default: int | None = None,
        low: int = 0,
        high: int | None = None,
    ) -> int | None:
        """The integer at `key` in [low, high] (3.0 counts as 3), `default` when absent."""
        value = parent.get(key)
        if value is None:
            return default
        if type(value) is not int:
            if type(value) is float and value.is_integer():
                value = int(value)  # 3.0 is the integer 3 in JSON
            else:
                raise self.fail(f"{_at(where, key)} must be an integer, not {shown(value)}")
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
            raise self.fail(f"{_at(where, key)} must be an array, not {json_kind(value)}")
        n = len(self.table(table))
        for i, v in enumerate(value):
            if type(v) is not int or not 0 <= v < n:
                raise self.fail(
                    f"{_at(where, key)}[{i}] = {shown(v)} is not an index of {table} (0 to {n - 1})"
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
            raise self.fail(f"{_at(where, key)} must be a number, not {shown(value)}")
        out = float(value)
        if not math.isfinite(out):
            raise self.fail(f"{_at(where, key)} = {shown(value)} is not a finite number")
        if (low is not None and out < low) or (high is not None and out > high):
            raise self.fail(f"{_at(where, key)} = {shown(value)} is out of range [{low}, {high}]")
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
                f"{_at(where, key)} must be an array of {n} numbers, not {shown(value)}"
            )
        for i, x in enumerate(value):
            if not _is_number(x):
                raise self.fail(f"{_at(where, key)}[{i}] must be a number, not {shown(x)}")
            if not math.isfinite(x):
                raise self.fail(f"{_at(where, key)}[{i}] = {shown(x)} is not a finite number")
            if (low is not None and x < low) or (high is not None and x > high):
                raise self.fail(
                    f"{_at(where, key)}[{i}] = {shown(x)} is out of range [{low}, {high}]"
                )
        return value

    @overload
    def string(self, parent: dict, key: str, where: str, default: str) -> str: ...

    @overload
    def string(self, parent: dict, key: str, where: str, default: None = None) -> str | None: ...

    def string(self, parent: dict, key: str, where: str, default: str | None = None) -> str | None:
        """The string at `key`, `default` when absent."""
        value = parent.get(key)
        if value is None:
            return default
        if type(value) is not str:
            raise self.fail(f"{_at(where, key)} must be a string, not {shown(value)}")
        return value

    def flag(self, parent: dict, key: str, where: str, default: bool = False) -> bool:
        value = parent.get(key)
        if value is None:
            return default
        if type(value) is not bool:
            raise self.fail(f"{_at(where, key)} must be true or false, not {shown(value)}")
        return value
