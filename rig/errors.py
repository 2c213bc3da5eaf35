"""Errors of the character side that are shown to the user as they are (no traceback)."""


class RigError(Exception):
    """Base class: the message names the file or thing and says what is wrong or what to do."""


class FormatError(RigError):
    """A character, motion or session file is malformed or unsupported."""


class ConfigError(RigError):
    """A mapping, calibration or skeleton description file is wrong."""


class DisplayError(RigError):
    """No display is available for a window."""


class GeometryError(RigError):
    """A mesh cannot be processed as asked (e.g. an open surface cannot be tetrahedralised)."""
