"""The live pipeline: latest device sample -> calibrated, filtered angles -> mapping -> IK pins
-> forward kinematics -> bone palette, once per displayed frame, never blocking.

    driver, sim = open_device("mock")                 # or a port path, or "sim:SERIAL"
    live = LivePipeline(character, driver)
    frame = live.update()                             # call once per displayed frame
    renderer.upload(frame.palette)                    # (J, 4, 4) float32 (or frame.palette_dq)
    hud.show(frame.status.state, frame.status.device_rate_hz)

`update()` reads `driver.latest()` (a lock-free swap) and drains `driver.events` with
`get_nowait`; it does no I/O and no waiting. (One exception: a topology change that leaves a
mapping-file override unused, or that the file no longer fits, logs one warning line, once,
on the "rig.live" logger, which prints to stderr when logging is not configured.) FK, palette
and dual quaternions are written into preallocated buffers, overwritten by the next update:
`LiveFrame.copy()` keeps one.

- Mapping file: errors in the file itself (syntax, unknown key or bone, bad values) raise
  `ConfigError` naming the file, line and key when the pipeline is made; so does a file that
  does not fit the device connected then (e.g. 2 gains for a 1-axis module). If a later
  topology (a hot-plug) no longer fits it, the automatic mapping is used and the status
  warnings (and the log) say "mapping file ignored: ...".
- Topology change: the mapping is rebuilt (never patched), the calibration offsets re-read
  for the new channel layout, the filter reset. When modules were only unplugged (a limb or
  part of one), the remaining modules keep their bones (`Mapping(previous=...)`) and the
  bones the unplugged modules drove keep their last pose; `status.held_bones` lists them and
  the state says "streaming - holding last pose for N bones". Plugging them back in
  registers afresh and those bones follow the device again.
- Device unplugged: the whole pose is held; status "unplugged - holding last pose"; after the
  driver reconnects, "reconnecting" until a fresh sample arrives, then "streaming".
- Pins (`Pin`): an effector joint held at a model-space `target`, or `"floor"`: the joint may
  not go below its rest height. With `ground=True` (default) the character is first moved down
  or up so the lowest floor-pinned foot stands at its rest height (crouching on the puppet
  lowers the hips); any floor-pinned foot still below the floor, and every position pin, is
  then solved: chains of two (`chain_length=2`, no rotation) with the analytic two-bone
  solver (`rig.ik.solve_two_bone`), all such pins in one batched call when no chain lies
  under another (else one after the other); other pins with one `rig.ik.DLSSolver` (damped
  least squares), built once per pin layout and solved each frame. Moving a pin's target
  does not rebuild anything; changing its kind (joint, floor/position, rotation, chain
  length, pole, enabled) lays the pins out again. Defaults for a humanoid: both feet on the
  floor (enabled), both hands (disabled; enabling one without a target holds it where it is).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import weakref
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from rig.calibration import Calibration, apply_offsets
from rig.errors import ConfigError, RigError
from rig.filters import OneEuroFilter
from rig.ik import DLSSolver, IKTarget, solve_two_bone, solve_two_bone_chain
from rig.mapping import (
    Mapping,
    MappingOverrides,
    check_overrides,
    load_mapping_file,
)
from rig.skeleton import apply_limits, forward_kinematics
from rig.transforms import (
    dq_from_matrix,
)

__all__ = [
    "Pin",
    "LiveStatus",
    "LiveFrame",
    "LivePipeline",
    "open_device",
    "default_pins",
    "FLOOR",
]

_log = logging.getLogger("rig.live")
FLOOR = "floor"
STALL_S = 0.5  # no new sample for this long while connected: "stalled"
STATS_INTERVAL_NS = 250_000_000  # driver.stats() (percentiles) at most 4 times a second


@dataclass(frozen=True)
class Pin:
    """An IK effector: `joint` held at `target` (3,) model-space metres, or `"floor"` (the
    joint stays at or above its rest height), or None (held where it is when enabled).
    `rotation` (4,) optional model-space rotation for position pins (solved by DLS).
    `chain_length` joints above the effector move (2 = two-bone: hip+knee, shoulder+elbow)."""

    joint: str
    target: np.ndarray | str | None = FLOOR
    enabled: bool = True
    rotation: np.ndarray | None = None
    chain_length: int = 2
    pole: np.ndarray | None = None


@dataclass(frozen=True)
class LiveStatus:
    """What the HUD shows. state: "no device", "connecting", "streaming",
    "streaming - holding last pose for N bones", "stalled - holding last pose",
    "unplugged - holding last pose", "reconnecting", "failed: ..."."""

    connected: bool
    state: str
    device_rate_hz: float
    dropped: int
    crc_errors: int
    latency_p50_ms: float | None
    latency_p99_ms: float | None
    topology_generation: int | None
    num_modules: int
    held_bones: tuple[str, ...] = ()
    filter_enabled: bool = True
    sample_age_ms: float | None = None
    warnings: tuple[str, ...] = ()
    sensor_faults: int = 0  # channels of the last sample whose sensor reports a fault
    # Why no sample is being used while "connecting" or "stalled" (e.g. "412 samples ignored:
    # they do not fit topology #3 (31 channels)"); "" when there is nothing to explain.
    reason: str = ""


@dataclass(frozen=True, eq=False)
class LiveFrame:
    """One update's result. Arrays are the pipeline's buffers (valid until the next update).

    joint_world      (J, 4, 4) float64 model-space joint transforms
    palette          (J, 4, 4) float32 joint_world @ inverse_bind (skinning matrices)
    palette_dq       (J, 8) float32 the palette as unit dual quaternions (real xyzw, dual xyzw)
    local_rotations  (J, 4) float64 after mapping and IK
    root_translation (3,) float64 the root's local translation (moved by floor grounding)
    sample           the driver Sample used (None before the first)
    raw_angles       (C,) float64 radians as the device reported them (record these)
    filtered_angles  (C,) float64 radians after calibration offsets and the One Euro filter
    status           LiveStatus
    new_sample       True if this update consumed a sample not seen before
    """

    joint_world: np.ndarray
    palette: np.ndarray
    palette_dq: np.ndarray
    local_rotations: np.ndarray
    root_translation: np.ndarray
    sample: Any
    raw_angles: np.ndarray
    filtered_angles: np.ndarray
    status: LiveStatus
    new_sample: bool
    time_ns: int

    def copy(self) -> LiveFrame:
        """A frame whose arrays are private copies."""
        return replace(
            self,
            joint_world=self.joint_world.copy(),
            palette=self.palette.copy(),
            palette_dq=self.palette_dq.copy(),
            local_rotations=self.local_rotations.copy(),
            root_translation=self.root_translation.copy(),
            raw_angles=self.raw_angles.copy(),
            filtered_angles=self.filtered_angles.copy(),
        )


def default_pins(skeleton: Any) -> dict[str, Pin]:
    """Feet on the floor (enabled) and hands (disabled) for a humanoid, found by name:
    "l_foot"/"r_foot"/"l_hand"/"r_hand", or names containing foot/ankle and hand/wrist with
    a left/right marker. A joint is only pinned if it has a grandparent (a two-bone chain)."""
    from rig.mapping import _side, _tokens

    names = list(skeleton.names)
    out: dict[str, Pin] = {}

    def find(words: set[str], side: int) -> str | None:
        best = None
        for n in names:
            t = _tokens(n)
            if t & words and _side([n]) == side:
                j = names.index(n)
                p = int(skeleton.parents[j])
                if p >= 0 and int(skeleton.parents[p]) >= 0:
                    # prefer the first (upstream) match: "foot" before "toe"
                    best = best or n
        return best

    for side, prefix in ((1, "l"), (-1, "r")):
        foot = find({"foot", "ankle"}, side)
        if foot:
            out[f"{prefix}_foot"] = Pin(foot, FLOOR, True)
        hand = find({"hand", "wrist"}, side)
        if hand:
            out[f"{prefix}_hand"] = Pin(hand, None, False)
    return out


class _SampleStage:
    """Calibration offsets + One Euro filter at the device's rate, for one topology.

    Called by the driver's reader thread for every sample (`Driver.add_sample_listener`), so
    the filter sees 1 kHz input rather than one sample per displayed frame (less jitter for
    the same lag). The update thread never touches a stage's filter state: on a topology
    change, a reconnect or a new calibration it swaps in a new stage (one reference
    assignment); the reader publishes `result` = (sample, filtered (C,)) the same way."""

    def __init__(self, generation: int, offsets: np.ndarray, filt: OneEuroFilter) -> None:
        self.generation = generation
        self.channels = offsets.shape[0]
        self.offsets = offsets
        self.filter = filt
        self.result: tuple[Any, np.ndarray] | None = None
        self._last_us: int | None = None

    def __call__(self, sample: Any) -> None:
        if sample.topology_generation != self.generation or sample.angles.shape != (self.channels,):
            return
        calibrated = apply_offsets(sample.angles, self.offsets)
        t_us = int(sample.device_time_us)
        if self._last_us is not None and t_us < self._last_us:
            self.filter.reset()  # the device rebooted: its clock restarted
        self._last_us = t_us
        self.result = (sample, self.filter.step(calibrated, t_us * 1e-6).copy())


def _rotation_from_quat(q: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) -> rotation matrices written into `out` (N, 3, 3) (may be a
    view such as local[:, :3, :3]). R = (w^2 - v.v) I + 2 v v^T + 2 w [v]x."""
    v = q[:, :3]
    w = q[:, 3]
    np.multiply(v[:, :, None], v[:, None, :], out=out)
    out *= 2.0
    d = w * w - np.einsum("ij,ij->i", v, v)
    wv = 2.0 * w[:, None] * v
    out[:, 0, 0] += d
    out[:, 1, 1] += d
    out[:, 2, 2] += d
    out[:, 0, 1] -= wv[:, 2]
    out[:, 1, 0] += wv[:, 2]
    out[:, 0, 2] += wv[:, 1]
    out[:, 2, 0] -= wv[:, 1]
    out[:, 1, 2] -= wv[:, 0]
    out[:, 2, 1] += wv[:, 0]
    return out


def _quat_from_rotation(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) -> unit quaternions (N, 4) with w >= 0 (a new array).
    Shepperd's method: each row uses the candidate with the largest pivot, so 180 degree
    turns are exact; the same result as rig.transforms.quat_from_matrix for rotations."""
    n = r.shape[0]
    rt = r.transpose(0, 2, 1)
    sym = r + rt  # m_ij + m_ji
    asym = r - rt  # m_ij - m_ji
    d0, d1, d2 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    pivot = np.empty((n, 4))
    pivot[:, 0], pivot[:, 1], pivot[:, 2] = d0, d1, d2
    np.add(d0 + d1, d2, out=pivot[:, 3])
    tr = pivot[:, 3]
    c = np.empty((n, 4, 4))  # row k: candidate k (= 4 q_k q)
    c[:, 0, 0] = 1.0 + 2.0 * d0 - tr
    c[:, 0, 1] = c[:, 1, 0] = sym[:, 0, 1]
    c[:, 0, 2] = c[:, 2, 0] = sym[:, 0, 2]
    c[:, 1, 2] = c[:, 2, 1] = sym[:, 1, 2]
    c[:, 1, 1] = 1.0 + 2.0 * d1 - tr
    c[:, 2, 2] = 1.0 + 2.0 * d2 - tr
    c[:, 0, 3] = c[:, 3, 0] = asym[:, 2, 1]
    c[:, 1, 3] = c[:, 3, 1] = asym[:, 0, 2]
    c[:, 2, 3] = c[:, 3, 2] = asym[:, 1, 0]
    c[:, 3, 3] = 1.0 + tr
    q = c[np.arange(n), np.argmax(pivot, axis=1)]
    q *= (np.where(q[:, 3] < 0.0, -1.0, 1.0) / np.sqrt(np.einsum("ij,ij->i", q, q)))[:, None]
    return q


class _PoseFK:
    """Forward kinematics into preallocated buffers for one skeleton (the per-frame FK of
    the pipeline; same result as rig.skeleton.forward_kinematics for one pose).

    fk(local_rotations (J, 4) unit quaternions, local_translations (J, 3) metres, out
    (J, 4, 4)) -> out, model-space joint transforms. Rest scales are applied (R @ diag(s))."""

    def __init__(self, skeleton: Any) -> None:
        j = skeleton.num_joints
        parents = np.asarray(skeleton.parents)
        levels = skeleton.depth_levels
        self.roots = np.asarray(levels[0], dtype=np.intp)
        # per depth level: (joints, their parents, a product buffer); a level whose joints
        # are one contiguous run is written through a slice (no scatter)
        self.levels = []
        for idx in levels[1:]:
            idx = np.asarray(idx, dtype=np.intp)
            run = slice(int(idx[0]), int(idx[-1]) + 1) if np.all(np.diff(idx) == 1) else None
            self.levels.append((idx, run, parents[idx].astype(np.intp), np.empty((len(idx), 4, 4))))
        scales = np.asarray(skeleton.rest_scales, dtype=np.float64)
        self.scales = None if np.all(scales == 1.0) else scales[:, None, :]
        self.local = np.zeros((j, 4, 4))
        self.local[:, 3, 3] = 1.0

    def fk(self, q: np.ndarray, t: np.ndarray, out: np.ndarray) -> np.ndarray:
        local = self.local
        r = _rotation_from_quat(q, local[:, :3, :3])
        if self.scales is not None:
            r *= self.scales
        local[:, :3, 3] = t
        out[self.roots] = local[self.roots]
        for idx, run, par, buf in self.levels:
            if run is not None:
                np.matmul(out[par], local[run], out=out[run])
            else:
                np.matmul(out[par], local[idx], out=buf)
                out[idx] = buf
        return out


def _palette_dq(m: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Rigid matrices (J, 4, 4) (no scale) -> unit dual quaternions written into `out`
    (J, 8) (real xyzw with w >= 0, dual xyzw); rig.transforms.dq_from_matrix's result."""
    q = _quat_from_rotation(m[:, :3, :3])
    t = m[:, :3, 3]
    out[:, :4] = q
    v, w = q[:, :3], q[:, 3]
    # dual = 0.5 (t, 0) q = 0.5 (w t + t x v, -t.v)
    out[:, 4:7] = 0.5 * (w[:, None] * t + np.cross(t, v))
    out[:, 7] = -0.5 * np.einsum("ij,ij->i", t, v)
    return out


def _pin_kind(p: Pin) -> tuple:
    """What a pin's solver layout depends on (not its target position)."""
    kind = "floor" if isinstance(p.target, str) else ("none" if p.target is None else "pos")
    return (p.joint, p.enabled, kind, p.rotation is None, p.chain_length, p.pole is None)


class _PinPlan:
    """The enabled pins laid out for solving, built once per pin layout (`_pin_kind`).

    floor, floor_rest_y   (F,) joints of the floor pins and their rest heights (grounding)
    two_*                 the pins solved by batched two-bone IK (chain_length 2, no
                          rotation): tip/mid/root (N,) joints, rows (N, 4) = root's parent,
                          root, mid's parent, mid; goal (N, 3) and active (N,) buffers
    independent           no chain lies below another's root: all solved from one FK
    dls                   one prepared rig.ik.DLSSolver for the other pins (all at once)
    """

    def __init__(
        self, skeleton: Any, pins: dict[str, Pin], key: tuple, rest_world: np.ndarray
    ) -> None:
        sk = skeleton
        par = sk.parents
        self.pins = tuple(pins.values())
        self.names = tuple(pins)
        self.key = key
        self.rest_y = rest_world[:, 1, 3].copy()
        active = [(n, p) for n, p in pins.items() if p.enabled and p.target is not None]
        floor = [sk.index(p.joint) for _, p in active if isinstance(p.target, str)]
        self.floor = np.array(floor, dtype=np.intp)
        self.floor_rest_y = self.rest_y[self.floor]
        two = [(n, p) for n, p in active if p.chain_length == 2 and p.rotation is None]
        rest = [(n, p) for n, p in active if not (p.chain_length == 2 and p.rotation is None)]
        self.two_names = tuple(n for n, _ in two)
        tip = np.array([sk.index(p.joint) for _, p in two], dtype=np.intp)
        for _, p in two:
            j = sk.index(p.joint)
            if par[j] < 0 or par[par[j]] < 0:
                raise RigError(
                    f"pin on {p.joint!r}: a two-bone pin needs a parent and a grandparent joint"
                )
        mid = par[tip].astype(np.intp)
        root = par[mid].astype(np.intp)
        self.two_tip, self.two_mid, self.two_root = tip, mid, root
        self.two_root_has_parent = par[root] >= 0
        self.two_all_parented = bool(np.all(self.two_root_has_parent))
        self.two_rows = np.stack(
            [np.maximum(par[root], 0), root, par[mid], mid], axis=-1
        ).astype(np.intp).reshape(-1, 4)  # fmt: skip
        self.two_rest_y = self.rest_y[tip]
        self.two_goal = np.zeros((len(two), 3))
        self.two_active = np.zeros(len(two), dtype=bool)
        self.two_has_pole = any(p.pole is not None for _, p in two)
        self.two_limited = bool(np.any(sk.has_limits[root]) or np.any(sk.has_limits[mid]))
        self.independent = _independent(sk, tip.tolist())
        self.scaled = not bool(np.all(sk.rest_scales == 1.0))
        self.dls_names = tuple(n for n, _ in rest)
        self.dls_joints = tuple(sk.index(p.joint) for _, p in rest)
        self.dls = None
        if rest:
            targets = [
                IKTarget(j, position=np.zeros(3), rotation=p.rotation)
                for j, (_, p) in zip(self.dls_joints, rest, strict=True)
            ]
            self.dls = DLSSolver(sk, targets, [p.chain_length for _, p in rest])
        self.empty = not floor and not two and not rest


def _independent(skeleton: Any, tips: list[int]) -> bool:
    """True if no two-bone chain (tip, parent, grandparent) lies below another's root, so
    all can be solved at once from one FK."""
    sk = skeleton
    roots = [int(sk.parents[int(sk.parents[j])]) for j in tips]
    if min(roots, default=0) < 0:
        return False
    for a, tip in enumerate(tips):
        above = set(sk.chain(tip))
        for b, root in enumerate(roots):
            if a != b and root in above:
                return False
    return True


class LivePipeline:
    """Device samples -> posed skeleton and bone palette, one `update()` per displayed frame.

    character         a `rig.character.Character`
    driver            a `device.driver.Driver` (started), or None (the rest pose, "no device")
    mapping_overrides a `MappingOverrides`, a path to a mapping TOML file, or None
    filter_enabled    One Euro filtering of the channel angles (toggle_filter())
    calibration       a `Calibration`, a path, None for the user's stored one, False for none
    pins              effector name -> Pin; None for `default_pins(skeleton)`
    module_names      module id -> assembly name (mapping-file keys, names as tie-breakers);
                      taken from the simulator when `open_device` made one
    ground            floor pins move the character onto the floor (see the module doc)
    filter_rate       "device": filter every sample on the driver's reader thread (when the
                      driver has add_sample_listener); "frame": once per update
    poll_stats        refresh driver.stats() on a thread of its own (4 Hz); False: in update(),
                      when its now_ns has moved on by 0.25 s (a frame-exact replay passes take
                      time, so the numbers shown are the same in every run)
    """

    def __init__(
        self,
        character: Any,
        driver: Any = None,
        mapping_overrides: MappingOverrides | str | Path | None = None,
        filter_enabled: bool = True,
        calibration: Calibration | str | Path | None | bool = None,
        pins: dict[str, Pin] | None = None,
        module_names: dict[int, str] | None = None,
        ground: bool = True,
        min_cutoff: float | None = None,
        beta: float | None = None,
        filter_rate: str = "device",
        poll_stats: bool = True,
    ) -> None:
        self.character = character
        self.skeleton = sk = character.skeleton
        self.driver = driver
        if isinstance(mapping_overrides, str | Path):
            mapping_overrides = load_mapping_file(mapping_overrides)
        if mapping_overrides is not None:
            check_overrides(mapping_overrides, sk)  # bad bone names: an error right now
        self.overrides = mapping_overrides
        if calibration is None or calibration is True:
            calibration = Calibration.load()
        elif calibration is False:
            calibration = Calibration()
        elif isinstance(calibration, str | Path):
            calibration = Calibration.load(calibration)
        self.calibration: Calibration = calibration
        self.filter_enabled = filter_enabled
        self._filter_params = {
            k: v for k, v in (("min_cutoff", min_cutoff), ("beta", beta)) if v is not None
        }
        self.module_names = dict(module_names or {})
        self.ground = ground
        self.pins: dict[str, Pin] = default_pins(sk) if pins is None else dict(pins)
        for pin in self.pins.values():
            sk.index(pin.joint)  # RigError naming the joint if absent
        j = sk.num_joints
        self._root = int(np.flatnonzero(sk.parents < 0)[0])
        self._rest_world = forward_kinematics(sk, sk.rest_rotations)
        # buffers (the LiveFrame views them)
        self._local = np.array(sk.rest_rotations, dtype=np.float64)
        self._mapped = np.array(sk.rest_rotations, dtype=np.float64)  # before IK
        self._translations = np.array(sk.rest_translations, dtype=np.float64)
        self._world = self._rest_world.copy()
        self._palette = np.zeros((j, 4, 4), dtype=np.float32)
        self._palette_dq = np.zeros((j, 8), dtype=np.float32)
        self._palette64 = np.zeros((j, 4, 4))
        self._palette_dq64 = np.zeros((j, 8))
        self._inverse_bind = np.asarray(sk.inverse_bind, dtype=np.float64)
        self._fk = _PoseFK(sk)
        # a rigid palette (no scale anywhere) takes the buffered dual quaternion conversion
        rigid = bool(np.all(sk.rest_scales == 1.0)) and np.allclose(
            np.linalg.norm(self._inverse_bind[:, :3, :3], axis=-2), 1.0, atol=1e-6
        )
        self._rigid_palette = rigid
        self._raw = np.zeros(0)
        self._filtered = np.zeros(0)
        self._offsets = np.zeros(0)
        self._calibrated = np.zeros(0)
        self.mapping: Mapping | None = None
        self._filter: OneEuroFilter | None = None
        self._topology = None
        self._held: set[int] = set()
        self._last_sample = None
        self._last_seq_key: tuple | None = None
        self._last_device_us: int | None = None
        self._last_new_ns: int | None = None
        self._link = "no device" if driver is None else "connecting"
        self._had_sample = False
        self._faults = 0
        # the driver's stale / malformed counters when the last sample was used (the reason
        # shown while connecting or stalled counts only what was ignored since)
        self._stale_at_sample = 0
        self._malformed_at_sample = 0
        self._stats = None
        self._stats_ns = 0
        self._closed = False
        self._poller: threading.Thread | None = None
        self._updated = threading.Event()  # set after each update (for the poller)
        if poll_stats and driver is not None and callable(getattr(driver, "stats", None)):
            self._poller = threading.Thread(
                target=_poll_stats, args=(weakref.ref(self),), name="rig-live-stats", daemon=True
            )
            self._poller.start()
        self._dirty = True
        self._frame: LiveFrame | None = None
        self._plan: _PinPlan | None = None
        self._warnings: tuple[str, ...] = ()
        self._mapping_warnings: tuple[str, ...] = ()
        if filter_rate not in ("device", "frame"):
            raise RigError(f"filter_rate must be 'device' or 'frame', not {filter_rate!r}")
        self._stage: _SampleStage | None = None
        self._listening = filter_rate == "device" and callable(
            getattr(driver, "add_sample_listener", None)
        )
        self._listener = self._on_sample  # one bound method object, to remove it again
        pause = getattr(driver, "pause_decoding", None)
        resume = getattr(driver, "resume_decoding", None)
        self._pause_reader = (
            (pause, resume) if callable(pause) and callable(resume) else (None, None)
        )
        self._pin_plan()  # a pin that cannot be solved (no chain above its joint): RigError now
        self._logged: set[str] = set()
        topology = getattr(driver, "topology", None) if driver is not None else None
        if topology is not None:
            # a mapping file that does not fit the device plugged in now is an error now
            # (ConfigError naming the file and key), not a silent fallback
            self._rebuild(topology, strict=True)
        if self._listening:
            driver.add_sample_listener(self._listener)
        self._update_palette()

    def close(self) -> None:
        """Stop listening to the driver (the driver itself is the caller's to stop)."""
        self._closed = True
        if self._listening:
            remove = getattr(self.driver, "remove_sample_listener", None)
            if callable(remove):
                remove(self._listener)
            self._listening = False

    def _on_sample(self, sample: Any) -> None:
        """Reader thread: hand the sample to the current stage (see _SampleStage)."""
        stage = self._stage
        if stage is not None:
            stage(sample)

    # -- controls ----------------------------------------------------------------------------

    def toggle_filter(self) -> bool:
        """Switch the One Euro filter on/off; returns the new state."""
        self.filter_enabled = not self.filter_enabled
        if self._filter is not None:
            self._filter.enabled = self.filter_enabled
        self._dirty = True
        return self.filter_enabled

    def toggle_pin(self, name: str) -> bool:
        """Enable/disable pin `name`; returns its new state. Enabling a pin without a target
        holds its joint where it is now."""
        pin = self._pin(name)
        enabled = not pin.enabled
        target = pin.target
        if enabled and target is None:
            target = self._world[self.skeleton.index(pin.joint), :3, 3].copy()
        self.pins[name] = replace(pin, enabled=enabled, target=target)
        self._dirty = True
        return enabled

    def set_pin_target(
        self, name: str, position: Any, rotation: Any = None, enabled: bool = True
    ) -> None:
        """Move pin `name`'s target to `position` (3,) model-space metres (or "floor")."""
        pin = self._pin(name)
        if not (isinstance(position, str) and position == FLOOR):
            position = np.array(position, dtype=np.float64).reshape(3)
        rot = None if rotation is None else np.array(rotation, dtype=np.float64).reshape(4)
        self.pins[name] = replace(pin, target=position, rotation=rot, enabled=enabled)
        self._dirty = True

    def add_pin(self, name: str, pin: Pin) -> None:
        """Add or replace pin `name` (RigError if its joint or chain does not exist)."""
        self.skeleton.index(pin.joint)
        pins = {**self.pins, name: pin}
        # lay the pins out now, so a pin that cannot be solved is an error here, not later
        plan = _PinPlan(self.skeleton, pins, tuple(_pin_kind(p) for p in pins.values()),
                        self._rest_world)  # fmt: skip
        self.pins[name] = pin
        self._plan = plan
        self._dirty = True

    def _pin(self, name: str) -> Pin:
        try:
            return self.pins[name]
        except KeyError:
            raise RigError(f"no pin {name!r}; pins: {', '.join(self.pins) or '(none)'}") from None

    def calibrate(
        self, samples: int = 30, timeout_s: float = 3.0, save: bool = True
    ) -> Path | None:
        """Capture the rest pose now (the puppet held in the character's rest pose), merge it
        into the calibration, save it (unless save=False) and apply it. Blocks while capturing
        (`samples` distinct samples); returns the file written."""
        from rig.calibration import capture_angles

        if self.driver is None:
            raise RigError("calibrate: no device is connected")
        topology, mean = capture_angles(self.driver, samples=samples, timeout_s=timeout_s)
        new = Calibration.from_angles(topology, mean, character=self.character.name)
        self.calibration = self.calibration.merged(new)
        path = self.calibration.save() if save else None
        if self._topology is not None:
            self._offsets = self.calibration.channel_offsets(self._topology)
            self._warnings = (
                *self._mapping_warnings,
                *self.calibration.mismatched(self._topology),
            )
        self._reset_filter()
        self._dirty = True
        return path

    # -- the per-frame step ------------------------------------------------------------------

    def update(self, now_ns: int | None = None) -> LiveFrame:
        """One frame: never blocks, no I/O. Returns the LiveFrame (buffers reused)."""
        # The driver's reader leaves samples arriving during this update undecoded until it
        # returns (Driver.pause_decoding): else each GIL release inside numpy hands it the
        # GIL for its per-sample work, and the wall time of the update doubles at the p99.
        pause, resume = self._pause_reader
        if pause is not None:
            pause()
        try:
            return self._update(now_ns)
        finally:
            if resume is not None:
                resume()
            self._updated.set()  # the stats poller runs now, between updates

    def _update(self, now_ns: int | None) -> LiveFrame:
        now = time.monotonic_ns() if now_ns is None else int(now_ns)
        driver = self.driver
        new_sample = False
        if driver is not None:
            self._drain_events(driver)
            topology = driver.topology
            if topology is not None and topology is not self._topology:
                self._rebuild(topology)
            stage = self._stage
            if stage is not None:
                result = stage.result
                if result is not None and result[0] is not self._last_sample:
                    self._consume_filtered(result[0], result[1])
                    new_sample = True
                    self._last_new_ns = now
            sample = None if self._listening else driver.latest()
            if sample is not None and self.mapping is not None:
                key = (sample.sequence, sample.device_time_us, sample.host_time_ns)
                if key != self._last_seq_key:
                    self._last_seq_key = key
                    if (
                        sample.topology_generation == self.mapping.generation
                        and sample.angles.shape == self._raw.shape
                    ):
                        self._consume(sample)
                        new_sample = True
                        self._last_new_ns = now
        if new_sample or self._dirty:
            self._pose()
            self._dirty = False
        status = self._status(now)
        self._frame = LiveFrame(
            joint_world=self._world,
            palette=self._palette,
            palette_dq=self._palette_dq,
            local_rotations=self._local,
            root_translation=self._translations[self._root],
            sample=self._last_sample,
            raw_angles=self._raw,
            filtered_angles=self._filtered,
            status=status,
            new_sample=new_sample,
            time_ns=now,
        )
        return self._frame

    @property
    def filter(self) -> OneEuroFilter | None:
        """The One Euro filter of the current topology (its min_cutoff, beta, d_cutoff,
        enabled), or None before the first topology."""
        return self._filter

    @property
    def frame(self) -> LiveFrame | None:
        """The last frame `update` returned."""
        return self._frame

    def _drain_events(self, driver: Any) -> None:
        events = getattr(driver, "events", None)
        if events is None:
            return
        while True:
            try:
                ev = events.get_nowait()
            except queue.Empty:
                return
            kind = type(ev).__name__
            if kind == "Disconnected":
                self._link = "unplugged"
            elif kind in ("Reconnected", "Connected"):
                if self._link == "unplugged":
                    self._link = "reconnecting"
                    self._reset_filter()
            # TopologyChanged: picked up from driver.topology (the one current right now)

    def _reset_filter(self) -> None:
        """Forget the filter history (reconnect, new calibration)."""
        self._last_device_us = None
        if self._topology is None:
            return
        if self._listening:
            self._new_stage()
        elif self._filter is not None:
            self._filter.reset()

    def _new_stage(self) -> None:
        self._filter = OneEuroFilter(
            self._topology.channel_count, enabled=self.filter_enabled, **self._filter_params
        )
        if self._listening:
            self._stage = _SampleStage(int(self._topology.generation), self._offsets, self._filter)

    def _rebuild(self, topology: Any, strict: bool = False) -> None:
        """A new topology: new mapping, calibration offsets and filter; bones no longer driven
        hold their last pose. strict: a mapping file that does not fit raises ConfigError
        (else the automatic mapping is used and a warning logged once)."""
        old_driven = self.mapping.driven_bones if self.mapping is not None else None
        try:
            mapping = Mapping(
                topology, self.skeleton, self.overrides, self.module_names, previous=self.mapping
            )
            warnings = mapping.warnings
        except ConfigError as exc:
            if strict:
                raise
            # a file that does not fit a topology plugged in later (e.g. 2 gains for a module
            # now 1-axis): keep the puppet working with the automatic mapping and say why
            mapping = Mapping(topology, self.skeleton, None, self.module_names)
            warnings = (f"mapping file ignored: {exc}", *mapping.warnings)
        c = topology.channel_count
        self.mapping = mapping
        self._topology = topology
        self._offsets = self.calibration.channel_offsets(topology)
        self._new_stage()
        self._raw = np.zeros(c)
        self._filtered = np.zeros(c)
        self._calibrated = np.zeros(c)
        self._last_device_us = None
        self._mapping_warnings = tuple(warnings)
        self._warnings = (*warnings, *self.calibration.mismatched(topology))
        for w in self._warnings:
            if w not in self._logged:
                # once per distinct warning, on a topology change only (never per frame)
                self._logged.add(w)
                _log.warning("warning: %s", w)
        if old_driven is not None:
            lost = np.flatnonzero(old_driven & ~mapping.driven_bones)
            self._held |= {int(j) for j in lost}
        self._held -= {int(j) for j in np.flatnonzero(mapping.driven_bones)}
        self._dirty = True

    def _note_sample(self, sample: Any) -> None:
        """Bookkeeping of every consumed sample: link state, faults, raw angles."""
        self._last_sample = sample
        # not from "unplugged": a sample read just before the cable came out is no reconnect
        if self._link in ("connecting", "reconnecting"):
            self._link = "streaming"
        self._had_sample = True
        self._faults = int(np.count_nonzero(sample.faults))
        self._raw[:] = sample.angles

    def _consume_filtered(self, sample: Any, filtered: np.ndarray) -> None:
        """A sample the reader thread already calibrated and filtered."""
        self._note_sample(sample)
        self._filtered[:] = filtered
        self.mapping.apply(self._filtered, self._mapped)

    def _consume(self, sample: Any) -> None:
        self._note_sample(sample)
        apply_offsets(self._raw, self._offsets, out=self._calibrated)
        t_us = int(sample.device_time_us)
        if self._last_device_us is not None and t_us < self._last_device_us:
            self._filter.reset()  # the device rebooted: its clock restarted
        self._last_device_us = t_us
        self._filtered[:] = self._filter.step(self._calibrated, t_us * 1e-6)
        self.mapping.apply(self._filtered, self._mapped)

    def _pose(self) -> None:
        """Mapped local rotations -> pins -> FK -> palette."""
        sk = self.skeleton
        local = self._local
        local[:] = self._mapped
        self._translations[self._root] = sk.rest_translations[self._root]
        plan = self._pin_plan()
        if plan.empty:
            self._fk.fk(local, self._translations, self._world)
        else:
            self._solve_pins(plan)
        self._update_palette()

    def _pin_plan(self) -> _PinPlan:
        """The solver layout of the enabled pins, rebuilt only when a pin's kind changes
        (joint, floor/position, rotation, chain length, pole, enabled), not its target."""
        pins = tuple(self.pins.values())
        plan = self._plan
        if plan is not None and len(pins) == len(plan.pins):
            for x, y in zip(pins, plan.pins, strict=True):
                if x is not y:
                    break
            else:
                return plan
        key = tuple(_pin_kind(p) for p in pins)
        if plan is not None and key == plan.key:
            plan.pins = pins  # same layout, new targets: read every frame
            plan.names = tuple(self.pins)
            return plan
        self._plan = plan = _PinPlan(self.skeleton, dict(self.pins), key, self._rest_world)
        return plan

    def _solve_pins(self, plan: _PinPlan) -> None:
        sk = self.skeleton
        local = self._local
        t = self._translations
        # FK straight into the output buffer (read before IK changes the pose, then redone)
        world = self._fk.fk(local, t, self._world)
        if plan.floor.size and self.ground:
            # stand the lowest floor-pinned joint on its rest height
            dy = float(np.min(world[plan.floor, 1, 3] - plan.floor_rest_y))
            if dy != 0.0:
                # the root's local translation is in model space unless it has a parent
                t[self._root, 1] -= dy
                world[:, 1, 3] -= dy
        pins = self.pins
        if plan.two_tip.size:
            # targets (N, 3): floor pins below the floor go straight up onto it
            goal = plan.two_goal
            tip_pos = world[plan.two_tip, :3, 3]
            active = plan.two_active
            for k, name in enumerate(plan.two_names):
                target = pins[name].target
                if isinstance(target, str):
                    y = plan.two_rest_y[k]
                    active[k] = tip_pos[k, 1] < y - 1e-9
                    goal[k, 0], goal[k, 1], goal[k, 2] = tip_pos[k, 0], y, tip_pos[k, 2]
                else:
                    active[k] = True
                    goal[k] = target
            if active.any():
                if plan.independent:
                    self._two_bone_batch(world, plan, active)
                else:
                    for k in np.flatnonzero(active):
                        res = solve_two_bone_chain(
                            sk, local, t, tip_joint=int(plan.two_tip[k]), target=goal[k],
                            pole=pins[plan.two_names[k]].pole,
                        )  # fmt: skip
                        local[:] = res.local_rotations
                self._fk.fk(local, t, world)
        if plan.dls is not None:
            targets = []
            for j, name in zip(plan.dls_joints, plan.dls_names, strict=True):
                p = pins[name]
                if isinstance(p.target, str):
                    # a floor pin moves only when below the floor (else its goal is where it is)
                    pos = world[j, :3, 3]
                    goal = np.array([pos[0], max(pos[1], plan.rest_y[j]), pos[2]])
                else:
                    goal = p.target
                targets.append(IKTarget(j, position=goal, rotation=p.rotation))
            res = plan.dls.solve(local, t, targets=targets, iterations=30)
            local[:] = res.local_rotations
            self._fk.fk(local, t, world)

    def _two_bone_batch(self, world: np.ndarray, plan: _PinPlan, active: np.ndarray) -> None:
        """Analytic two-bone IK (rig.ik.solve_two_bone) for the active chains of `plan` at
        once, from one FK `world` (J, 4, 4)."""
        sel = np.flatnonzero(active)
        tip, mid, root = plan.two_tip[sel], plan.two_mid[sel], plan.two_root[sel]
        pole = None
        if plan.two_has_pole:
            pins = self.pins
            # a pin without a pole keeps its bend plane: pole at its current mid joint
            pole = world[mid, :3, 3].copy()
            for r, k in enumerate(sel):
                p = pins[plan.two_names[k]].pole
                if p is not None:
                    pole[r] = p
        sol = solve_two_bone(
            world[root, :3, 3], world[mid, :3, 3], world[tip, :3, 3], plan.two_goal[sel], pole
        )
        # world rotations (n, 4, 3, 3) of (root's parent, root, mid's parent, mid) per chain
        w = world[plan.two_rows[sel].reshape(-1), :3, :3]
        if plan.scaled:
            w = w / np.linalg.norm(w, axis=-2)[:, None, :]
        w = w.reshape(-1, 4, 3, 3)
        if not plan.two_all_parented:
            w[~plan.two_root_has_parent[sel], 0] = np.eye(3)
        n = len(sel)
        deltas = _rotation_from_quat(
            np.concatenate([sol.root_delta, sol.mid_delta]), np.empty((2 * n, 3, 3))
        )
        d_root, d_mid = deltas[:n], deltas[n:]
        # new world(root) = D_root W_root = P R_root'  ->  R_root' = P^T D_root W_root; the
        # mid joint's parent moved rigidly with the root: R_mid' = (D_root W_mp)^T D_mid W_mid
        new_local = np.empty((2 * n, 3, 3))
        np.matmul(w[:, 0].transpose(0, 2, 1), d_root @ w[:, 1], out=new_local[:n])
        np.matmul((d_root @ w[:, 2]).transpose(0, 2, 1), d_mid @ w[:, 3], out=new_local[n:])
        q = _quat_from_rotation(new_local)
        local = self._local
        local[root] = q[:n]
        local[mid] = q[n:]
        if plan.two_limited:
            local[:] = apply_limits(self.skeleton, local)

    def _update_palette(self) -> None:
        np.matmul(self._world, self._inverse_bind, out=self._palette64)
        self._palette[:] = self._palette64
        if self._rigid_palette:
            _palette_dq(self._palette64, self._palette_dq64)
            self._palette_dq[:] = self._palette_dq64
        else:
            self._palette_dq[:] = dq_from_matrix(self._palette64)

    def _status(self, now: int) -> LiveStatus:
        driver = self.driver
        topo = self._topology
        if driver is None:
            return LiveStatus(
                False, "no device", 0.0, 0, 0, None, None, None, 0,
                filter_enabled=self.filter_enabled,
            )  # fmt: skip
        if self._stats_ns == 0 or (
            # (also when now went back: a replay's take-time clock after a backward seek)
            self._poller is None and not 0 <= now - self._stats_ns < STATS_INTERVAL_NS
        ):
            # the first frame reads them here; then the poller thread refreshes them, so
            # their percentiles never land in an update (a ~0.2 ms spike every 15th frame)
            self._stats = _driver_stats(driver)
            self._stats_ns = now
        st = self._stats
        connected = bool(getattr(driver, "connected", self._link == "streaming"))
        age = None
        if self._last_new_ns is not None:
            age = (now - self._last_new_ns) / 1e6
        error = getattr(driver, "error", None)
        link = self._link
        reason = ""
        if error is not None and not connected:
            state = f"failed: {error}"
        elif link == "unplugged" or (self._had_sample and not connected):
            # (the events may have been drained by another reader: trust `connected` too)
            state = "unplugged - holding last pose"
        elif link == "reconnecting":
            state = "reconnecting"
        elif not self._had_sample:
            state = "connecting"
            reason = self._idle_reason(st, connected)
        elif age is not None and age > STALL_S * 1000:
            state = "stalled - holding last pose"
            reason = self._idle_reason(st, connected)
        elif self._held:
            state = f"streaming - holding last pose for {len(self._held)} bones"
        else:
            state = "streaming"
        if st is not None and state.startswith("streaming"):
            # samples are used: what the driver ignored up to now needs no explaining later
            self._stale_at_sample = int(getattr(st, "stale", 0) or 0)
            self._malformed_at_sample = int(getattr(st, "malformed", 0) or 0)
        held = tuple(self.skeleton.names[j] for j in sorted(self._held))
        return LiveStatus(
            connected=connected,
            state=state,
            device_rate_hz=float(st.rate_hz) if st is not None else 0.0,
            dropped=int(st.dropped) if st is not None else 0,
            crc_errors=int(st.crc_errors) if st is not None else 0,
            latency_p50_ms=st.latency_p50_ms if st is not None else None,
            latency_p99_ms=st.latency_p99_ms if st is not None else None,
            topology_generation=None if topo is None else int(topo.generation),
            num_modules=0 if topo is None else len(topo.modules),
            held_bones=held,
            filter_enabled=self.filter_enabled,
            sample_age_ms=age,
            warnings=self._warnings,
            sensor_faults=self._faults,
            reason=reason,
        )

    def _idle_reason(self, st: Any, connected: bool) -> str:
        """Why no sample reaches the pose, from the driver's counters (LinkStats): samples it
        ignored because their topology generation or channel count is not the topology's
        (`stale`, with the header of the last one: `stale_generation`, `stale_channels`), or
        frames it could not decode (`malformed`), since the last sample used."""
        if st is None or not connected:
            return ""
        stale = int(getattr(st, "stale", 0) or 0) - self._stale_at_sample
        malformed = int(getattr(st, "malformed", 0) or 0) - self._malformed_at_sample
        topo = self._topology
        if stale > 0:
            gen = getattr(st, "stale_generation", None)
            channels = getattr(st, "stale_channels", None)
            if topo is None:
                what = "there is no complete topology yet"
            elif channels is not None and channels != topo.channel_count:
                what = f"they have {channels} channels, topology #{topo.generation} has "
                what += f"{topo.channel_count}"
            elif gen is not None and gen != topo.generation:
                what = f"they are for topology #{gen}, not #{topo.generation}"
            else:
                what = f"they do not fit topology #{topo.generation} ({topo.channel_count} "
                what += "channels)"
            return f"{stale} samples ignored: {what}"
        if malformed > 0:
            return f"{malformed} frames could not be decoded (malformed), no sample used"
        return ""

    # -- convenience -------------------------------------------------------------------------

    @classmethod
    def for_mock(
        cls, character: Any = None, motion: str = "wave", **kwargs: Any
    ) -> tuple[LivePipeline, Any, Any]:
        """A pipeline on the simulated humanoid: returns (pipeline, driver, sim); stop both
        (`driver.stop()`, `sim.close()`) when done, or use `close_device(driver, sim)`."""
        if character is None:
            from rig.formats import default_character

            character = default_character()
        driver, sim = open_device("mock", motion=motion)
        names = kwargs.pop("module_names", None) or sim_module_names(sim)
        return cls(character, driver, module_names=names, **kwargs), driver, sim


def _driver_stats(driver: Any) -> Any:
    try:
        return driver.stats()
    except Exception:  # noqa: BLE001 - a driver without stats still shows a pose
        return None


def _poll_stats(pipeline_ref: weakref.ref) -> None:
    """Refresh `pipeline._stats` every STATS_INTERVAL_NS until the pipeline is closed or
    gone (holds no reference to it between polls). One reference assignment publishes.
    Each poll waits for the end of an update (up to 0.1 s), so that driver.stats() (its
    percentiles release and retake the GIL several times) runs between frames' updates."""
    while True:
        time.sleep(STATS_INTERVAL_NS / 1e9)
        live = pipeline_ref()
        if live is None or live._closed:
            return
        updated = live._updated
        del live
        updated.clear()
        updated.wait(0.1)
        live = pipeline_ref()
        if live is None or live._closed:
            return
        live._stats = _driver_stats(live.driver)
        live._stats_ns = time.monotonic_ns()
        del live


def sim_module_names(sim: Any) -> dict[int, str]:
    """module id -> assembly name of a SimulatedArmature (empty if it does not say)."""
    if sim is None:
        return {}
    for attr in ("module_names", "names"):
        v = getattr(sim, attr, None)
        if callable(v):
            v = v()
        if isinstance(v, dict) and v:
            k0 = next(iter(v))
            if isinstance(k0, int):
                return dict(v)
            return {int(i): str(n) for n, i in v.items()}
    assembly = getattr(sim, "assembly", None)
    mods = getattr(assembly, "modules", None) if assembly is not None else None
    if isinstance(assembly, dict):
        mods = assembly.get("modules")
    out: dict[int, str] = {}
    for m in mods or []:
        mid = (
            m.get("id", m.get("module_id"))
            if isinstance(m, dict)
            else getattr(m, "module_id", None)
        )
        name = m.get("name") if isinstance(m, dict) else getattr(m, "name", None)
        if mid is not None and name:
            out[int(mid, 0) if isinstance(mid, str) else int(mid)] = str(name)
    return out


def open_device(
    spec: str, motion: str | None = "wave", rate_hz: int = 1000, **sim_kwargs: Any
) -> tuple[Any, Any]:
    """Open an armature the way every command does: returns (started Driver, sim or None).

    spec: "mock" (the simulated humanoid running the real firmware under MicroPython, with
    `motion`, behind a pty), a port path ("/dev/ttyACM0", "COM3"), "hid:SERIAL",
    "serial:SERIAL" or "sim:SERIAL" (an already running `rig sim`). Stop with
    `close_device(driver, sim)`."""
    from device.driver import Driver

    if spec == "mock":
        from device.errors import PortNotFoundError
        from device.sim import SimulatedArmature
        from device.transport import SerialTransport

        kwargs = dict(sim_kwargs)
        if motion is not None:
            kwargs["motion"] = motion
        kwargs.setdefault("register", False)  # private to this process; `rig sim` lists itself
        sim = SimulatedArmature(assembly="humanoid", **kwargs)
        sim.start()

        def transport() -> SerialTransport:
            # the pty path changes on every replug: ask the simulator each time
            port = sim.port
            if port is None:
                raise PortNotFoundError(f"simulated armature {sim.serial_number} is unplugged")
            return SerialTransport(port, serial_number=sim.serial_number)

        try:
            driver = Driver(transport, rate_hz=rate_hz).start()
        except BaseException:
            close_device(None, sim)
            raise
        return driver, sim
    return Driver(spec, rate_hz=rate_hz).start(), None


def close_device(driver: Any, sim: Any) -> None:
    """Stop a driver and a simulator from `open_device` (either may be None)."""
    if driver is not None:
        driver.stop()
    if sim is not None:
        for name in ("close", "stop"):
            fn = getattr(sim, name, None)
            if callable(fn):
                fn()
                break
