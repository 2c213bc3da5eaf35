"""Opening an armature the way every command does: a started `device.driver.Driver` on a
port, a running `rig sim`, or the simulated humanoid of this process (`"mock"`).

    driver, sim = open_device("mock")       # or "/dev/ttyACM0", "hid:SERIAL", "sim:SERIAL"
    try:
        live = LivePipeline(character, driver, module_names=sim_module_names(sim))
        ...
    finally:
        close_device(driver, sim)
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from device.driver import Driver
    from device.sim import SimulatedArmature

__all__ = ["close_device", "open_device", "sim_module_names"]


def sim_module_names(sim: SimulatedArmature | None) -> dict[int, str]:
    """module id -> assembly name of a simulated armature's modules as plugged now (empty
    for None: a real armature names no modules)."""
    if sim is None:
        return {}
    return {int(m.module_id): str(m.name) for m in sim.assembly.modules if m.name}


def open_device(
    spec: str, motion: str | None = "wave", rate_hz: int = 1000, **sim_kwargs: Any
) -> tuple[Driver, SimulatedArmature | None]:
    """Open an armature: returns (started Driver, the simulator or None).

    spec: "mock" (the simulated humanoid running the real firmware under MicroPython, with
    `motion`, behind a pty; `sim_kwargs` go to `SimulatedArmature`; the driver's reader runs
    in its own process, as for a port), a port path
    ("/dev/ttyACM0", "COM3"), "hid:SERIAL", "serial:SERIAL" or "sim:SERIAL" (an already
    running `rig sim`). Stop with `close_device(driver, sim)`."""
    from device.driver import Driver

    if spec == "mock":
        from device.errors import PortNotFoundError
        from device.reader import PortProvider
        from device.sim import SimulatedArmature

        kwargs = dict(sim_kwargs)
        if motion is not None:
            kwargs["motion"] = motion
        kwargs.setdefault("register", False)  # private to this process; `rig sim` lists itself
        kwargs.setdefault("assembly", "humanoid")  # or another assembly's name, file or dict
        sim = SimulatedArmature(**kwargs)
        sim.start()

        def port() -> str:
            # the pty path changes on every replug: ask the simulator each time (the driver's
            # reader process asks through the driver, which calls this in this process)
            path = sim.port
            if path is None:
                raise PortNotFoundError(f"simulated armature {sim.serial_number} is unplugged")
            return path

        try:
            source = PortProvider(port, serial_number=sim.serial_number)
            driver = Driver(source, rate_hz=rate_hz).start()
        except BaseException:
            close_device(None, sim)
            raise
        return driver, sim
    return Driver(spec, rate_hz=rate_hz).start(), None


def close_device(driver: Driver | None, sim: SimulatedArmature | None) -> None:
    """Stop a driver and a simulator from `open_device` (either may be None)."""
    if driver is not None:
        driver.stop()
    if sim is not None:
        sim.stop()
