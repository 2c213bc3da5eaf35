"""The compiled per-frame kernels (rig.compiled) against their numpy versions, the references
they replace: FK and the palettes (rig.kernels), the mapping, the One Euro filter, LBS and DQS
(rig.skinning_compiled), on random inputs and the edge cases (identity, half turns, antipodal
influences, zero weights, scaled palettes); the numpy fallback in a subprocess with
RIG_NO_NUMBA=1; where the machine code is cached."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rig.compiled
from rig import compiled, kernels
from rig import transforms as tf
from rig.filters import OneEuroFilter
from rig.formats import default_character
from rig.mapping import Mapping
from rig.mapping_file import parse_mapping_text
from rig.skinning import DualQuaternionSkinner, LinearBlendSkinner
from tests.support.humanoid import build_skeleton, build_topology
from tests.support.kernel_cases import kernel_outputs
from tests.support.paths import ROOT
from tests.support.skeletons import chain_skeleton, random_skeleton

pytestmark = pytest.mark.skipif(
    not compiled.ENABLED, reason=f"compiled kernels off: {compiled.reason_disabled()}"
)


def unit_quats(n: int, seed: int) -> np.ndarray:
    return tf.quat_normalize(np.random.default_rng(seed).normal(size=(n, 4)))


def half_turns() -> np.ndarray:
    """The identity, half turns about the axes and random axes, and rotations just short of a
    half turn: the branches of a matrix -> quaternion conversion."""
    axes = np.r_[np.eye(3), -np.eye(3), np.random.default_rng(3).normal(size=(6, 3))]
    q = tf.quat_from_axis_angle(axes, np.full(len(axes), np.pi))
    near = tf.quat_from_axis_angle(axes, np.full(len(axes), np.pi - 1e-7))
    return np.r_[q, near, tf.quat_identity(1)]


# ----------------------------------------------------------------------------- FK, palettes


def test_compiled_fk_equals_the_numpy_fk():
    for sk in (
        random_skeleton(30, seed=31),
        random_skeleton(60, seed=32, scales=True),
        chain_skeleton(),
        default_character().skeleton,
    ):
        j = sk.num_joints
        plan = kernels.fk_plan(sk.parents, sk.rest_scales)
        t = sk.rest_translations + np.random.default_rng(33).normal(size=(j, 3)) * 0.05
        for q in (unit_quats(j, 34), np.tile(tf.quat_identity(), (j, 1))):
            ours = np.full((j, 4, 4), np.nan)
            kernels.fk_rows(plan.order, plan.parent_row, plan.scale_rows, q, t, ours)
            ref = kernels.fk_numpy(plan, q, t, np.empty((j, 4, 4)), kernels.FKScratch(plan))
            np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-13)
            assert kernels.fk(plan, q, t, np.empty((j, 4, 4)), kernels.FKScratch(plan)) is not None


def test_compiled_fk_of_a_subset_reads_the_bases():
    sk = random_skeleton(25, seed=35, scales=True)
    q = unit_quats(25, 36)
    t = sk.rest_translations
    full = kernels.fk_numpy(sk.fk_plan, q, t, np.empty((25, 4, 4)), kernels.FKScratch(sk.fk_plan))
    chain = sk.chain(24)
    plan = kernels.fk_plan(sk.parents, sk.rest_scales, chain[:-2])
    assert plan.bases.size > 0
    out = np.full((plan.num_rows, 4, 4), np.nan)
    out[plan.num_slots :] = full[plan.bases]
    kernels.fk_rows(plan.order, plan.parent_row, plan.scale_rows, q[plan.joints], t[plan.joints],
                    out)  # fmt: skip
    np.testing.assert_allclose(out[: plan.num_slots], full[plan.joints], atol=1e-13)


def test_fk_plan_order_puts_parents_first_in_any_joint_order():
    perm = np.random.default_rng(37).permutation(40)
    sk = random_skeleton(40, seed=38)
    inv = np.argsort(perm)
    parents = [int(inv[sk.parents[j]]) if sk.parents[j] >= 0 else -1 for j in perm]
    plan = kernels.fk_plan(parents)
    assert sorted(plan.order.tolist()) == list(range(40))
    seen: set[int] = set()
    for k in plan.order.tolist():
        assert parents[k] < 0 or parents[k] in seen
        seen.add(k)


def test_compiled_palettes_equal_the_numpy_palettes():
    sk = default_character().skeleton
    j = sk.num_joints
    world = kernels.fk_numpy(sk.fk_plan, unit_quats(j, 40), sk.rest_translations,
                             np.empty((j, 4, 4)), kernels.FKScratch(sk.fk_plan))  # fmt: skip
    ours = np.empty((j, 4, 4))
    kernels.palette_rows(world, sk.inverse_bind, ours)
    np.testing.assert_allclose(ours, world @ sk.inverse_bind, rtol=0, atol=1e-15)
    # every Shepperd branch: half turns, near half turns, the identity; then scaled columns
    rng = np.random.default_rng(41)
    q = np.r_[half_turns(), unit_quats(50, 42)]
    m = tf.trs_to_matrix(rng.normal(size=(len(q), 3)), q)
    for scaled in (False, True):
        mm = m.copy()
        if scaled:
            mm[:, :3, :3] *= rng.uniform(0.3, 3.0, size=(len(q), 1, 3))
        got = np.empty((len(q), 8))
        kernels.palette_dq_rows(mm, got, scaled)
        ref = kernels.palette_dq_numpy(mm, np.empty((len(q), 8)), scaled=scaled)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
        assert np.all(got[:, 3] >= 0.0)
    # a zero column is left as it is (divided by 1), as the numpy version does
    zero = m[:3].copy()
    zero[:, :3, 0] = 0.0
    got = np.empty((3, 8))
    kernels.palette_dq_rows(zero, got, True)
    np.testing.assert_allclose(got, kernels.palette_dq_numpy(zero, np.empty((3, 8)), True))


# ----------------------------------------------------------------------------- mapping, filter


@pytest.mark.parametrize("with_file", [False, True])
def test_compiled_mapping_equals_the_numpy_mapping(with_file):
    topology, names = build_topology()
    skeleton = build_skeleton(unit_quats(build_skeleton().num_joints, 43))  # oblique frames
    overrides = None
    if with_file:
        overrides = parse_mapping_text(
            "[joints.l_elbow]\ngain = [1.5]\noffset_deg = [10]\nlimits_deg = [[-30, 45]]\n"
            "[joints.r_knee]\nsign = [-1]\n"
        )
    mapping = Mapping(topology, skeleton, overrides, names)
    assert any(m.source == "file" for m in mapping.joints) == with_file
    rng = np.random.default_rng(44)
    for angles in (np.zeros(topology.channel_count), *rng.uniform(-4, 4, (20, 31))):
        ours = np.array(skeleton.rest_rotations)
        ref = ours.copy()
        assert mapping.apply(angles, ours) is ours
        mapping.apply_numpy(angles, ref)
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-14)


@pytest.mark.parametrize("wrap", [True, False])
def test_compiled_filter_equals_the_numpy_filter(wrap, monkeypatch):
    c = 31
    rng = np.random.default_rng(45 + wrap)
    params = {"min_cutoff": rng.uniform(0.5, 2, c), "beta": rng.uniform(0, 3, c), "wrap": wrap}
    ours = OneEuroFilter(c, **params)
    readings = np.cumsum(rng.normal(0, 0.3, (400, c)), axis=0)
    if wrap:
        readings = (readings + np.pi) % (2 * np.pi) - np.pi  # crosses the seam often
    times = np.cumsum(rng.uniform(0.0, 2e-3, 400))  # variable dt, repeated times (dt = 0)
    times[50] = times[49]
    got = []
    for k, (x, t) in enumerate(zip(readings, times, strict=True)):
        ours.enabled = not 100 <= k < 150
        got.append(ours.step(x, float(t)).copy())
    monkeypatch.setattr(rig.compiled, "ENABLED", False)
    ref_filter = OneEuroFilter(c, **params)
    ref = []
    for k, (x, t) in enumerate(zip(readings, times, strict=True)):
        ref_filter.enabled = not 100 <= k < 150
        ref.append(ref_filter.step(x, float(t)).copy())
    np.testing.assert_allclose(np.array(got), np.array(ref), rtol=0, atol=1e-13)
    np.testing.assert_allclose(ours.speed, ref_filter.speed, rtol=0, atol=1e-10)


# ----------------------------------------------------------------------------- skinning


def mesh(rng, v: int, j: int, k: int):
    positions = rng.normal(size=(v, 3)).astype(np.float32)
    normals = rng.normal(size=(v, 3))
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    joints = rng.integers(0, j, (v, k)).astype(np.uint16)
    weights = rng.random((v, k)).astype(np.float32)
    weights[rng.random((v, k)) < 0.2] = 0.0
    weights[::13] = 0.0  # weightless: the bind pose
    return positions, normals, joints, weights


def skin_both(cls, monkeypatch, palette, *args, **kwargs):
    """(compiled, numpy) outputs of skinner `cls`: positions and normals, then positions only."""
    skinner = cls(*args, **kwargs)
    compiled_out = (*skinner(palette), skinner.positions(palette))
    with monkeypatch.context() as m:
        m.setattr(rig.compiled, "ENABLED", False)
        numpy_out = (*skinner(palette), skinner.positions(palette))
    return compiled_out, numpy_out


@pytest.mark.parametrize("cls", [LinearBlendSkinner, DualQuaternionSkinner])
@pytest.mark.parametrize("k", [1, 4, 8])
def test_compiled_skinning_equals_the_numpy_skinning(cls, k, monkeypatch):
    rng = np.random.default_rng(50 + k)
    positions, normals, joints, weights = mesh(rng, 2000, 11, k)
    rigid = tf.trs_to_matrix(rng.normal(size=(11, 3)), unit_quats(11, 51))
    identity = np.tile(np.eye(4), (11, 1, 1))
    for palette in (rigid, rigid.astype(np.float32), identity):
        ours, ref = skin_both(cls, monkeypatch, palette, joints, weights, 11, positions, normals,
                              chunk_size=300)  # fmt: skip
        for a, b in zip(ours, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=2e-6)
        np.testing.assert_array_equal(ours[0][::13], positions[::13])  # weightless vertices


def test_compiled_dqs_flips_antipodal_influences_like_the_numpy_path(monkeypatch):
    # +-179 degrees about random axes: influences of one vertex in opposite hemispheres, with
    # the pivot (max weight) alternately the first and the second influence
    rng = np.random.default_rng(52)
    axes = rng.normal(size=(4, 3))
    angles = np.array([np.radians(179), -np.radians(179), np.pi, -np.pi])
    palette = tf.trs_to_matrix(rng.normal(size=(4, 3)), tf.quat_from_axis_angle(axes, angles))
    positions, normals, _, _ = mesh(rng, 400, 4, 2)
    joints = rng.integers(0, 4, (400, 2))
    weights = rng.uniform(0.2, 0.8, (400, 1)) * np.array([[1.0, 0.0]]) + np.array([[0.0, 0.5]])
    ours, ref = skin_both(DualQuaternionSkinner, monkeypatch, palette, joints, weights, 4,
                          positions, normals)  # fmt: skip
    for a, b in zip(ours, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=2e-6)


# ----------------------------------------------------------------------------- fallback, cache


def test_the_numpy_fallback_in_a_subprocess_gives_the_compiled_results(tmp_path):
    path = tmp_path / "fallback.npz"
    env = {**os.environ, compiled.DISABLE_ENV: "1"}
    res = subprocess.run(
        [sys.executable, "-m", "tests.support.kernel_cases", str(path)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "numpy"
    notices = [line for line in res.stderr.splitlines() if "kernels run in numpy" in line]
    assert len(notices) == 1, res.stderr  # one line, once
    assert "RIG_NO_NUMBA" in notices[0] and "pip install" in notices[0]
    fallback = np.load(path)
    ours = kernel_outputs()
    assert sorted(fallback.files) == sorted(ours)
    for name, value in ours.items():
        atol = 2e-6 if value.dtype == np.float32 else 1e-11
        np.testing.assert_allclose(fallback[name], value, rtol=0, atol=atol, err_msg=name)


def test_cache_dir_is_beside_the_source_or_in_the_user_cache(monkeypatch):
    package = Path(rig.compiled.__file__).resolve().parent
    if os.access(package / "__pycache__", os.W_OK):
        assert compiled.cache_dir() is None  # numba's own: beside the source
    monkeypatch.setattr(rig.compiled.os, "access", lambda path, mode: False)
    where = compiled.cache_dir()
    assert where is not None and where.name == "numba" and "tangible-rig" in str(where)


def test_every_compiled_kernel_releases_the_gil_and_is_cached():
    from rig import filters, mapping, skinning_compiled

    for fn in (kernels.fk_rows, kernels.palette_rows, kernels.palette_dq_rows,
               mapping._apply_rows, filters._step_rows, skinning_compiled.lbs_rows,
               skinning_compiled.dqs_rows):  # fmt: skip
        assert fn.targetoptions["nogil"] is True, fn
        assert fn._cache.__class__.__name__ == "FunctionCache", fn
