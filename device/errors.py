"""Errors of the armature link.

Every error a user can cause (a missing port, a busy port, a device speaking another protocol
version) is a `DeviceError` whose message names the thing and says what to do; the CLI prints
the message without a traceback and exits non-zero.
"""


class DeviceError(Exception):
    """Base class for armature-link errors that are shown to the user as they are."""


class PortNotFoundError(DeviceError):
    """The named port or device does not exist."""


class PortBusyError(DeviceError):
    """Another process holds the port."""


class PortPermissionError(DeviceError):
    """The user may not open the port (see the udev note in firmware/README.md)."""


class HandshakeError(DeviceError):
    """The device did not answer the handshake."""


class DeviceBusyError(HandshakeError):
    """The device kept answering BUSY (a topology scan that does not finish)."""


class ProtocolVersionError(DeviceError):
    """The device speaks an incompatible protocol version."""


class DisconnectedError(DeviceError):
    """The device went away (unplugged, reset) and could not be reached again."""


class ProtocolError(DeviceError):
    """A frame passed its CRC but its body is malformed (wrong length, bad enum, limits)."""


class TopologyError(DeviceError):
    """A topology announced by the device is inconsistent (parents, channel count)."""
