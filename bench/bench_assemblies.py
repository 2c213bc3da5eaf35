"""The assembly library under the firmware and the mapping: how the larger trees cost.

    python bench/bench_assemblies.py [--samples N] [--seconds S] [--builds N]

1. Firmware, inside the `micropython` binary (the hub's own code on the simulated bus): one
   full bus scan (µs), and the SAMPLE path per sample (bus READ of every module, sensor
   reads, encoding, CRC, COBS, pty write): mean and p99 µs, and the rate that cost allows.
2. The sample rate the simulated armature sustains at 1 kHz over its pty for S seconds, as the
   host driver receives it (the real firmware process, relay and driver).
3. Building the `Mapping` (automatic correspondence, axis remaps, compiled tables) of each
   assembly against the procedural character of its shape (rig/formats/creatures.py), and
   the correspondence alone: median ms over N builds.

Timings are noisy on a shared machine: the load average is printed at the start and the end.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import tty
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from firmware import ASSEMBLIES_DIR, FIRMWARE_DIR  # noqa: E402

ASSEMBLIES = ("humanoid", "quadruped", "snake", "arm", "tree")
SHAPES = {"quadruped", "snake", "arm", "tree"}  # the ones with a procedural character

SCRIPT = r"""
import sys, time
sys.path.insert(0, "{fw}/sim")
sys.path.insert(1, "{fw}/lib")
import assembly, hal, world as W
from armature.hub import Hub
from armature import protocol as P
root = assembly.load("{path}")
w = W.World(0)
w.set_motion("wave")
b = hal.Board(root, w, "{flash}", "{link}", P.TRANSPORT_CDC, "BENCH")
h = Hub(b.hub_hal)
h.boot()
scans = []
for i in range(5):
    t0 = time.ticks_us()
    g = h._scan_tree()
    try:
        while True:
            next(g)
    except StopIteration:
        pass
    scans.append(time.ticks_diff(time.ticks_us(), t0))
scans.sort()
n = {n}
ts = []
for i in range(n):
    t0 = time.ticks_us()
    h._produce(h.now_us(), 0)
    ts.append(time.ticks_diff(time.ticks_us(), t0))
ts.sort()
print(len(h.nodes), h.channel_count, scans[2], sum(ts) / n, ts[int(n * 0.99)])
"""


def firmware_costs(name: str, n: int) -> tuple[int, int, float, float, float]:
    """(modules, channels, median scan µs, mean µs per sample, p99 µs) under MicroPython."""
    from device.sim import find_micropython

    master, slave = os.openpty()
    tty.setraw(slave)
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            try:
                os.read(master, 65536)
            except OSError:
                return

    threading.Thread(target=drain, daemon=True).start()
    try:
        with tempfile.TemporaryDirectory() as flash:
            script = SCRIPT.format(
                fw=FIRMWARE_DIR,
                path=ASSEMBLIES_DIR / f"{name}.json",
                flash=flash,
                link=os.ttyname(slave),
                n=n,
            )
            out = subprocess.run(
                [find_micropython(), "-c", script], capture_output=True, text=True, timeout=300
            )
    finally:
        stop.set()
        os.close(slave)
        os.close(master)
    if out.returncode != 0:
        raise SystemExit(f"micropython failed on {name}: {out.stderr}")
    mods, chans, scan, mean, p99 = out.stdout.split()
    return int(mods), int(chans), float(scan), float(mean), float(p99)


def sustained_rate(name: str, seconds: float) -> tuple[float, int, int]:
    """(samples per second the host received at 1 kHz, samples, sequence gaps)."""
    from device.driver import Driver
    from device.sim import SimulatedArmature

    with SimulatedArmature(assembly=name, motion="wave", register=False) as sim:
        driver = Driver(sim.port, rate_hz=1000, reader="thread").start()
        try:
            time.sleep(0.5)
            first = driver.stats().samples
            t0 = time.monotonic()
            time.sleep(seconds)
            got = driver.stats().samples - first
            dt = time.monotonic() - t0
            gaps = driver.stats().dropped
        finally:
            driver.stop()
    return got / dt, got, gaps


def mapping_times(name: str, builds: int) -> tuple[float, float, int, int]:
    """(median ms of a Mapping build, median ms of the correspondence alone, joints, bones)."""
    from rig.correspondence import correspondence_groups, device_tree, skeleton_rest_world
    from rig.formats.creatures import creature_skeleton
    from rig.mapping import Mapping
    from tests.support.humanoid import build_skeleton, topology_from_assembly

    topo, names = topology_from_assembly(ASSEMBLIES_DIR / f"{name}.json")
    sk = creature_skeleton(name) if name in SHAPES else build_skeleton()
    Mapping(topo, sk, module_names=names)  # compiled kernels loaded once, as in the pipeline
    full, corr = [], []
    for _ in range(builds):
        t0 = time.perf_counter()
        m = Mapping(topo, sk, module_names=names)
        full.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        dev = device_tree(topo, None)
        pos, _ = skeleton_rest_world(sk)
        correspondence_groups(dev, sk, pos, names)
        corr.append(time.perf_counter() - t0)
    return (
        statistics.median(full) * 1e3,
        statistics.median(corr) * 1e3,
        len(m.joints),
        sk.num_joints,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000, help="SAMPLEs timed in the firmware")
    ap.add_argument("--seconds", type=float, default=3.0, help="seconds of streaming per assembly")
    ap.add_argument("--builds", type=int, default=20, help="mapping builds timed per assembly")
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()}")
    print("\n1-2. firmware under MicroPython (scan, sample cost) and the rate sustained at 1 kHz")
    print(
        f"{'assembly':10} {'modules':>7} {'chans':>5} {'scan us':>8} {'us/sample':>9} "
        f"{'p99 us':>7} {'max Hz':>7} {'host Hz':>8} {'samples':>8} {'lost':>5}"
    )
    for name in ASSEMBLIES:
        mods, chans, scan, mean, p99 = firmware_costs(name, args.samples)
        rate, got, lost = sustained_rate(name, args.seconds)
        print(
            f"{name:10} {mods:7d} {chans:5d} {scan:8.0f} {mean:9.0f} {p99:7.0f} "
            f"{1e6 / mean:7.0f} {rate:8.0f} {got:8d} {lost:5d}"
        )
    print("\n3. mapping build against the character of the same shape (median)")
    print(
        f"{'assembly':10} {'joints':>6} {'bones':>5} {'Mapping ms':>10} {'correspondence ms':>17}"
    )
    for name in ASSEMBLIES:
        full, corr, joints, bones = mapping_times(name, args.builds)
        print(f"{name:10} {joints:6d} {bones:5d} {full:10.2f} {corr:17.2f}")
    print(f"\nload average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
