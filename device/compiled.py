"""Compiled loops of the armature link: whether numba is used, and the decorator.

The device twin of `rig.compiled` (`device/` never imports `rig/`), with the same rule: each
compiled loop keeps a numpy version beside it, the reference its test compares against and
the fallback; the loop is used when `ENABLED`. numba is a dependency, so it is normally
there; it is not used when it cannot be imported, or when RIG_NO_NUMBA=1 is set (one switch
for both packages: the tests run the fallbacks this way). Then one warning says so, once.

Compiled ahead: `cache=True` writes the machine code beside the source (device/__pycache__)
when that folder is writable, else into NUMBA_CACHE_DIR, which `rig.compiled` points at the
user cache folder when it is imported first; a reader process loads it in milliseconds.
Every loop is `nogil=True` and writes only into the buffers its caller passes.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["DISABLE_ENV", "ENABLED", "jit", "reason_disabled"]

_log = logging.getLogger("device.compiled")

DISABLE_ENV = "RIG_NO_NUMBA"
"""Set to 1 to run the numpy versions (the fallback), as for `rig.compiled`."""

_F = TypeVar("_F", bound=Callable[..., Any])


def _load_numba() -> tuple[Any, str | None]:
    """(the numba module, None) or (None, why the numpy versions run instead)."""
    if os.environ.get(DISABLE_ENV, "").strip() not in ("", "0"):
        return None, f"{DISABLE_ENV} is set"
    try:
        import numba as numba_module
    except ImportError as exc:
        return None, f"numba cannot be imported ({exc})"
    return numba_module, None


_numba, _reason = _load_numba()
ENABLED: bool = _numba is not None
"""True when the compiled loops run (numba imported and not disabled)."""

if not ENABLED:
    _log.warning(
        "device: the armature reader's loops run in numpy (slower): %s; "
        "`pip install 'numba>=0.60'` for the compiled ones",
        _reason,
    )


def reason_disabled() -> str | None:
    """Why the numpy versions run (None when the compiled loops do)."""
    return _reason


def jit(fn: _F) -> _F:
    """Compile `fn` with numba (nopython, nogil, cached to disk, no fastmath: a loop and its
    numpy reference round alike) when ENABLED; else return it unchanged."""
    if _numba is None:
        return fn
    compiled: _F = _numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(fn)
    return compiled
