"""The simulation's registry and temp files are private (folders 0700, files 0600) whatever
the umask; a registry an older version left world-writable is repaired or avoided, so later
`rig sim` / `rig record --mock` runs work."""

from __future__ import annotations

import os
import stat
import subprocess
import tempfile
from pathlib import Path

import pytest

from device.errors import DeviceError
from device.sim import registry
from tests.install.procs import rig_command, rig_env, sim_folders, stop, wait_until


def _mode(path: Path) -> int:
    return stat.S_IMODE(os.lstat(path).st_mode)


def _umask_000() -> None:
    os.umask(0)


def _modes_below(top: Path, leaf: Path) -> dict[str, int]:
    """Mode of every folder from below `top` down to `leaf` (included)."""
    out = {}
    for d in [leaf, *leaf.parents]:
        if d == top:
            break
        out[str(d.relative_to(top))] = _mode(d)
    return out


def test_umask_000_without_xdg_runtime_dir_keeps_sim_files_private(tmp_path) -> None:
    env = rig_env(tmp_path, XDG_RUNTIME_DIR=None)
    tmpdir = Path(env["TMPDIR"])
    tmpdir.chmod(0o1777)  # like /tmp; what is made inside must not inherit anything from it

    def run_sim() -> None:
        proc = subprocess.Popen(
            rig_command("sim", "--serial", "SIM-UMASK"),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=tmp_path,
            preexec_fn=_umask_000,
        )
        try:
            port = proc.stdout.readline().strip()
            assert port.startswith("/dev/"), port + proc.stderr.read()
            entries = list(tmpdir.rglob("SIM-UMASK.json"))
            assert len(entries) == 1, entries
            entry = entries[0]
            assert entry.parent.name == "sims"
            assert _mode(entry) == 0o600
            assert set(_modes_below(tmpdir, entry.parent).values()) == {0o700}
            (sim_dir,) = sim_folders(tmpdir)
            wait_until(lambda: list(sim_dir.rglob("*")), 10, "the simulator's files")
            for path in [sim_dir, *sim_dir.rglob("*")]:
                want = 0o700 if path.is_dir() else 0o600
                assert _mode(path) == want, f"{path}: {oct(_mode(path))}"
            out, err = proc.communicate("quit\n", timeout=30)
        finally:
            stop(proc)
        assert proc.returncode == 0, err
        assert "stopped" in out

    run_sim()
    # Later runs under the same conditions (an older version exited 2 here: platformdirs
    # refuses a world-writable runtime folder).
    run_sim()
    take = tmp_path / "take.mcap"
    done = subprocess.run(
        rig_command("record", "--mock", "-o", str(take), "--duration", "1"),
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        preexec_fn=_umask_000,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert take.stat().st_size > 0
    assert sim_folders(tmpdir) == []


@pytest.fixture
def private_tempdir(tmp_path, monkeypatch) -> Path:
    """tempfile's temp folder moved to tmp_path, no XDG_RUNTIME_DIR: the registry lands in it."""
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    return tmp_path


def test_registry_repairs_world_writable_folders_left_by_an_older_version(
    private_tempdir,
) -> None:
    first = registry.registry_dir()
    # What the old code made under umask 000: folders 0777, entries 0666.
    for d in (first, first.parent):  # .../tangible-rig/sims: the app's own folders
        d.chmod(0o777)
    assert registry.registry_dir() == first  # repaired in place
    assert _mode(first) == _mode(first.parent) == 0o700
    # The runtime folder itself world-writable too (platformdirs refuses it): still private.
    for d in [first, *first.parents]:
        if d == private_tempdir:
            break
        d.chmod(0o777)
    umask = os.umask(0)
    try:
        registry.register("SIM-OLD", "/dev/pts/999", "cdc", os.getpid())
    finally:
        os.umask(umask)
    path = registry.registry_dir()
    assert set(_modes_below(private_tempdir, path).values()) == {0o700}
    entry = path / "SIM-OLD.json"
    assert _mode(entry) == 0o600
    assert [e["serial"] for e in registry.list_registered()] == ["SIM-OLD"]
    registry.unregister("SIM-OLD")
    assert registry.list_registered() == []


@pytest.mark.skipif(os.geteuid() != 0, reason="making a folder of another user needs root")
def test_registry_avoids_or_refuses_folders_of_another_user(private_tempdir) -> None:
    first = registry.registry_dir()  # platformdirs' runtime folder (or our fallback)
    app = first.parent
    other = os.getuid() + 4242
    os.chown(app, other, other)  # planted by another user: never written into
    second = registry.registry_dir()
    assert second != first and not second.is_relative_to(app)
    registry.register("SIM-ELSEWHERE", None, "cdc", os.getpid())
    assert (second / "SIM-ELSEWHERE.json").is_file()
    os.chown(second.parent, other, other)  # and the fallback too: a clear error
    with pytest.raises(DeviceError, match="is not a folder of this user.*XDG_RUNTIME_DIR"):
        registry.registry_dir()
