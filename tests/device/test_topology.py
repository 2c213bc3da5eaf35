"""Topology assembly, validation and counts -> radians."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from device.errors import TopologyError
from device.messages import AxisInfo, ModuleInfo, ModuleKind, PortInfo, TopologyBegin, TopologyEnd
from device.topology import Topology, TopologyAssembler
from tests.support.fake_armature import small_tree


def messages(modules: list[ModuleInfo], generation: int = 1, channels: int | None = None):
    c = sum(len(m.axes) for m in modules) if channels is None else channels
    yield TopologyBegin(generation=generation, module_count=len(modules), channel_count=c)
    for i, m in enumerate(modules):
        yield ModuleInfo(
            generation=generation,
            index=i,
            module_id=m.module_id,
            kind=m.kind,
            parent_id=m.parent_id,
            parent_port=m.parent_port,
            axes=m.axes,
            ports=m.ports,
        )
    yield TopologyEnd(generation=generation, module_count=len(modules))


def assemble(modules: list[ModuleInfo], **kw) -> Topology:
    a = TopologyAssembler()
    out = [a.feed(m) for m in messages(modules, **kw)]
    assert all(t is None for t in out[:-1])
    assert out[-1] is not None
    return out[-1]


def test_assembles_small_tree() -> None:
    t = assemble(small_tree())
    assert t.generation == 1
    assert t.channel_count == 6
    assert [m.module_id for m in t.modules] == [0x100, 0x201, 0x202, 0x600, 0x401]
    assert t.module(0x401).kind == ModuleKind.TWIST_UNIVERSAL_TWIST
    assert t.channel_slice(0x401) == slice(2, 6)
    assert t.channel_slice(0x600) == slice(2, 2)
    assert [m.module_id for m in t.children(0x100)] == [0x201, 0x401]
    assert t.hub.module_id == 0x100
    port = t.module(0x100).ports[0]
    assert port.rotation == (0.0, 0.0, 0.0, 1.0) and port.offset == pytest.approx((0, 0.05, 0))


def test_counts_to_radians_follows_protocol_section_5() -> None:
    t = assemble(small_tree())
    # channel 0: 14 bits, zero 100, +1; channel 1: 12 bits, zero 4000, -1; 2..5: zero 8192.
    counts = np.array([100, 4000, 8192, 8192 + 4096, 0, 16383], dtype=np.uint16)
    angles = t.counts_to_radians(counts)
    assert angles.dtype == np.float64 and angles.shape == (6,)
    np.testing.assert_allclose(angles[:3], 0.0)
    assert angles[3] == pytest.approx(math.pi / 2)
    assert angles[4] == pytest.approx(-math.pi)  # wrap(-8192) = -8192: angle in [-pi, pi)
    assert angles[5] == pytest.approx((16383 - 8192) * 2 * math.pi / 16384)
    # 12-bit, polarity -1: counts 4000 + 1024 -> -pi/2; wrapping across 0 counts.
    c = np.array([101, (4000 + 1024) % 4096, 0, 0, 0, 0], dtype=np.uint16)
    a = t.counts_to_radians(c)
    assert a[0] == pytest.approx(2 * math.pi / 16384)
    assert a[1] == pytest.approx(-math.pi / 2)


def test_counts_to_radians_batches_and_matches_scalar_formula() -> None:
    t = assemble(small_tree())
    rng = np.random.default_rng(3)
    bits = np.array([14, 12, 14, 14, 14, 14])
    counts = (rng.integers(0, 1 << 16, size=(50, 6)) % (1 << bits)).astype(np.uint16)
    angles = t.counts_to_radians(counts)
    assert angles.shape == (50, 6)
    zero = [100, 4000, 8192, 8192, 8192, 8192]
    pol = [1, -1, 1, 1, 1, 1]
    for n in range(50):
        for i in range(6):
            full = 1 << int(bits[i])
            d = ((int(counts[n, i]) - zero[i] + full // 2) % full) - full // 2
            assert angles[n, i] == pytest.approx(pol[i] * d * 2 * math.pi / full)
    assert np.all(angles >= -math.pi) and np.all(angles < math.pi)


def test_diff() -> None:
    a = assemble(small_tree())
    smaller = [m for m in small_tree() if m.module_id not in (0x202, 0x600)]
    b = assemble(smaller, generation=2)
    assert a.diff(b) == ((), (0x202, 0x600))
    assert b.diff(a) == ((0x202, 0x600), ())
    assert not a.same_layout(b)


def test_parent_must_come_first() -> None:
    mods = small_tree()
    mods[1], mods[4] = mods[4], mods[1]
    mods[2], mods[4] = mods[4], mods[2]  # bend before its twist parent
    with pytest.raises(TopologyError, match="not an earlier module"):
        assemble(mods)


def test_channel_count_must_match() -> None:
    with pytest.raises(TopologyError, match="announces 7 channels"):
        assemble(small_tree(), channels=7)


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda m: m.__setitem__(2, replace(m[2], parent_id=0x999)), "not an earlier"),
        (lambda m: m.__setitem__(4, replace(m[4], parent_port=0)), "already in use"),
        (lambda m: m.__setitem__(4, replace(m[4], parent_port=7)), "has 2 ports"),
        (lambda m: m.__setitem__(4, replace(m[4], module_id=0x201)), "twice"),
        (lambda m: m.__setitem__(1, replace(m[1], axes=())), "TWIST has 0 axes"),
        (lambda m: m.__setitem__(0, replace(m[0], kind=5)), "must be the hub"),
    ],
)
def test_invalid_trees(change, words: str) -> None:
    mods = small_tree()
    change(mods)
    with pytest.raises(TopologyError, match=words):
        assemble(mods)


def test_assembler_discards_interleaved_generations() -> None:
    a = TopologyAssembler()
    msgs1 = list(messages(small_tree(), generation=1))
    msgs2 = list(messages(small_tree(), generation=2))
    # A module of generation 2 inside generation 1: the partial topology is dropped.
    for m in msgs1[:3] + [msgs2[3]] + msgs1[3:]:
        assert a.feed(m) is None
    assert a.discarded >= 1
    # Missing module index: END does not complete it.
    for m in msgs1[:2] + msgs1[3:]:
        assert a.feed(m) is None
    # A complete generation afterwards works.
    result = [a.feed(m) for m in msgs2]
    assert result[-1] is not None and result[-1].generation == 2


def test_port_geometry_conversion() -> None:
    mods = small_tree()
    mods[0] = ModuleInfo(
        generation=0,
        index=0,
        module_id=0x100,
        kind=0,
        parent_id=0,
        parent_port=0xFF,
        axes=(),
        ports=(
            PortInfo(rotation_q14=(0, 0, 11585, 11585), offset_mm=(60, -40, 5)),
            PortInfo(rotation_q14=(0, 0, 0, 16384), offset_mm=(0, 0, 0)),
        ),
    )
    t = assemble(mods)
    p = t.hub.ports[0]
    assert p.rotation == pytest.approx((0, 0, math.sqrt(0.5), math.sqrt(0.5)))
    assert p.offset == pytest.approx((0.060, -0.040, 0.005))
    assert t.module(0x201).axes[0] == type(t.module(0x201).axes[0])(1, 14, 100, 1)
    assert (
        AxisInfo(axis=1, resolution_bits=14, zero_counts=100, polarity=1).zero_counts
        == t.module(0x201).axes[0].zero_counts
    )
