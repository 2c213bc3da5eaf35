"""The module tree of an armature (PROTOCOL.md section 5), built once per topology generation.

A `Topology` is immutable: built from one TOPOLOGY_BEGIN, its MODULE messages and
TOPOLOGY_END by `TopologyAssembler`, validated, and then only read. The per-channel
calibration arrays used by `counts_to_radians` are precomputed at construction.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from device.errors import ProtocolError, TopologyError
from device.messages import (
    AXIS_NAMES,
    KIND_LAYOUT,
    MAX_CHANNELS,
    MAX_MODULES,
    ModuleInfo,
    ModuleKind,
    TopologyBegin,
    TopologyEnd,
    decode_message,
)

HUB_PARENT_PORT = 0xFF


@dataclass(frozen=True)
class Axis:
    """One encoder channel: rotation axis in the module frame (0 X, 1 Y, 2 Z) and calibration."""

    axis: int
    resolution_bits: int
    zero_counts: int
    polarity: int

    @property
    def name(self) -> str:
        return AXIS_NAMES[self.axis]


@dataclass(frozen=True)
class Port:
    """A child port: `rotation` unit quaternion (x, y, z, w), `offset` (x, y, z) metres."""

    rotation: tuple[float, float, float, float]
    offset: tuple[float, float, float]


@dataclass(frozen=True)
class Module:
    index: int
    module_id: int
    kind: ModuleKind
    parent_id: int
    parent_port: int
    axes: tuple[Axis, ...]
    ports: tuple[Port, ...]
    channel_offset: int

    @property
    def channel_count(self) -> int:
        return len(self.axes)

    @property
    def is_hub(self) -> bool:
        return self.parent_id == 0


def _port_from_wire(rotation_q14: tuple[int, ...], offset_mm: tuple[int, ...]) -> Port:
    q = [v / 16384.0 for v in rotation_q14]
    norm = math.sqrt(sum(v * v for v in q))
    if norm < 0.5:
        raise TopologyError(f"port rotation {tuple(rotation_q14)} (Q14) is not a unit quaternion")
    return Port(
        tuple(v / norm for v in q),  # type: ignore[arg-type]
        tuple(v / 1000.0 for v in offset_mm),  # type: ignore[arg-type]
    )


def _ports_from_wire(m: ModuleInfo) -> tuple[Port, ...]:
    try:
        return tuple(_port_from_wire(p.rotation_q14, p.offset_mm) for p in m.ports)
    except TopologyError as exc:  # name the module: the user has to find it on the armature
        raise TopologyError(f"module {m.index} (id 0x{m.module_id:08X}): {exc}") from None


@dataclass(frozen=True, eq=False)
class Topology:
    """The validated module tree of one generation; modules in index (depth-first) order."""

    generation: int
    modules: tuple[Module, ...]
    channel_count: int
    _by_id: dict[int, Module] = field(repr=False)
    _children: dict[int, tuple[Module, ...]] = field(repr=False)
    # Per-channel calibration (C,) arrays for counts_to_radians.
    zero_counts: np.ndarray = field(repr=False)
    half_range: np.ndarray = field(repr=False)
    count_mask: np.ndarray = field(repr=False)
    radians_per_count: np.ndarray = field(repr=False)

    @classmethod
    def from_modules(
        cls, generation: int, modules: Iterable[Module], channel_count: int | None = None
    ) -> Topology:
        """Validate and build; raises TopologyError naming the module at fault."""
        mods = tuple(modules)
        if not 1 <= len(mods) <= MAX_MODULES:
            raise TopologyError(f"topology {generation} has {len(mods)} modules; expected 1..64")
        by_id: dict[int, Module] = {}
        children: dict[int, list[Module]] = {}
        used_ports: set[tuple[int, int]] = set()
        # Every id, to tell a dangling parent from one that comes later (a cycle, or a tree
        # not sent depth-first): the two need different advice.
        all_ids = {m.module_id for m in mods}
        offset = 0
        for i, m in enumerate(mods):
            where = f"topology {generation}, module {i} (id 0x{m.module_id:08X})"
            if m.index != i:
                raise TopologyError(f"{where}: index {m.index} out of order")
            if m.module_id in by_id:
                raise TopologyError(
                    f"{where}: module id appears twice (also module {by_id[m.module_id].index})"
                )
            if m.module_id in (0, 0xFFFFFFFF):
                raise TopologyError(f"{where}: reserved module id")
            layout = KIND_LAYOUT[ModuleKind(m.kind)]
            if not layout.allows(len(m.axes), len(m.ports)):
                ports_ok = tuple(range(layout.ports[0], layout.ports[1] + 1))
                raise TopologyError(
                    f"{where}: a {ModuleKind(m.kind).name} has {len(m.axes)} axes and "
                    f"{len(m.ports)} ports; PROTOCOL.md allows {(layout.axis_count,)} axes, "
                    f"{ports_ok} ports"
                )
            if m.channel_offset != offset:
                raise TopologyError(f"{where}: channel_offset {m.channel_offset} != {offset}")
            if i == 0:
                if m.parent_id != 0 or m.kind != ModuleKind.HUB:
                    raise TopologyError(f"{where}: module 0 must be the hub (parent id 0)")
            else:
                parent = by_id.get(m.parent_id)
                if parent is None:
                    if m.parent_id == m.module_id:
                        why = "it is its own parent (a cycle)"
                    elif m.parent_id in all_ids:
                        why = "it comes later (a cycle, or modules not in depth-first order)"
                    else:
                        why = "no module has that id"
                    raise TopologyError(
                        f"{where}: parent 0x{m.parent_id:08X} is not an earlier module; {why}"
                    )
                if m.parent_port >= len(parent.ports):
                    raise TopologyError(
                        f"{where}: parent port {m.parent_port} but the parent has "
                        f"{len(parent.ports)} ports"
                    )
                if (m.parent_id, m.parent_port) in used_ports:
                    raise TopologyError(f"{where}: parent port {m.parent_port} already in use")
                used_ports.add((m.parent_id, m.parent_port))
                children.setdefault(m.parent_id, []).append(m)
            by_id[m.module_id] = m
            offset += len(m.axes)
        if channel_count is not None and channel_count != offset:
            raise TopologyError(
                f"topology {generation} announces {channel_count} channels but its modules "
                f"have {offset} axes"
            )
        if offset > MAX_CHANNELS:
            raise TopologyError(f"topology {generation} has {offset} channels; at most 128")
        axes = [a for m in mods for a in m.axes]
        bits = np.array([a.resolution_bits for a in axes], dtype=np.int32)
        polarity = np.array([a.polarity for a in axes], dtype=np.float64)
        return cls(
            generation=generation,
            modules=mods,
            channel_count=offset,
            _by_id=by_id,
            _children={k: tuple(v) for k, v in children.items()},
            zero_counts=np.array([a.zero_counts for a in axes], dtype=np.int32),
            half_range=(1 << bits) >> 1,
            count_mask=(1 << bits) - 1,
            radians_per_count=polarity * (2.0 * np.pi) / np.exp2(bits),
        )

    @classmethod
    def from_messages(
        cls, begin: TopologyBegin, modules: Iterable[ModuleInfo], end: TopologyEnd
    ) -> Topology:
        built = []
        offset = 0
        for m in modules:
            try:
                kind = ModuleKind(m.kind)
            except ValueError:
                raise TopologyError(f"module 0x{m.module_id:08X}: unknown kind {m.kind}") from None
            built.append(
                Module(
                    index=m.index,
                    module_id=m.module_id,
                    kind=kind,
                    parent_id=m.parent_id,
                    parent_port=m.parent_port,
                    axes=tuple(
                        Axis(a.axis, a.resolution_bits, a.zero_counts, a.polarity) for a in m.axes
                    ),
                    ports=_ports_from_wire(m),
                    channel_offset=offset,
                )
            )
            offset += len(m.axes)
        if begin.module_count != len(built) or end.module_count != len(built):
            raise TopologyError(
                f"topology {begin.generation}: BEGIN announces {begin.module_count} modules, "
                f"END {end.module_count}, received {len(built)}"
            )
        return cls.from_modules(begin.generation, built, begin.channel_count)

    # -- queries ----------------------------------------------------------------------------

    def module(self, module_id: int) -> Module:
        try:
            return self._by_id[module_id]
        except KeyError:
            raise KeyError(f"no module 0x{module_id:08X} in topology {self.generation}") from None

    def __contains__(self, module_id: object) -> bool:
        return module_id in self._by_id

    def children(self, module_id: int) -> tuple[Module, ...]:
        """Direct children of a module, in port order."""
        return self._children.get(module_id, ())

    def channel_slice(self, module_id: int) -> slice:
        m = self.module(module_id)
        return slice(m.channel_offset, m.channel_offset + len(m.axes))

    @property
    def module_ids(self) -> tuple[int, ...]:
        return tuple(m.module_id for m in self.modules)

    @property
    def hub(self) -> Module:
        return self.modules[0]

    def diff(self, other: Topology) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """(ids in `other` but not here, ids here but not in `other`): added, removed."""
        mine = self._by_id
        theirs = other._by_id
        added = tuple(m.module_id for m in other.modules if m.module_id not in mine)
        removed = tuple(m.module_id for m in self.modules if m.module_id not in theirs)
        return added, removed

    def same_layout(self, other: Topology) -> bool:
        """True if both have the same modules, tree and calibration (generations may differ)."""
        return self.modules == other.modules

    def counts_to_radians(self, counts: np.ndarray) -> np.ndarray:
        """Raw counts (..., C) uint16 -> joint angles (..., C) float64 radians in [-pi, pi).

        angle = polarity * wrap(counts - zero_counts) * 2 pi / 2^bits (PROTOCOL.md section 5).
        """
        d = np.asarray(counts).astype(np.int32) - self.zero_counts
        d += self.half_range
        d &= self.count_mask
        d -= self.half_range
        return d * self.radians_per_count

    def __repr__(self) -> str:
        return (
            f"Topology(generation={self.generation}, modules={len(self.modules)}, "
            f"channels={self.channel_count})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Topology):
            return NotImplemented
        return self.generation == other.generation and self.modules == other.modules

    def __hash__(self) -> int:
        return hash((self.generation, self.modules))


class TopologyAssembler:
    """Collects BEGIN, MODULE x count and END of one generation into a `Topology`: the one
    topology assembler (the driver, the recorder and the take decoder all use it).

    `feed(msg)` returns the finished Topology, or None. A message of another generation, a
    missing or repeated index, or a second BEGIN discards the partial topology (counted in
    `discarded`); an inconsistent complete one raises TopologyError from `feed`.
    `feed_payload(payload)` decodes a topology payload first (ProtocolError when it is
    malformed) and keeps the payloads: `frames` are those of the last finished topology
    (BEGIN, MODULEs in index order, END), as a take records them.

    `problem` says why the last topology was discarded when no lossy link can explain it (an
    index beyond the announced count, an index twice, BEGIN and END disagreeing): the device
    itself is at fault, and the driver's handshake error repeats it. A finished topology
    clears it. A missing index is not recorded: a frame lost to a CRC error does that.
    """

    def __init__(self) -> None:
        self._begin: TopologyBegin | None = None
        self._modules: dict[int, ModuleInfo] = {}
        self._payloads: dict[int, bytes] = {}  # MODULE index (-1 BEGIN) -> payload
        self.discarded = 0
        self.problem: str | None = None
        self.frames: tuple[bytes, ...] = ()

    @property
    def in_progress(self) -> bool:
        return self._begin is not None

    def reset(self) -> None:
        if self._begin is not None:
            self.discarded += 1
        self._begin = None
        self._modules = {}
        self._payloads = {}

    def feed_payload(self, payload: bytes) -> Topology | None:
        """`feed` the decoded topology payload (TOPOLOGY_BEGIN, MODULE or TOPOLOGY_END),
        keeping the payload for `frames`. Raises ProtocolError (malformed; the partial
        topology is dropped) or TopologyError (as `feed`)."""
        try:
            msg = decode_message(payload)
        except ProtocolError:
            self.reset()
            raise
        if not isinstance(msg, TopologyBegin | ModuleInfo | TopologyEnd):
            raise ProtocolError(f"{msg.TYPE.name} is not a topology message")
        return self.feed(msg, payload)

    def feed(
        self, msg: TopologyBegin | ModuleInfo | TopologyEnd, payload: bytes | None = None
    ) -> Topology | None:
        if isinstance(msg, TopologyBegin):
            self.reset()
            self._begin = msg
            if payload is not None:
                self._payloads[-1] = payload
            return None
        begin = self._begin
        if begin is None:
            return None  # a stray MODULE/END without BEGIN: ignore
        if msg.generation != begin.generation:
            self.reset()
            return None
        if isinstance(msg, ModuleInfo):
            if msg.index >= begin.module_count:
                self.problem = (
                    f"topology {begin.generation}: module index {msg.index} (id "
                    f"0x{msg.module_id:08X}) but TOPOLOGY_BEGIN announced "
                    f"{begin.module_count} modules"
                )
                self.reset()
                return None
            if msg.index in self._modules:
                self.problem = (
                    f"topology {begin.generation}: module index {msg.index} sent twice (ids "
                    f"0x{self._modules[msg.index].module_id:08X} and 0x{msg.module_id:08X})"
                )
                self.reset()
                return None
            self._modules[msg.index] = msg
            if payload is not None:
                self._payloads[msg.index] = payload
            return None
        modules = [self._modules.get(i) for i in range(begin.module_count)]
        payloads = self._payloads
        self._begin = None
        self._modules = {}
        self._payloads = {}
        if msg.module_count != begin.module_count:
            self.problem = (
                f"topology {begin.generation}: TOPOLOGY_BEGIN announced "
                f"{begin.module_count} modules, TOPOLOGY_END {msg.module_count}"
            )
            self.discarded += 1
            return None
        complete = [m for m in modules if m is not None]
        if len(complete) != len(modules):
            self.discarded += 1
            return None
        try:
            topology = Topology.from_messages(begin, complete, msg)
        except TopologyError as exc:
            self.problem = str(exc)
            raise
        self.problem = None
        if payload is not None and len(payloads) == len(modules) + 1:
            self.frames = (*(payloads[i] for i in range(-1, len(modules))), payload)
        return topology


def topology_from_payloads(payloads: Iterable[bytes]) -> Topology:
    """The topology of one recorded TOPOLOGY_BEGIN, its MODULEs and TOPOLOGY_END payloads.
    Raises ProtocolError or TopologyError when they are malformed or do not make one."""
    assembler = TopologyAssembler()
    topology = None
    for payload in payloads:
        topology = assembler.feed_payload(payload)
    if topology is None:
        raise TopologyError("the payloads hold no complete topology")
    return topology
