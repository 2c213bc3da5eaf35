"""A small recorder process for the kill tests: feeds synthetic frames at 1 kHz into a
`SessionRecorder` from a thread (as the driver's reader thread would) and keeps the receive
time of the newest frame in an 8-byte progress file (mmap), so the test knows what was
received when it killed the process.

    python -m tests.session.kill_recorder OUT.mcap PROGRESS_FILE   (from the repository root)
"""

from __future__ import annotations

import mmap
import struct
import sys
import time

from device.recording import SessionRecorder
from tests.support.synth import hello_payload, sample_payload, topology_payloads


def main() -> None:
    out, progress_path = sys.argv[1], sys.argv[2]
    with open(progress_path, "r+b") as f:
        progress = mmap.mmap(f.fileno(), 8)
    recorder = SessionRecorder(out, metadata={"character": {"path": "default"}})
    recorder.start()
    recorder.on_frame(hello_payload(), time.monotonic_ns())
    for payload in topology_payloads():
        recorder.on_frame(payload, time.monotonic_ns())
    print("ready", flush=True)
    period = 1_000_000
    next_ns = time.monotonic_ns()
    i = 0
    while True:
        now = time.monotonic_ns()
        if now < next_ns:
            time.sleep((next_ns - now) / 1e9)
            continue
        t = time.monotonic_ns()
        recorder.on_frame(sample_payload(i), t)
        struct.pack_into("<q", progress, 0, t)
        i += 1
        next_ns += period


if __name__ == "__main__":
    main()
