"""The viewer on the simulated armature (the real firmware under MicroPython): unplug, replug
and hot plug during an offscreen run, through `rig view --mock --mock-events`'s own code."""

from __future__ import annotations

import time
from argparse import Namespace

import numpy as np

from rig.commands import view as view_command
from rig.live import LinkState
from rig.view.app import ViewOptions
from rig.view.offscreen import run_offscreen

UNPLUGGED = LinkState.UNPLUGGED
UNPLUGGED_TEXT = "unplugged - holding last pose"  # what the HUD says


def test_unplug_replug_and_hot_plug_during_an_offscreen_mock_run(gl):
    from rig.formats import default_character

    character = default_character()
    args = Namespace(
        mapping=None,
        no_filter=False,
        offscreen=True,
        mock_events=view_command._events(
            "0.8:unplug,2.0:replug,3.6:detach:l_elbow,4.8:attach:l_elbow"
        ),
    )
    pipeline, play_events, cleanup = view_command._device_source(character, "mock", args)
    records = []  # (state, modules, palette, HUD lines) of each frame drawn so far

    def on_frame(i: int, viewer) -> None:
        play_events(i, viewer)
        frame = viewer.frame
        if frame is not None:
            lines = [text for text, _ in viewer.status_lines()]
            records.append(
                (frame.status.link_state, frame.status.num_modules, frame.palette.copy(), lines)
            )
        # Done once the arm is back and has streamed a while (a loaded machine boots the
        # firmware slower: no fixed end time).
        modules = [r[1] for r in records]
        if 18 in modules and modules[-15:] == [21] * 15 and modules.index(18) < len(modules) - 15:
            viewer.quit_requested = True

    try:
        stats = run_offscreen(
            character,
            pipeline,
            ViewOptions(size=(320, 180), exit_after=40.0, fps=30),
            ctx=gl,
            on_frame=on_frame,
        )
    finally:
        for fn in reversed(cleanup):
            fn()

    states = [state for state, _ in stats["states"]]  # LinkState values
    assert UNPLUGGED in states, states
    assert LinkState.STREAMING in states[: states.index(UNPLUGGED)], states
    assert LinkState.STREAMING in states[states.index(UNPLUGGED) + 1 :], "the stream came back"
    assert stats["state"] in (LinkState.STREAMING, LinkState.HOLDING) and stats["connected"]

    # while unplugged the pose is held, and the HUD says so
    held = [r for r in records if r[0] == UNPLUGGED]
    assert len(held) >= 5
    for r in held[1:]:
        np.testing.assert_array_equal(r[2], held[0][2])
    assert any(f"device: {UNPLUGGED_TEXT}" in r[3] for r in held)

    # after the replug the pose moves again (the simulated motion resumes)
    last_held = max(i for i, r in enumerate(records) if r[0] == UNPLUGGED)
    after = [r for r in records[last_held + 1 :] if r[0] is LinkState.STREAMING][:30]
    assert len(after) >= 10
    assert any(not np.array_equal(a[2], b[2]) for a, b in zip(after, after[1:], strict=False))

    # hot plug: the left arm below the shoulder went away (3 modules) and came back
    modules = [r[1] for r in records]
    assert 18 in modules and modules[-1] == 21
    first_18 = modules.index(18)
    assert 21 in modules[first_18:]
    assert any("modules 18" in line for r in records for line in r[3])


def test_unknown_mock_event_is_a_clear_error(tmp_path):
    import pytest

    from rig.errors import RigError

    args = Namespace(
        mapping=None, no_filter=False, offscreen=True, mock_events=[(1.0, "explode", [])]
    )
    from rig.formats import default_character

    with pytest.raises(RigError, match="unknown action 'explode'"):
        view_command._device_source(default_character(), "mock", args)
    time.sleep(0)  # the simulator was closed by _device_source (no process left behind)
