"""Benchmark of the live pipeline: LivePipeline.update() (mapping + IK pins + FK + palette) and
the sample step before it (calibration + One Euro filter, on the driver's reader thread live) on
the default character, and the CPU use of a 60 Hz loop.

    python bench/bench_live.py [--frames 2000] [--seconds 5] [--paced-seconds 10] [--burner]
                               [--no-sim] [--no-first-use]

Rows: per-frame cost (median, p99 ms) with a new sample every frame (the usual case at 60 Hz
from a 1 kHz device): "sample + update" is one sample through the pipeline's sample listener
(what the reader thread does) then update(); "update alone" is the frame thread's share.
Without pins / with the default pins (feet on the floor, which ground the character) / with
all four pins enabled and targets (two-bone IK each), plus mapping.apply alone, and the IK
step alone for those 4 pins with the batched two-bone solver (what the pipeline uses) and
with a prepared rig.ik.DLSSolver. Then CPU use of an update loop paced at 60 Hz: pipeline
only (scripted in-process driver, one sample a frame), and with the real driver reading the
simulated armature over its pty (this process: update loop + the driver's reader thread,
which filters every sample; the MicroPython firmware process is not counted).

Paced rows: update() as the viewer runs it, once per 16.7 ms (a new sample before each, the
caches cold from the sleep in between), p50/p99 over `--paced-seconds`; with `--burner` the
same rows again beside them while a busy-loop process keeps one core busy. First use: a fresh
process building the pipeline and running its first update(), with an empty numba cache
(cold: everything compiles) and again with the cache that run left (warm: loaded from disk).
The load average is printed with each table.
Timings on a shared machine are noisy; compare runs side by side.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from armature_data import humanoid_topology

from device.records import LinkStats, Sample
from rig.calibration import Calibration
from rig.formats import default_character
from rig.live import LivePipeline, Pin


class ScriptedDriver:
    """A driver (rig.live.contracts.LiveDriver) whose tick() makes a new sample of a smooth
    motion and hands it to the sample listeners, as the real driver's reader thread does."""

    def __init__(self, topology) -> None:
        import queue

        self.topology = topology
        self.events = queue.SimpleQueue()
        self.connected = True
        self.error = None
        self.clock_offset_ns = None  # LiveDriver: no PING clock sync in this scripted driver
        self.seq = 0
        self.listeners = []
        self._latest = None
        c = topology.channel_count
        self._phase = np.linspace(0, 2 * np.pi, c, endpoint=False)
        self._counts = np.zeros(c, np.uint16)
        self._faults = np.zeros(c, bool)

    def tick(self) -> None:
        self.seq += 1
        t = self.seq / 60.0
        angles = 0.4 * np.sin(2 * np.pi * 0.5 * t + self._phase)
        self._latest = sample = Sample(
            sequence=self.seq,
            device_time_us=int(t * 1e6),
            host_time_ns=self.seq,
            topology_generation=self.topology.generation,
            counts=self._counts,
            angles=angles,
            faults=self._faults,
            flags=0,
        )
        for fn in self.listeners:
            fn(sample)

    def latest(self):
        return self._latest

    def add_sample_listener(self, fn) -> None:
        self.listeners = [*self.listeners, fn]

    def remove_sample_listener(self, fn) -> None:
        self.listeners = [f for f in self.listeners if f is not fn]

    def pause_decoding(self) -> None:
        pass

    def resume_decoding(self) -> None:
        pass

    def stats(self):
        return LinkStats(
            connected=True,
            frames=self.seq,
            samples=self.seq,
            dropped=0,
            crc_errors=0,
            malformed=0,
            oversize=0,
            stale=0,
            bytes_discarded=0,
            reconnects=0,
            lost_in_reconnects=0,
            rate_hz=1000.0,
            latency_p50_ms=1.0,
            latency_p99_ms=2.0,
            rtt_ms=0.2,
            topology_generation=self.topology.generation,
        )


def timed(fn, frames: int, before=None) -> tuple[float, float]:
    """(median, p99) ms of fn(); `before()` runs ahead of each call, outside the timing."""
    for _ in range(20):
        if before is not None:
            before()
        fn()
    t = np.empty(frames)
    for i in range(frames):
        if before is not None:
            before()
        t0 = time.perf_counter_ns()
        fn()
        t[i] = time.perf_counter_ns() - t0
    return float(np.median(t) / 1e6), float(np.percentile(t, 99) / 1e6)


def paced(fn, seconds: float, before=None, period: float = 1 / 60) -> tuple[float, float]:
    """(median, p99) ms of fn() called once per `period` s (as the viewer calls update()),
    `before()` ahead of each call, outside the timing."""
    for _ in range(5):
        if before is not None:
            before()
        fn()
    times = []
    nxt = time.perf_counter()
    end = nxt + seconds
    while time.perf_counter() < end:
        if before is not None:
            before()
        t0 = time.perf_counter_ns()
        fn()
        times.append(time.perf_counter_ns() - t0)
        nxt += period
        delay = nxt - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    t = np.array(times)
    return float(np.median(t) / 1e6), float(np.percentile(t, 99) / 1e6)


def _burn() -> None:  # pragma: no cover - a child process
    try:
        os.sched_setaffinity(0, {0})  # one core busy, the other left to the bench
    except (AttributeError, OSError):
        pass
    while True:
        pass


class Burner:
    """A busy-loop process on one core while the `with` block runs."""

    def __enter__(self) -> Burner:
        self.process = multiprocessing.get_context("spawn").Process(target=_burn, daemon=True)
        self.process.start()
        time.sleep(0.5)  # let it start spinning
        return self

    def __exit__(self, *exc: object) -> None:
        self.process.terminate()
        self.process.join()


_FIRST_USE = """
import os, time
t0 = time.perf_counter()
from rig.calibration import Calibration
from rig.formats import default_character
from rig.live import LivePipeline
import sys
sys.path.insert(0, {bench!r})
from armature_data import humanoid_topology
from bench_live import ScriptedDriver
character = default_character()
topo, names = humanoid_topology()
drv = ScriptedDriver(topo)
t1 = time.perf_counter()
live = LivePipeline(character, drv, module_names=names, calibration=Calibration())
t2 = time.perf_counter()
drv.tick()
live.update()
t3 = time.perf_counter()
drv.tick()
live.update()
t4 = time.perf_counter()
print(f"{{(t2 - t1) * 1e3:.1f}} {{(t3 - t2) * 1e3:.2f}} {{(t4 - t3) * 1e3:.2f}}")
"""


def first_use() -> list[tuple[str, str]]:
    """(label, 'build ms, first update ms, second update ms') in fresh processes: an empty
    numba cache, then the cache that run wrote."""
    out = []
    code = _FIRST_USE.format(bench=os.path.dirname(os.path.abspath(__file__)))
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("cold numba cache", "warm numba cache"):
            res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                 text=True, check=False)  # fmt: skip
            if res.returncode != 0:
                out.append((label, "failed: " + res.stderr.strip().splitlines()[-1]))
                continue
            build, first, second = res.stdout.split()
            out.append((label, f"build {build} ms, first update {first} ms, next {second} ms"))
    return out


def cpu_at_60hz(live: LivePipeline, seconds: float, tick=None) -> tuple[float, int]:
    period = 1 / 60
    c0, w0 = time.process_time(), time.perf_counter()
    n = 0
    nxt = w0
    while time.perf_counter() - w0 < seconds:
        if tick is not None:
            tick()
        live.update()
        n += 1
        nxt += period
        delay = nxt - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    return 100.0 * (time.process_time() - c0) / (time.perf_counter() - w0), n


class _Quiet:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--paced-seconds", type=float, default=10.0,
                    help="seconds of each row paced at 60 Hz")  # fmt: skip
    ap.add_argument("--burner", action="store_true",
                    help="repeat the paced rows with a busy-loop process on one core")  # fmt: skip
    ap.add_argument("--no-sim", action="store_true", help="skip the simulated-armature row")
    ap.add_argument("--no-first-use", action="store_true", help="skip the first-use rows")
    args = ap.parse_args()
    load_start = os.getloadavg()
    os.environ.setdefault("RIG_CONFIG_DIR", "/tmp/rig-bench-config")
    character = default_character()
    topo, names = humanoid_topology()
    rows = []

    def pipeline(pins):
        drv = ScriptedDriver(topo)
        return LivePipeline(character, drv, module_names=names, pins=pins,
                            calibration=Calibration()), drv  # fmt: skip

    def both(live, drv):
        """One sample through the listener (the reader thread's share) and the update."""

        def frame():
            drv.tick()
            live.update()

        return frame

    def four_pins():
        live, drv = pipeline(None)
        drv.tick()
        live.update()
        for name, target in (("l_hand", [0.35, 1.2, 0.25]), ("r_hand", [-0.35, 1.2, 0.25])):
            live.set_pin_target(name, target)
        live.pins["l_foot"] = Pin(joint="l_foot", target=np.array([0.25, 0.1, 0.1]))
        return live, drv

    for label, make in (
        ("no pins", lambda: pipeline({})),
        ("default pins (feet on floor)", lambda: pipeline(None)),
        ("4 position pins (two-bone)", four_pins),
    ):
        live, drv = make()
        rows.append((f"sample + update, {label}", *timed(both(live, drv), args.frames)))
        live, drv = make()
        rows.append((f"update alone, {label}",
                     *timed(live.update, args.frames, before=drv.tick)))  # fmt: skip
    # the IK step alone for those 4 pins: the batched analytic two-bone solver the pipeline
    # uses, against a prepared damped least squares solver (built once, solved per frame)
    sk = character.skeleton
    from rig.ik import DLSSolver, IKTarget, solve_two_bone
    from rig.skeleton import forward_kinematics

    goals = {"l_hand": [0.35, 1.2, 0.25], "r_hand": [-0.35, 1.2, 0.25],
             "l_foot": [0.25, 0.1, 0.1], "r_foot": [-0.22, 0.1, 0.0]}  # fmt: skip
    tips = np.array([sk.index(n) for n in goals])
    mids = sk.parents[tips]
    roots = sk.parents[mids]
    target = np.array(list(goals.values()), dtype=np.float64)
    q0, t0 = sk.rest_rotations.copy(), sk.rest_translations.copy()
    w0 = forward_kinematics(sk, q0, t0)
    rows.append(("IK alone: batched two-bone, 4 chains",
                 *timed(lambda: solve_two_bone(w0[roots, :3, 3], w0[mids, :3, 3],
                                               w0[tips, :3, 3], target), args.frames)))  # fmt: skip
    dls = DLSSolver(
        sk, [IKTarget(int(j), position=p) for j, p in zip(tips, target, strict=True)], 2
    )
    rows.append(("IK alone: prepared DLSSolver, 4 targets",
                 *timed(lambda: dls.solve(q0, t0, iterations=30), args.frames)))  # fmt: skip
    live, drv = pipeline({})
    drv.tick()
    live.update()
    m = live.mapping
    angles = np.random.default_rng(0).uniform(-1, 1, topo.channel_count)
    out = character.skeleton.rest_rotations.copy()
    rows.append(("mapping.apply alone", *timed(lambda: m.apply(angles, out), args.frames)))
    f = live.filter
    rows.append(("One Euro step alone (31 ch)", *timed(lambda: f.step(angles, time.perf_counter()),
                                                       args.frames)))  # fmt: skip

    configs = (
        ("no pins", lambda: pipeline({})),
        ("default pins (feet on floor)", lambda: pipeline(None)),
        ("4 position pins (two-bone)", four_pins),
    )
    paced_rows = []
    for burning in (False, True) if args.burner else (False,):
        for label, make in configs:
            live, drv = make()
            with Burner() if burning else _Quiet():
                med, p99 = paced(live.update, args.paced_seconds, before=drv.tick)
            paced_rows.append((label, "one core busy" if burning else "quiet", med, p99))

    try:
        from rig import compiled

        kernels_used = "numba" if compiled.ENABLED else f"numpy ({compiled.reason_disabled()})"
    except ImportError:
        kernels_used = "numpy (no rig.compiled)"
    print(f"LivePipeline on the default character ({character.skeleton.num_joints} joints,"
          f" {topo.channel_count} channels), {args.frames} updates each; kernels: {kernels_used}"
          f"; load average {load_start[0]:.2f} at the start")  # fmt: skip
    print(f"{'what (back to back)':48s} {'median ms':>10s} {'p99 ms':>10s}")
    for name, med, p99 in rows:
        print(f"{name:48s} {med:10.3f} {p99:10.3f}")
    print(f"\nupdate() alone, once per 16.7 ms ({args.paced_seconds:.0f} s a row), "
          f"load average {os.getloadavg()[0]:.2f}")  # fmt: skip
    print(f"{'what':36s} {'machine':>14s} {'median ms':>10s} {'p99 ms':>10s}")
    for label, machine, med, p99 in paced_rows:
        print(f"{label:36s} {machine:>14s} {med:10.3f} {p99:10.3f}")
    if not args.no_first_use:
        print("\nfirst use in a fresh process (the pipeline built, then its first updates)")
        for label, text in first_use():
            print(f"{label:24s} {text}")

    print(f"\nCPU of this process for a 60 Hz update loop ({args.seconds:.0f} s)")
    live, drv = pipeline(None)
    cpu, n = cpu_at_60hz(live, args.seconds, drv.tick)
    print(f"{'scripted driver, default pins':48s} {cpu:9.1f} %  ({n} updates)")
    if not args.no_sim:
        try:
            from rig.live import close_device, open_device, sim_module_names

            driver, sim = open_device("mock")
        except Exception as exc:  # noqa: BLE001 - report and carry on
            print(f"{'simulated armature':48s} skipped: {exc}")
        else:
            try:
                live = LivePipeline(character, driver, module_names=sim_module_names(sim),
                                    calibration=Calibration())  # fmt: skip
                cpu, n = cpu_at_60hz(live, args.seconds)
                st = live.update().status
                live.close()
                label = "sim + real driver (filter per sample)"
                print(f"{label:48s} {cpu:9.1f} %  ({n} updates; device "
                      f"{st.device_rate_hz:.0f} Hz, {st.link_state.value})")  # fmt: skip
            finally:
                close_device(driver, sim)
    return 0


if __name__ == "__main__":
    sys.exit(main())
