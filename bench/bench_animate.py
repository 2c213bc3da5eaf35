"""Benchmark of key capture (`rig animate`): capture-to-key latency, end to end and its parts.

    python bench/bench_animate.py [--presses 20] [--gap 0.4] [--no-sim]

Table 1, the CPU work of a capture in this process, on the default character (21 joints)
with the real LivePipeline over a scripted 60 Hz driver (bench_live's): averaging the 100 ms
of poses (`PoseHistory.average`), the whole capture (average, `SetKeys`, the project's edit),
the curves rebuilt after a whole-body capture (the first `evaluate`), the project file
written (`project_json`), undo, and the pose at one time (what a playback frame evaluates);
for a project of 10 and of 100 captures. Median and p99 in ms.

Table 2, end to end on the simulated armature (the real firmware under MicroPython, the
driver's reader process, the pipeline and `KeyTimeline` in a 60 Hz update loop, as `rig
animate` runs them): `--presses` presses of the hub's capture button (the simulated HAL's
`button` command: 4 ms of contact bounce, then held 80 ms), `--gap` s apart. Rows: the
control command sent -> the BUTTON frame received by the host (bounce, the firmware's 20 ms
debounce, the link), received -> the key in the project (the wait for the next frame and
the capture), and command -> key. Median and p99 in ms.

The load average is printed with each table; compare runs side by side.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from armature_data import humanoid_topology
from bench_live import ScriptedDriver

from rig.animate.edits import SetKeys
from rig.animate.project import AnimationProject, project_json
from rig.formats import default_character
from rig.live import LivePipeline
from rig.view.timeline_keys import KeyTimeline


def _stats(values_s: list[float]) -> tuple[float, float]:
    a = np.asarray(values_s) * 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} (2 cores)"


def cpu_table(repeats: int) -> list[tuple[str, float, float]]:
    """Rows (what, median ms, p99 ms) of the capture's CPU work."""
    character = default_character()
    sk = character.skeleton
    topology, names = humanoid_topology()
    driver = ScriptedDriver(topology)
    pipeline = LivePipeline(character, driver, module_names=names)
    rows = []
    for captures in (10, 100):
        project = AnimationProject.new(sk)
        timeline = KeyTimeline(character, project, pipeline)
        for i in range(12):  # 100 ms of frames at 60 Hz in the ring
            driver.tick()
            timeline.update(i * 16_666_667)
        now = timeline.history.latest_ns  # the device clock of the newest pose
        assert now is not None
        for i in range(captures):
            rot, tr, _ = timeline.history.average(now)
            project.apply(SetKeys.of_pose(i / 30, range(sk.num_joints), rot, tr))
        average, capture, compile_, write, undo, frame = [], [], [], [], [], []
        for r in range(repeats):
            t0 = time.perf_counter()
            rot, tr, _ = timeline.history.average(now)
            t1 = time.perf_counter()
            project.apply(SetKeys.of_pose(captures / 30 + r, range(sk.num_joints), rot, tr))
            t2 = time.perf_counter()
            project.compiled.evaluate(0.5)
            t3 = time.perf_counter()
            project_json(project.animation)
            t4 = time.perf_counter()
            project.undo()
            t5 = time.perf_counter()
            compiled = project.compiled  # the state before: its curves built again (not timed)
            compiled.evaluate(0.0)  # and packed (not timed): a playback frame reuses both
            t5b = time.perf_counter()
            compiled.evaluate(0.25 + r * 1e-3)
            frame.append(time.perf_counter() - t5b)
            average.append(t1 - t0)
            capture.append(t2 - t0)
            compile_.append(t3 - t2)
            write.append(t4 - t3)
            undo.append(t5 - t4)
        for name, values in (
            ("average of the last 100 ms (6 poses)", average),
            ("capture: average + key 21 bones + edit", capture),
            ("curves rebuilt (first evaluate after it)", compile_),
            ("project file text", write),
            ("undo", undo),
            ("pose at a time (a playback frame)", frame),
        ):
            rows.append((f"{name}, {captures} keys", *_stats(values)))
    return rows


def sim_table(presses: int, gap_s: float) -> list[tuple[str, float, float]]:
    """Rows (what, median ms, p99 ms) of presses of the simulated hub's button."""
    from device.driver import Driver
    from device.events import ButtonPressed
    from device.sim import SimulatedArmature
    from rig.live import sim_module_names

    character = default_character()
    sent: list[int] = []
    received: list[int] = []
    with SimulatedArmature(motion="wave") as sim, Driver(sim.port, rate_hz=500) as driver:
        pipeline = LivePipeline(character, driver, module_names=sim_module_names(sim))
        project = AnimationProject.new(character.skeleton)
        timeline = KeyTimeline(character, project, pipeline, spacing_s=0.1)

        def on_event(event: object) -> None:
            if isinstance(event, ButtonPressed):
                received.append(event.host_time_ns)

        pipeline.add_event_listener(on_event)
        deadline = time.monotonic() + 15
        while pipeline.frame is None or pipeline.frame.sample is None:
            timeline.update()
            time.sleep(1 / 60)
            if time.monotonic() > deadline:
                raise SystemExit("the simulated armature did not stream")
        next_press = time.monotonic() + 0.5
        end = next_press + presses * gap_s + 1.0
        while time.monotonic() < end and len(timeline.capture_latencies_ns) < presses:
            if len(sent) < presses and time.monotonic() >= next_press:
                sent.append(time.monotonic_ns())
                sim.press_button(0.08)
                next_press += gap_s
            timeline.update()
            time.sleep(1 / 60)
    n = min(len(sent), len(received), len(timeline.capture_latencies_ns))
    link = [(received[i] - sent[i]) * 1e-9 for i in range(n)]
    to_key = [timeline.capture_latencies_ns[i] * 1e-9 for i in range(n)]
    total = [a + b for a, b in zip(link, to_key, strict=True)]
    return [
        (f"command -> BUTTON received ({n} presses)", *_stats(link)),
        ("BUTTON received -> key in the project", *_stats(to_key)),
        ("command -> key", *_stats(total)),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presses", type=int, default=20)
    parser.add_argument("--gap", type=float, default=0.4, help="seconds between presses")
    parser.add_argument("--repeats", type=int, default=200, help="captures timed per row")
    parser.add_argument("--no-sim", action="store_true", help="table 1 only")
    args = parser.parse_args()
    print(f"capture CPU work, default character (this process); {_load()}")
    print(f"{'what':52s} {'median ms':>10s} {'p99 ms':>10s}")
    for name, med, p99 in cpu_table(args.repeats):
        print(f"{name:52s} {med:10.3f} {p99:10.3f}")
    if args.no_sim:
        return
    rows = sim_table(args.presses, args.gap)
    print(f"\ncapture-to-key on the simulated armature, 60 Hz frames; {_load()}")
    print(f"{'what':52s} {'median ms':>10s} {'p99 ms':>10s}")
    for name, med, p99 in rows:
        print(f"{name:52s} {med:10.3f} {p99:10.3f}")


if __name__ == "__main__":
    main()
