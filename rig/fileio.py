"""Reading the text files users bring (mapping, calibration, skeleton, glTF JSON) safely.

Every loader of a JSON or TOML document on the character side parses through `parse_json` or
`parse_toml`, so a malformed, deeply nested or non-UTF-8 file gives one error that names the
file instead of a traceback (Python's parsers raise RecursionError on deep nesting, which is caught here), and
checks numbers with `finite_float`, so NaN and infinity never reach the math.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

from rig.errors import ConfigError, RigError


def read_text(path: str | Path, what: str, error: type[RigError] = ConfigError) -> str:
    """The UTF-8 text of `path`; `error` naming `what` and the file if it cannot be read."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise error(f"{what} {path} is a folder, not a file") from None
    except UnicodeDecodeError as exc:
        raise error(f"{what} {path} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise error(f"{what} {path} cannot be read: {exc.strerror or exc}") from None


def parse_json(text: str, source: str, error: type[RigError] = ConfigError) -> Any:
    """Parse JSON `text`; `source` names it in the error. NaN/Infinity literals are refused."""

    def refuse_constant(name: str) -> Any:
        raise ValueError(f"{name} is not a number JSON allows")

    try:
        return json.loads(text, parse_constant=refuse_constant)
    except json.JSONDecodeError as exc:
        raise error(f"{source}: not valid JSON: {exc}") from None
    except ValueError as exc:
        raise error(f"{source}: not valid JSON: {exc}") from None
    except RecursionError:
        raise error(f"{source}: nested too deeply to read") from None


def parse_toml(text: str, source: str, error: type[RigError] = ConfigError) -> dict[str, Any]:
    """Parse TOML `text`; `source` names it in the error."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{source}: nested too deeply to read") from None


def finite_float(
    value: Any,
    where: str,
    error: type[RigError] = ConfigError,
    low: float | None = None,
    high: float | None = None,
) -> float:
    """`value` as a finite float within [low, high]; `error` naming `where` and the value."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise error(f"{where} must be a number, not {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise error(f"{where} must be a finite number, not {value!r}")
    if (low is not None and out < low) or (high is not None and out > high):
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        raise error(f"{where} = {value!r} is out of range [{lo}, {hi}]")
    return out
