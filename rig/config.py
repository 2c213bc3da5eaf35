"""Where Tangible Rig keeps the user's files (calibration, mapping overrides, settings).

The directory is the platform's user config dir (`platformdirs.user_config_dir("tangible-rig")`,
e.g. ~/.config/tangible-rig on Linux), or `$RIG_CONFIG_DIR` when that is set (tests and
portable setups point it at a scratch folder). Nothing is created until something is saved.
"""

from __future__ import annotations

import os
from pathlib import Path

from rig.errors import ConfigError

APP_NAME = "tangible-rig"
ENV_VAR = "RIG_CONFIG_DIR"
CALIBRATION_FILE = "calibration.toml"


def config_dir() -> Path:
    """The user config directory (not created here)."""
    override = os.environ.get(ENV_VAR)
    if override:
        return Path(override).expanduser()
    import platformdirs

    return Path(platformdirs.user_config_dir(APP_NAME, appauthor=False))


def config_path(name: str) -> Path:
    """`config_dir() / name`."""
    return config_dir() / name


def ensure_config_dir() -> Path:
    """The config directory, created if missing (ConfigError saying which path failed)."""
    path = config_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            f"cannot create the config directory {path}: {exc.strerror or exc}; "
            f"set {ENV_VAR} to a writable folder"
        ) from None
    return path
