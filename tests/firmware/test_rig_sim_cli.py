"""`rig sim` in a subprocess: first stdout line is the pty path; stdin commands; clean quit."""

from __future__ import annotations

import subprocess
import sys

import serial

from device.framing import FrameDecoder, encode_frame
from device.messages import Hello, HelloRequest, decode_message, encode_message
from device.sim import registry


def test_rig_sim_prints_the_port_and_obeys_stdin() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig", "sim", "--motion", "wave", "--serial", "SIM-CLI-TEST"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/pts/")
        assert "31 channels" in proc.stdout.readline()
        entry = registry.lookup("SIM-CLI-TEST")
        assert entry is not None and entry["port"] == port and entry["pid"] == proc.pid
        with serial.Serial(port, timeout=0.05) as s:
            s.write(encode_frame(encode_message(HelloRequest(token=1))))
            dec = FrameDecoder()
            hello = None
            for _ in range(40):
                for p in dec.feed(s.read(4096)):
                    m = decode_message(p)
                    if isinstance(m, Hello):
                        hello = m
                if hello:
                    break
            assert hello is not None and hello.serial_number == "SIM-CLI-TEST"
        proc.stdout.readline()  # the command help line
        proc.stdin.write("detach 130\n")
        proc.stdin.flush()
        assert "detached 130" in proc.stdout.readline()
        proc.stdin.write("bogus\n")
        proc.stdin.flush()
        assert "commands:" in proc.stdout.readline()
        proc.stdin.write("replug\n")
        proc.stdin.flush()
        new_port = proc.stdout.readline().split()[-1]
        assert new_port != port and new_port.startswith("/dev/pts/")
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        assert proc.wait(timeout=10) == 0
        assert "stopped" in proc.stdout.read()
        assert registry.lookup("SIM-CLI-TEST") is None
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_rig_sim_reports_a_bad_assembly_without_traceback(tmp_path) -> None:
    bad = tmp_path / "broken.json"
    bad.write_text("{nope")
    out = subprocess.run(
        [sys.executable, "-m", "rig", "sim", "--assembly", str(bad)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "broken.json" in out.stderr and "Traceback" not in out.stderr
