"""The simulator's input files (assembly and motion): refused with the file, module and key.

Issue 8, items 10 and 12: an `offset_mm` beyond the i16 of the wire used to wrap (40000 mm
arrived as -25.5 m); a motion angle of 1e308 killed the firmware with an empty reason; NaN and
Infinity (which Python's json reads), deep nesting and wrong types gave tracebacks; unknown
module names in a motion file were ignored without a word. Now:

- the host (device/sim/assembly.py, SimulatedArmature) refuses them with one line naming the
  file, the module and the key (`rig sim` prints `rig: error: ...` and exits 2);
- a motion key that names no module of the assembly is a warning on stderr naming it and the
  known modules (a module unplugged now may be plugged in later: its keyframes then apply);
  ids may be given in hex, the firmware gets them in decimal;
- the firmware's sim (firmware/sim/*.py) checks the same on its own, so it never dies with an
  empty reason even when started by hand.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import select
import subprocess
import time
import tty
from pathlib import Path

import pytest

from device.driver import Driver
from device.sim import SimulatedArmature, load_assembly
from device.sim.assembly import AssemblyError, check_motion
from device.sim.process import SimulationError, find_micropython
from tests.support.cli import rig

HUMANOID = load_assembly("humanoid").to_json()


def short_id(value: object) -> str:
    """Test ids stay short: pytest puts them in PYTEST_CURRENT_TEST, and a deeply nested
    document in a child's environment is an 'argument list too long'."""
    try:
        text = value if isinstance(value, str) else json.dumps(value)
    except RecursionError:
        text = "deeply nested"
    return text if len(text) <= 40 else text[:37] + "..."


def humanoid(**edits) -> dict:
    """The humanoid document with `edits` applied: key path "root.children.0.id" -> value."""
    doc = copy.deepcopy(HUMANOID)
    for path, value in edits.items():
        *parents, last = path.split(".")
        node = doc
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node[int(last) if isinstance(node, list) else last] = value
    return doc


def write(tmp_path: Path, name: str, doc: dict | str) -> Path:
    f = tmp_path / name
    f.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return f


def assert_one_line_error(proc: subprocess.CompletedProcess, *words: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rig: error: "), proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


def deep_chain(n: int) -> dict:
    """A hub followed by a chain of `n` extension modules (nested `children`)."""
    root = {"id": 1, "kind": "HUB", "ports": [{}], "children": []}
    node = root
    for i in range(n):
        child = {"id": 2 + i, "kind": "EXTENSION", "port": 0, "ports": [{}], "children": []}
        node["children"].append(child)
        node = child
    return {"name": "chain", "root": root}


# ----------------------------------------------------------------------------- assembly files

HUB_PORT = "root.ports.0.offset_mm"  # the hub's port 0 (to the spine)


@pytest.mark.parametrize(
    "doc, words",
    [
        # item 12: beyond the wire's i16 the offset used to wrap around
        (humanoid(**{HUB_PORT: [0, 40000, 0]}), ["module 100", "offset_mm", "40000"]),
        (humanoid(**{HUB_PORT: [0, -40000, 0]}), ["module 100", "offset_mm", "-40000"]),
        (humanoid(**{HUB_PORT: [0, 32767.6, 0]}), ["module 100", "offset_mm", "32767.6"]),
        # non-finite: Python's json reads these, the firmware's cannot
        (json.dumps(HUMANOID).replace("[0, 15, 0]", "[0, NaN, 0]"), ["NaN"]),
        (json.dumps(HUMANOID).replace("[0, 15, 0]", "[0, 1e999, 0]"), ["module 100", "inf"]),
        (
            humanoid(**{"root.ports.0.rotation": [0, 0, 1e200, 1e200]}),
            ["module 100", "rotation", "quaternion"],
        ),
        # item 10: deep nesting and wrong types
        ('{"root": ' + "[" * 100000 + "]" * 100000 + "}", ["nested too deeply"]),
        (humanoid(**{"root.extra": json.loads("[" * 900 + "]" * 900)}), ["nested too deeply"]),
        (deep_chain(200), ["more than 64 modules"]),
        (humanoid(**{"root.children.0.id": "abc"}), ["'spine'", "integer 'id'", "'abc'"]),
        (humanoid(**{"root.children.0.id": True}), ["'spine'", "'id'", "True"]),
        (humanoid(**{"root.children.0.port": True}), ["module 100", "port True"]),
        (humanoid(**{"root.children.0.name": 5}), ["module 101", "'name'", "5"]),
        (humanoid(**{"root.children.0.axes.0.bits": "14"}), ["module 101", "bits", "'14'"]),
        (humanoid(**{"root.children.0.axes.0": 3}), ["module 101", "axis 3"]),
        (humanoid(**{"root.ports": "x"}), ["module 100", "'ports'", "'x'"]),
        (humanoid(**{"root.ports.0": [1, 2]}), ["module 100", "port [1, 2]"]),
        (humanoid(**{"root.children": {"a": 1}}), ["module 100", "'children'"]),
        (humanoid(**{"root.children.0.kind": ["TWIST"]}), ["module 101", "kind ['TWIST']"]),
        (humanoid(name=["x"]), ["'name'", "['x']"]),
    ],
    ids=short_id,
)
def test_bad_assembly_file_names_the_file_module_and_key(tmp_path, doc, words):
    f = write(tmp_path, "bad.json", doc)
    with pytest.raises(AssemblyError) as err:
        load_assembly(f)
    msg = str(err.value)
    assert msg.startswith(f"{f}: ") and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg


def test_offsets_at_the_ends_of_the_i16_range_load(tmp_path):
    doc = humanoid(**{HUB_PORT: [32767, -32768, 32767.4]})
    assert load_assembly(write(tmp_path, "ok.json", doc)).modules[0].module_id == 100


@pytest.mark.parametrize(
    "doc, words",
    [
        (humanoid(**{HUB_PORT: [0, 40000, 0]}), ["module 100", "offset_mm", "40000"]),
        (json.dumps(HUMANOID).replace("[0, 15, 0]", "[0, Infinity, 0]"), ["Infinity"]),
        ('{"root": ' + "[" * 100000 + "]" * 100000 + "}", ["nested too deeply"]),
        (humanoid(**{"root.children.0.id": "abc"}), ["'abc'"]),
    ],
    ids=short_id,
)
def test_rig_sim_refuses_a_bad_assembly_file(tmp_path, doc, words):
    f = write(tmp_path, "bad.json", doc)
    assert_one_line_error(rig("sim", "--assembly", str(f), timeout=60, stdin=""), str(f), *words)


# ----------------------------------------------------------------------------- motion files


def motion(frames) -> dict:
    return {"modules": {"l_elbow": frames}}


@pytest.mark.parametrize(
    "doc, words",
    [
        # item 12: 1e308 rad used to kill the firmware (int(inf) in the count conversion)
        (motion([[0, [1e308]]]), ["modules.l_elbow[0]", "angle 1e+308"]),
        (motion([[0, [0.1]], [1, [-2000.0]]]), ["modules.l_elbow[1]", "angle -2000.0"]),
        (json.dumps(motion([[0, [5]]])).replace("[5]", "[1e999]"), ["l_elbow[0]", "angle inf"]),
        (json.dumps(motion([[0, [5]]])).replace("[5]", "[NaN]"), ["NaN"]),
        (json.dumps(motion([[5, [0]]])).replace("[5,", "[Infinity,"), ["Infinity"]),
        (motion([[1e300, [0]]]), ["modules.l_elbow[0]", "time 1e+300"]),
        (motion([[-1, [0]]]), ["modules.l_elbow[0]", "time -1"]),
        (motion([[2, [0]], [1, [0]]]), ["modules.l_elbow[1]", "time 1"]),
        # wrong types and shapes
        ('{"modules": ' + "[" * 100000 + "]" * 100000 + "}", ["nested too deeply"]),
        ({"modules": [1, 2]}, ['{"modules"']),
        (motion("fast"), ["modules.l_elbow", "keyframes"]),
        (motion([]), ["modules.l_elbow", "keyframes"]),
        (motion([[0, 0.5]]), ["modules.l_elbow[0]", "[0, 0.5]"]),
        (motion([["0", [0.5]]]), ["modules.l_elbow[0]", "time '0'"]),
        (motion([[0, ["a"]]]), ["modules.l_elbow[0]", "angle 'a'"]),
        (motion([[0, [True]]]), ["modules.l_elbow[0]", "angle True"]),
        (motion([[0, [0.1, 0.2]]]), ["modules.l_elbow[0]", "2 angles", "1 axis"]),
        (
            {"modules": {"l_elbow": [[0, [0]]], "0x6F": [[0, [0]]]}},
            ["modules.0x6F", "module 111", "'l_elbow'"],
        ),
    ],
    ids=short_id,
)
def test_bad_motion_file_names_the_file_module_and_key(tmp_path, doc, words):
    f = write(tmp_path, "bad.json", doc)
    with pytest.raises(SimulationError) as err:
        SimulatedArmature(motion=f, register=False)
    msg = str(err.value)
    assert msg.startswith(f"{f}: ") and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg


def test_a_bad_motion_dict_is_refused_too():
    with pytest.raises(SimulationError, match=r"motion: modules.l_elbow\[0\]: angle nan"):
        SimulatedArmature(motion=motion([[0, [float("nan")]]]), register=False)


@pytest.mark.parametrize(
    "doc, words",
    [
        (motion([[0, [1e308]]]), ["modules.l_elbow[0]", "angle 1e+308"]),
        (json.dumps(motion([[0, [5]]])).replace("[5]", "[NaN]"), ["NaN"]),
        ('{"modules": ' + "[" * 100000 + "]" * 100000 + "}", ["nested too deeply"]),
        (motion({"t": 0}), ["modules.l_elbow"]),
    ],
    ids=short_id,
)
def test_rig_sim_refuses_a_bad_motion_file(tmp_path, doc, words):
    f = write(tmp_path, "bad.json", doc)
    assert_one_line_error(rig("sim", "--motion", str(f), timeout=60, stdin=""), str(f), *words)


def test_unknown_motion_module_is_a_warning_naming_it_and_the_known_ones(tmp_path, caplog):
    f = write(tmp_path, "typo.json", {"modules": {"l_elbw": [[0, [0.3]]], "999": [[0, [0.1]]]}})
    with caplog.at_level(logging.WARNING, logger="device.sim"):
        sim = SimulatedArmature(motion=f, register=False)
    sim.stop()
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert f"{f}: no module 'l_elbw' in assembly 'humanoid'" in text, text
    assert f"{f}: no module '999'" in text, text
    assert "l_elbow (111)" in text and "r_ankle (142)" in text, text


def test_rig_sim_prints_the_unknown_module_warning_on_stderr(tmp_path):
    f = write(tmp_path, "typo.json", {"modules": {"l_elbw": [[0, [0.3]]]}})
    proc = rig("sim", "--motion", str(f), "--serial", "SIM-INPUTS-WARN", timeout=60, stdin="quit\n")
    assert proc.returncode == 0, proc.stderr
    warning = [ln for ln in proc.stderr.splitlines() if "l_elbw" in ln]
    assert len(warning) == 1, proc.stderr
    assert warning[0].startswith(f"warning: {f}: no module 'l_elbw'"), warning
    assert "known joint modules: spine (101)" in warning[0] and "l_elbow (111)" in warning[0]


def test_check_motion_gives_the_firmware_decimal_ids():
    asm = load_assembly("humanoid")
    doc = {"modules": {"0x6F": [[0, [0.5]]], "l_knee": [[0, [1]]], "0x999": [[0, []]]}}
    out = check_motion(doc, asm)
    assert out == {
        "modules": {"111": [[0.0, [0.5]]], "l_knee": [[0.0, [1.0]]], "2457": [[0.0, []]]}
    }


def _wait_sample(driver: Driver, timeout: float = 10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s = driver.latest()
        if s is not None:
            return s
        time.sleep(0.01)
    raise AssertionError("no sample from the simulated armature")


def test_hex_ids_drive_the_module_and_a_bad_set_motion_keeps_the_old_one():
    frames = [[0.0, [0.5]], [600.0, [0.5]]]
    with SimulatedArmature(motion={"modules": {"0x6F": frames}}, register=False) as sim:
        with Driver(sim.port, rate_hz=200) as driver:
            _wait_sample(driver)
            elbow = driver.topology.channel_slice(111).start
            assert abs(_wait_sample(driver).angles[elbow] - 0.5) < 2e-3
            with pytest.raises(SimulationError, match=r"motion: modules.l_elbow\[0\]: angle inf"):
                sim.set_motion(motion([[0, [float("inf")]]]))
            time.sleep(0.2)
            assert sim.firmware_exit_code is None
            assert abs(_wait_sample(driver).angles[elbow] - 0.5) < 2e-3


# ----------------------------------------------------------------------------- the firmware alone


class Firmware:
    """`micropython firmware/sim/main.py` started by hand on a pty (no host checks)."""

    def __init__(self, tmp_path: Path, *args: str) -> None:
        from firmware import SIM_MAIN

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        cmd = [find_micropython(), str(SIM_MAIN), "--link", os.ttyname(self.slave)]
        cmd += ["--flash-dir", str(tmp_path / "flash"), *args]
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )

    def finish(self, timeout: float = 20.0) -> tuple[int, str]:
        try:
            _, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
            raise AssertionError(f"the firmware kept running; stderr: {err!r}") from None
        finally:
            os.close(self.master)
            os.close(self.slave)
        return self.proc.returncode, err.decode(errors="replace")

    def line(self, timeout: float = 20.0) -> dict:
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        assert ready, "the firmware did not answer"
        return json.loads(self.proc.stdout.readline())

    def send(self, text: str) -> dict:
        assert self.proc.stdin is not None
        self.proc.stdin.write(text.encode() + b"\n")
        self.proc.stdin.flush()
        return self.line()


@pytest.mark.parametrize(
    "name, doc, words",
    [
        ("motion", motion([[0, [1e308]]]), ["module l_elbow", "angle 1e+308"]),
        ("motion", json.dumps(motion([[5, [0]]])).replace("[5,", "[1e999,"), ["time inf"]),
        ("assembly", humanoid(**{HUB_PORT: [0, 40000, 0]}), ["module 100", "offset_mm 40000"]),
        ("assembly", json.dumps(HUMANOID).replace("[0, 15, 0]", "[0, 1e999, 0]"), ["module 100"]),
        # int(1e999) is an OverflowError, which is no ValueError: it used to escape unreported
        ("assembly", json.dumps(HUMANOID).replace('"id": 101', '"id": 1e999'), ["numeric id"]),
    ],
    ids=short_id,
)
def test_the_firmware_alone_refuses_what_the_host_would(tmp_path, name, doc, words):
    f = write(tmp_path, f"{name}.json", doc)
    code, err = Firmware(tmp_path, f"--{name}", str(f)).finish()
    assert code == 2, err
    assert err.startswith("sim firmware: ") and "Traceback" not in err, err
    for w in words:
        assert w in err, err


def test_the_firmware_refuses_a_non_finite_noise(tmp_path):
    code, err = Firmware(tmp_path, "--noise", "nan").finish()
    assert code == 2 and "noise must be 0..65536 counts" in err, err


def test_bad_control_commands_are_answered_not_fatal(tmp_path):
    fw = Firmware(tmp_path, "--motion", "static")
    try:
        assert fw.line()["ready"]
        bad = {"modules": {"111": [[0, [1e308]]]}}
        reply = fw.send(json.dumps({"cmd": "motion", "motion": bad}))
        assert not reply["ok"] and "angle 1e+308" in reply["error"], reply
        reply = fw.send('{"cmd": "attach", "parent": 1e999, "port": 0, "subtree": {}}')
        assert not reply["ok"] and reply["error"], reply
        reply = fw.send('{"cmd": "noise", "std": 1e999}')
        assert not reply["ok"] and "noise" in reply["error"], reply
        reply = fw.send('{"cmd": "motion", "motion": ' + "[" * 20000 + "]" * 20000 + "}")
        assert not reply["ok"] and reply["error"], reply
        assert fw.send('{"cmd": "noise", "std": 1}')["ok"]  # still alive and listening
        assert fw.send('{"cmd": "quit"}')["ok"]
    except BaseException:
        fw.proc.kill()  # and report the failure above, not the kill
        fw.finish()
        raise
    code, err = fw.finish()
    assert code == 0, err


def test_a_firmware_crash_leaves_its_reason_on_stderr(tmp_path):
    """MicroPython's unix port prints an uncaught traceback on stdout, where the host reads
    control replies only: the firmware used to die with an empty log (`rig sim` printed
    "exited with status 1: " and nothing else). A bug is forced here in the main loop."""
    from firmware import SIM_MAIN

    master, slave = os.openpty()
    tty.setraw(slave)
    wrapper = tmp_path / "crash.py"
    wrapper.write_text(
        "import sys\n"
        f"sys.path[0] = {str(SIM_MAIN.parent)!r}\n"
        f"sys.path.insert(1, {str(SIM_MAIN.parent.parent / 'lib')!r})\n"
        f"sys.argv[:] = ['main.py', '--link', {os.ttyname(slave)!r}, "
        f"'--flash-dir', {str(tmp_path / 'flash')!r}]\n"
        "import hal\n"
        "def boom(self):\n"
        "    raise RuntimeError('boom in the main loop')\n"
        "hal.SimHubHal.service = boom\n"
        "import main\n"
    )
    proc = subprocess.run(
        [find_micropython(), str(wrapper)], capture_output=True, text=True, timeout=30
    )
    os.close(master)
    os.close(slave)
    assert proc.returncode == 1, proc
    assert proc.stderr.startswith("sim firmware crashed: "), proc
    assert "RuntimeError: boom in the main loop" in proc.stderr, proc
