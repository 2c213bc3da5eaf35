"""Compiled per-frame kernels: whether numba is used, where its machine code is cached, and
the decorator the kernels are compiled with.

The hot paths of the live loop and of CPU skinning (rig.kernels' FK and palettes, the
mapping, the One Euro filter, rig.skinning) each keep a numpy version, the reference the
tests compare against and the fallback; beside it sits a loop written for numba, used when
`ENABLED`. numba is a dependency, so it is normally there; it is not used when

- it cannot be imported (a platform without a numba wheel), or
- RIG_NO_NUMBA=1 is set in the environment (the tests check the fallback this way),

and then one warning says so, once, naming what to install.

Compiled ahead: every kernel is `cache=True`, so its machine code is written to disk the first
time and loaded (milliseconds) by later processes instead of compiled (seconds). numba caches
beside the source (rig/__pycache__) when the package folder is writable; when it is not (an
installed wheel), NUMBA_CACHE_DIR points at the user cache folder
(platformdirs.user_cache_dir("tangible-rig")/numba) unless the user set it. The objects that
call the kernels every frame (the live pipeline's mapping, filter and pin solver, the
skinners) warm them when they are built, so the first frame never compiles.

Threads: every kernel is `nogil=True` (it releases the GIL while it runs: the viewer's frame
thread and the driver's reader thread then run side by side) and stateless: it writes only
into the buffers its caller passes, so no scratch is shared between threads.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["ENABLED", "DISABLE_ENV", "cache_dir", "jit", "reason_disabled"]

_log = logging.getLogger("rig.compiled")

DISABLE_ENV = "RIG_NO_NUMBA"
"""Set to 1 to run the numpy versions of the kernels (the fallback) instead of numba's."""

_F = TypeVar("_F", bound=Callable[..., Any])

_PACKAGE = Path(__file__).resolve().parent


def cache_dir() -> Path | None:
    """Where numba writes the compiled kernels: None for numba's own choice (beside the
    source, when the package folder is writable), else the user cache folder."""
    pycache = _PACKAGE / "__pycache__"
    target = pycache if pycache.is_dir() else _PACKAGE
    if os.access(target, os.W_OK):
        return None
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("tangible-rig")) / "numba"


def _load_numba() -> tuple[Any, str | None]:
    """(the numba module, None) or (None, why the numpy versions run instead)."""
    if os.environ.get(DISABLE_ENV, "").strip() not in ("", "0"):
        return None, f"{DISABLE_ENV} is set"
    if "NUMBA_CACHE_DIR" not in os.environ:
        where = cache_dir()
        if where is not None:
            os.environ["NUMBA_CACHE_DIR"] = str(where)  # read when numba is imported
    try:
        import numba as numba_module
    except ImportError as exc:
        return None, f"numba cannot be imported ({exc})"
    numba: Any = numba_module  # no type information shipped
    user_dir = os.environ.get("NUMBA_CACHE_DIR")
    if user_dir and not numba.config.CACHE_DIR:  # numba was imported before this module
        numba.config.CACHE_DIR = user_dir
    return numba, None


_numba, _reason = _load_numba()
ENABLED: bool = _numba is not None
"""True when the compiled kernels run (numba imported and not disabled)."""

if not ENABLED:
    _log.warning(
        "rig: per-frame kernels run in numpy (slower): %s; `pip install 'numba>=0.60'` "
        "for the compiled ones",
        _reason,
    )


def reason_disabled() -> str | None:
    """Why the numpy versions run (None when the compiled kernels do)."""
    return _reason


def jit(fn: _F) -> _F:
    """Compile `fn` with numba (nopython, nogil, cached to disk, IEEE arithmetic: no
    fastmath, so a kernel and its numpy reference round alike) when ENABLED; else return it
    unchanged (plain Python: its callers then take the numpy version instead)."""
    if _numba is None:
        return fn
    compiled: _F = _numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(fn)
    return compiled
