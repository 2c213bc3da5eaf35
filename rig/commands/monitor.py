"""`rig monitor`: live view of an armature's modules, angles and link health."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from typing import Any

HELP = "show an armature's modules, joint angles and link statistics live"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "port",
        nargs="?",
        help="serial port (/dev/ttyACM0, COM3), hid:SERIAL or serial:SERIAL; see `rig devices`",
    )
    parser.add_argument(
        "--mock", action="store_true", help="start a simulated armature and monitor it"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object per second")
    parser.add_argument(
        "--duration", type=float, default=None, metavar="S", help="stop after S seconds"
    )
    parser.add_argument(
        "--rate", type=int, default=1000, metavar="HZ", help="stream rate (default 1000 Hz)"
    )


def _kind_name(kind: int) -> str:
    from device.messages import ModuleKind

    try:
        return ModuleKind(kind).name.lower()
    except ValueError:
        return str(kind)


def _modules_json(driver: Any) -> list[dict[str, Any]]:
    topology = driver.topology
    sample = driver.latest()
    if topology is None:
        return []
    fresh = sample is not None and sample.topology_generation == topology.generation
    out = []
    for m in topology.modules:
        sl = slice(m.channel_offset, m.channel_offset + len(m.axes))
        out.append(
            {
                "id": m.module_id,
                "index": m.index,
                "kind": _kind_name(m.kind),
                "parent_id": m.parent_id,
                "parent_port": m.parent_port,
                "angles_rad": [round(float(a), 6) for a in sample.angles[sl]] if fresh else [],
                "faults": [bool(f) for f in sample.faults[sl]] if fresh else [],
            }
        )
    return out


def _event_text(event: Any) -> str:
    import logging

    from device.events import Connected, DeviceLog, Disconnected, Reconnected, TopologyChanged

    if isinstance(event, Connected):
        return f"connected to {event.info.path} ({event.topology.channel_count} channels)"
    if isinstance(event, TopologyChanged):
        return (
            f"topology {event.new.generation}: {len(event.new.modules)} modules, added "
            f"{[f'0x{i:X}' for i in event.added]}, removed {[f'0x{i:X}' for i in event.removed]}"
        )
    if isinstance(event, Disconnected):
        return f"disconnected: {event.reason}"
    if isinstance(event, Reconnected):
        return f"reconnected after {event.gap_s:.2f} s, {event.lost_samples} samples lost"
    if isinstance(event, DeviceLog):
        return f"device {logging.getLevelName(event.level).lower()}: {event.text}"
    return type(event).__name__


def _drain_events(driver: Any) -> list[str]:
    import queue

    out = []
    while True:
        try:
            out.append(_event_text(driver.events.get_nowait()))
        except queue.Empty:
            return out


def _table(driver: Any, source: str) -> Any:
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    stats = driver.stats()
    hello = driver.hello
    lat = (
        f"{stats.latency_p50_ms:.2f} / {stats.latency_p99_ms:.2f} ms"
        if stats.latency_p50_ms is not None
        else "-"
    )
    head = Text.assemble(
        (f"{source}", "bold"),
        f"  {hello.device_name} {hello.serial_number}  fw "
        f"{hello.firmware_major}.{hello.firmware_minor}.{hello.firmware_patch}  "
        if hello
        else "  ",
        ("connected" if stats.connected else "DISCONNECTED", "green" if stats.connected else "red"),
        f"\nrate {stats.rate_hz:.0f} Hz   frames {stats.frames}   dropped {stats.dropped}   "
        f"crc errors {stats.crc_errors}   malformed {stats.malformed}   stale {stats.stale}   "
        f"reconnects {stats.reconnects}   resyncs {stats.resyncs}   latency p50/p99 {lat}"
        + (f" ({stats.latency_rejected} impossible left out)" if stats.latency_rejected else "")
        + (f"\ndevice log lines suppressed {stats.log_suppressed}" if stats.log_suppressed else ""),
    )
    table = Table(expand=False)
    for col in ("#", "id", "kind", "parent / port", "angles (deg)", "faults"):
        table.add_column(col)
    for m in _modules_json(driver):
        parent = "-" if m["parent_id"] == 0 else f"0x{m['parent_id']:X} / {m['parent_port']}"
        angles = "  ".join(f"{math.degrees(a):7.2f}" for a in m["angles_rad"])
        faults = "".join("F" if f else "." for f in m["faults"])
        table.add_row(
            str(m["index"]),
            f"0x{m['id']:X}",
            m["kind"],
            parent,
            angles,
            Text(faults, style="red" if "F" in faults else ""),
        )
    return Group(head, table)


def _check_driver(driver: Any) -> None:
    """Raise the error that made the driver's reader give up (a device refused mid-stream, a
    port that vanished for good): monitoring a dead link would only print zeros."""
    if driver.error is not None:
        raise driver.error


def run(args: argparse.Namespace) -> int:
    from device.driver import Driver

    if not args.mock and not args.port:
        print("rig monitor: give a PORT (see `rig devices`) or --mock", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        if args.mock:
            from rig.commands.devices import start_mock

            sim = stack.enter_context(start_mock())
            source = sim.port
            assert source is not None  # a started CDC simulation has its pty
        else:
            source = args.port
        driver = Driver(source, rate_hz=args.rate)
        driver.start()
        stack.callback(driver.stop)
        start = time.monotonic()
        end = None if args.duration is None else start + args.duration
        if args.json:
            next_print = start + 1.0
            last_print = start
            while end is None or time.monotonic() < end:
                _check_driver(driver)
                now = time.monotonic()
                if now >= next_print:
                    _print_json(driver, source, now - start)
                    last_print = now
                    next_print += 1.0
                time.sleep(max(0.0, min(next_print, end or next_print) - time.monotonic()))
            if time.monotonic() - last_print > 0.05:
                # The run ended between two once-a-second lines: the last one covers it all.
                _print_json(driver, source, time.monotonic() - start)
        else:
            from rich.live import Live

            with Live(_table(driver, source), refresh_per_second=8, transient=False) as live:
                while end is None or time.monotonic() < end:
                    _check_driver(driver)
                    for text in _drain_events(driver):
                        live.console.print(text)
                    live.update(_table(driver, source))
                    time.sleep(0.125)
    return 0


def _print_json(driver: Any, source: str, t: float) -> None:
    stats = driver.stats().to_json()
    line = {
        "time_s": round(t, 3),
        "port": source,
        "serial_number": driver.hello.serial_number if driver.hello else None,
        **stats,
        "modules": _modules_json(driver),
        "events": _drain_events(driver),
    }
    sys.stdout.write(json.dumps(line) + "\n")
    sys.stdout.flush()
