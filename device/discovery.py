"""Finding armatures: USB CDC serial ports and HID devices by VID/PID, and running simulations.

`list_devices()` lists what is connected; `find_by_serial(serial)` finds one hub again after
a replug (its port name may change, its USB serial number does not); `open_transport(spec)`
turns what a user types (`/dev/ttyACM0`, `COM3`, `hid:SERIAL`, `serial:SERIAL`, `sim:SERIAL`)
into an unopened `Transport`.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from typing import Any

from device.errors import DeviceError, PortNotFoundError
from device.transport import HidTransport, SerialTransport, Transport

# The USB IDs of a Tangible Rig hub (Raspberry Pi vendor ID, our product ID). One place only:
# firmware/boards/rp2040 uses the same numbers in its USB descriptors.
USB_VENDOR_ID = 0x2E8A
USB_PRODUCT_ID = 0x10E0
HID_USAGE_PAGE = 0xFF00
HID_USAGE = 0x01


@dataclass(frozen=True)
class DeviceInfo:
    """kind: "serial" | "hid" | "sim"; path: what to open (a port path, or a hidapi path)."""

    kind: str
    path: str
    serial_number: str | None
    description: str

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def spec(self) -> str:
        """What `open_transport` accepts to open this device."""
        if self.kind == "hid":
            return f"hid:{self.serial_number}" if self.serial_number else f"hidpath:{self.path}"
        return self.path


def hid_module() -> tuple[Any | None, str | None]:
    """(the hidapi module, None) or (None, why it is unavailable)."""
    try:
        import hid
    except ImportError as exc:
        text = str(exc)
        if "Unable to load" in text or "libhidapi" in text:
            return None, (
                "the Python package `hid` (a different library) is installed instead of "
                "`hidapi`; run `pip uninstall hid && pip install hidapi`"
            )
        return None, "hidapi is not installed (`pip install hidapi`); HID devices are not listed"
    except OSError as exc:
        return None, f"hidapi failed to load ({exc})"
    if not hasattr(hid, "device") or not hasattr(hid, "enumerate"):
        return None, (
            "`import hid` found a package without hidapi's `hid.device` (PyPI's unrelated `hid` "
            "package); run `pip uninstall hid && pip install hidapi`"
        )
    return hid, None


def _serial_devices() -> list[DeviceInfo]:
    from serial.tools import list_ports  # pyserial: a dependency (imported when listing)

    out = []
    for port in list_ports.comports():
        if port.vid == USB_VENDOR_ID and port.pid == USB_PRODUCT_ID:
            out.append(
                DeviceInfo(
                    "serial",
                    port.device,
                    port.serial_number,
                    port.product or port.description or "Tangible Rig hub",
                )
            )
    return out


def _hid_devices() -> list[DeviceInfo]:
    hid, _ = hid_module()
    if hid is None:
        return []
    try:
        entries = hid.enumerate(USB_VENDOR_ID, USB_PRODUCT_ID)
    except Exception:  # noqa: BLE001  a broken hidapi backend must not break listing serial
        return []
    out = []
    for e in entries:
        page = e.get("usage_page", 0)
        if page not in (0, HID_USAGE_PAGE):  # 0: backends that do not report usages
            continue
        path = e.get("path", b"")
        out.append(
            DeviceInfo(
                "hid",
                path.decode(errors="replace") if isinstance(path, bytes) else str(path),
                e.get("serial_number") or None,
                e.get("product_string") or "Tangible Rig hub (HID)",
            )
        )
    return out


def _sim_devices() -> list[DeviceInfo]:
    try:
        from device.sim.registry import list_registered
    except ImportError:
        return []  # device.sim needs a Unix (pseudo-terminals, `tty`): none elsewhere
    out = []
    try:
        entries = list_registered()
    except Exception:  # noqa: BLE001  a stale registry file must not break listing hardware
        return []
    for e in entries:
        port = e.get("port")
        if not port or not os.path.exists(port):
            continue
        usb = e.get("usb", "cdc")
        out.append(
            DeviceInfo(
                "sim",
                port,
                e.get("serial"),
                f"simulated armature ({usb}, pid {e.get('pid', '?')})",
            )
        )
    return out


def list_devices(include_sims: bool = True) -> list[DeviceInfo]:
    """Every armature connected now: serial ports, HID devices, then running simulations."""
    devices = _serial_devices() + _hid_devices()
    if include_sims:
        devices += _sim_devices()
    return devices


def find_by_serial(serial_number: str, kind: str | None = None) -> DeviceInfo | None:
    """The connected armature with this USB serial number (preferring `kind` if given)."""
    matches = [d for d in list_devices() if d.serial_number == serial_number]
    if kind is not None:
        preferred = [d for d in matches if d.kind == kind]
        matches = preferred or matches
    # A hub that offers both CDC and HID: CDC serial carries higher rates.
    order = {"serial": 0, "sim": 1, "hid": 2}
    matches.sort(key=lambda d: order.get(d.kind, 9))
    return matches[0] if matches else None


def _hid_transport(path: bytes, serial_number: str | None) -> Transport:
    hid, reason = hid_module()
    if hid is None:
        raise DeviceError(f"cannot open a HID armature: {reason}")
    return HidTransport(hid.device(), path=path, serial_number=serial_number)


def transport_for(info: DeviceInfo) -> Transport:
    """An unopened transport for a listed device."""
    if info.kind == "hid":
        return _hid_transport(info.path.encode(), info.serial_number)
    return SerialTransport(info.path, serial_number=info.serial_number)


def open_transport(spec: str) -> Transport:
    """An unopened transport for what a user typed.

    `PATH` (/dev/ttyACM0, COM3, a pty): serial; `hid:SERIAL`: the HID hub with that serial
    number; `hidpath:PATH`: a hidapi path; `serial:SERIAL` / `sim:SERIAL`: any connected hub or
    simulation with that serial number. Raises PortNotFoundError if nothing matches.
    """
    if spec.startswith("hidpath:"):
        return _hid_transport(spec[len("hidpath:") :].encode(), None)
    for prefix, kind in (("hid:", "hid"), ("serial:", None), ("sim:", "sim")):
        if spec.startswith(prefix):
            serial_number = spec[len(prefix) :]
            info = find_by_serial(serial_number, kind)
            if info is None or (kind == "hid" and info.kind != "hid"):
                raise PortNotFoundError(
                    f"{spec}: no connected armature with serial number {serial_number!r}; run "
                    "`rig devices` to list connected armatures"
                )
            return transport_for(info)
    return SerialTransport(spec, serial_number=_serial_of_path(spec))


def _serial_of_path(path: str) -> str | None:
    """The serial number of a listed port path, if discovery knows it (None otherwise)."""
    try:
        real = os.path.realpath(path)
        for d in list_devices():
            if d.kind != "hid" and os.path.realpath(d.path) == real:
                return d.serial_number
    except Exception:  # noqa: BLE001  discovery is a convenience here, never a failure
        return None
    return None
