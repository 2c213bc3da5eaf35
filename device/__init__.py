"""The armature link: wire protocol codec, transports, driver, discovery and the simulated armature.

This package knows nothing about characters; `rig` builds on it, never the other way round.
"""

__all__ = ["__version__"]
__version__ = "0.1.0"
