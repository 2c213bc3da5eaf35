# The hardware abstraction layer: everything the firmware core needs from a board.
#
# The core (protocol.py, bus.py, module.py, hub.py) never touches hardware; a board provides
# objects with the methods below. Two boards exist: boards/rp2040/hal.py (real hardware) and
# sim/hal.py (MicroPython unix port: simulated modules, a pty as the USB link).
#
# These classes only document the interface (the core uses duck typing); a board's classes
# need not inherit from them. Times are microseconds, counts are raw encoder counts.


class Link:
    """One bus link, seen from the parent: a hub port or a module down-port."""

    def transact(self, request):
        """Send one bus request (bytes, bus.py) to the child and return its answer (bytes), or
        None if the child did not answer in time (timeout, CRC error, nothing plugged in).
        Blocking; a board bounds the time (the RP2040 UART link waits at most a few ms)."""
        raise NotImplementedError


class ModuleHal:
    """What a module's firmware (module.ModuleFirmware) uses."""

    def flash_load(self):
        """This module's flash record (dict, see module.check_config): its ID, kind, axis
        calibration and port geometry, written at provisioning and by ZERO."""
        raise NotImplementedError

    def flash_store(self, record):
        """Persist the record (dict) so it survives power cycles."""
        raise NotImplementedError

    def read_sensor(self, axis_index):
        """Raw counts (0 .. 2^bits - 1) of the sensor of axis `axis_index`, or -1 if the sensor
        reports a fault (magnet missing/weak/strong, CRC error, no answer)."""
        raise NotImplementedError

    def port_connected(self, port):
        """True if a connector is plugged into down-port `port` (detect pin)."""
        raise NotImplementedError

    def down_link(self, port):
        """The Link to the child on down-port `port`."""
        raise NotImplementedError


class HubHal:
    """What the hub firmware (hub.Hub) uses, in addition to the module-side port methods."""

    usb_kind = 0  # protocol.TRANSPORT_CDC or protocol.TRANSPORT_HID
    port_count = 0  # number of hub ports (bus links)

    def ticks_us(self):
        """Free-running microsecond counter (wraps; the hub extends it to 64 bits with
        ticks_diff, so it must be called at least once per half wrap period)."""
        raise NotImplementedError

    def ticks_diff(self, a, b):
        """Signed a - b of two ticks_us values (time.ticks_diff)."""
        raise NotImplementedError

    def wait_us(self, us):
        """Sleep up to `us` µs; may return early when USB input arrives."""
        raise NotImplementedError

    def hub_config(self):
        """The hub's own flash record (module.check_config format, kind 0, its port geometry)."""
        raise NotImplementedError

    def serial_number(self):
        """USB iSerialNumber string (≤ 32 bytes), stable across boots."""
        raise NotImplementedError

    def device_name(self):
        """Product name (≤ 32 bytes) for HELLO."""
        raise NotImplementedError

    # USB CDC serial (usb_kind == 0)
    def usb_write(self, data):
        """Queue `data` (bytes-like) for the host; never blocks for long. Bytes the host does
        not take may be dropped (like a CDC port nobody reads)."""
        raise NotImplementedError

    def usb_read_into(self, buf):
        """Copy available host bytes into buf; return their number (0 if none). Non-blocking."""
        raise NotImplementedError

    # USB HID (usb_kind == 1)
    def hid_send(self, report):
        """Offer one 64-byte input report (bytes-like, copied); False if the interrupt
        endpoint is still busy with the previous one (at most one report per ms)."""
        raise NotImplementedError

    def hid_receive(self):
        """One 64-byte output report from the host, or None."""
        raise NotImplementedError

    def port_connected(self, port):
        raise NotImplementedError

    def down_link(self, port):
        raise NotImplementedError

    def service(self):
        """Called once per main-loop pass: board housekeeping (watchdog, sim control)."""
        raise NotImplementedError

    def button_down(self):
        """True while the hub's capture button reads closed (raw, bouncing: the hub
        debounces it, PROTOCOL.md 6.1). Read once per main-loop pass."""
        raise NotImplementedError
