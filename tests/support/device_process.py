"""A FakeArmature served on a pseudo-terminal from its own process.

The GIL of the test process then does not hold the device up: a test that holds the GIL (to
stand for a render thread's draw call) still gets samples produced and written to the pty on
time, as from a real USB device. `python -m tests.support.device_process` runs the server
(prints the pty path, serves until its stdin closes); `DeviceProcess` starts and stops it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.support.fake_armature import FakeArmature, PtyBridge


class DeviceProcess:
    """`with DeviceProcess() as dev: Driver(dev.port)`: a FakeArmature (serial FAKE-0001,
    the small tree of 6 channels, its device clock `time.monotonic()` since it booted) in a
    child process, behind the pty at `.port`."""

    def __init__(self) -> None:
        root = Path(__file__).resolve().parents[2]
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "tests.support.device_process"],
            cwd=root,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self._proc.stdout is not None
        line = self._proc.stdout.readline().strip()
        if not line.startswith("/"):
            self.close()
            raise RuntimeError(f"the fake armature process did not start: {line!r}")
        self.port = line

    def close(self) -> None:
        if self._proc.stdin is not None:
            self._proc.stdin.close()
        try:
            self._proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(5.0)
        if self._proc.stdout is not None:
            self._proc.stdout.close()

    def __enter__(self) -> DeviceProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main() -> int:
    bridge = PtyBridge(FakeArmature())
    print(bridge.port, flush=True)
    sys.stdin.read()  # until the test closes our stdin
    bridge.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
