"""DLS state: the layout is immutable and shared, the scratch is the caller's, solve_dls's
cache is keyed by the skeleton object and safe from several threads."""

from __future__ import annotations

import gc
import threading

import numpy as np
import pytest

from rig import transforms as tf
from rig.errors import RigError
from rig.formats import default_character
from rig.ik import (
    DLS_LAYOUT_CACHE,
    DLSLayout,
    DLSScratch,
    DLSSolver,
    IKTarget,
    solve_dls,
    solve_layout,
)
from tests.support.skeletons import chain_skeleton, reachable_targets


def pins(sk):
    """The live pipeline's kind of problem: four limbs, two-joint chains (the numpy loop)."""
    names = ("l_hand", "r_hand", "l_foot", "r_foot")
    goals = ([0.35, 1.2, 0.25], [-0.35, 1.2, 0.25], [0.25, 0.1, 0.1], [-0.22, 0.1, 0.0])
    return [IKTarget(sk.index(n), position=g) for n, g in zip(names, goals, strict=True)]


def snapshot(layout: DLSLayout) -> list[np.ndarray]:
    """Copies of every array of a layout (to show a solve writes none)."""
    out = []
    for part in (layout.slots, layout.dofs, layout.rows, layout.limits):
        for value in part:
            if isinstance(value, np.ndarray):
                assert not value.flags.writeable
                out.append(value.copy())
    return out


@pytest.mark.parametrize("loop", ["python", "numpy"])
def test_a_layout_is_read_only_and_shared_by_solvers(loop):
    sk = chain_skeleton()
    goals = reachable_targets(sk, 4, seed=1, moving=7)
    layout = DLSLayout.build(sk, IKTarget(7, goals[0]), 7, loop=loop)
    assert layout.python_loop == (loop == "python")
    before = snapshot(layout)
    with pytest.raises(AttributeError):
        layout.lam2 = 1.0  # type: ignore[misc]
    a, b = DLSSolver.from_layout(layout), DLSSolver.from_layout(layout)
    assert a.layout is b.layout and a.scratch is not b.scratch
    for g in goals:
        ra = a.solve(tf.quat_identity(8), None, [IKTarget(7, g)])
        rb = solve_layout(layout, DLSScratch(layout), tf.quat_identity(8), None, [IKTarget(7, g)])
        np.testing.assert_array_equal(ra.local_rotations, rb.local_rotations)
        assert ra.converged
    for x, y in zip(before, snapshot(layout), strict=True):
        np.testing.assert_array_equal(x, y)


def test_solve_dls_takes_a_layout_and_scratch():
    sk = default_character().skeleton
    targets = pins(sk)
    layout = DLSLayout.build(sk, targets, 2)
    assert not layout.python_loop  # four effectors: the numpy loop
    scratch = DLSScratch(layout)
    q = sk.rest_rotations
    given = solve_dls(sk, q, None, targets, 2, iterations=30, layout=layout, scratch=scratch)
    fresh = DLSSolver(sk, targets, 2).solve(q, None, iterations=30)
    np.testing.assert_array_equal(given.local_rotations, fresh.local_rotations)
    with pytest.raises(RigError, match="another skeleton"):
        solve_dls(chain_skeleton(), tf.quat_identity(8), None, targets, layout=layout)
    with pytest.raises(RigError, match="only with the layout"):
        solve_dls(sk, q, None, targets, 2, scratch=scratch)
    other = DLSLayout.build(sk, targets, 2)
    with pytest.raises(RigError, match="the layout it was made for"):
        solve_layout(other, scratch, q)


def test_the_cache_is_keyed_by_the_skeleton_object():
    DLS_LAYOUT_CACHE.clear()
    goal = [0.3, 0.9, 0.2]
    first = chain_skeleton()
    solve_dls(first, tf.quat_identity(8), None, IKTarget(7, goal), 7)
    assert [lay.skeleton for lay in DLS_LAYOUT_CACHE.layouts()] == [first]
    # equal numbers, another object: another entry (never looked up by id)
    second = chain_skeleton()
    solve_dls(second, tf.quat_identity(8), None, IKTarget(7, goal), 7)
    assert [lay.skeleton for lay in DLS_LAYOUT_CACHE.layouts()] == [first, second]
    # the cache holds its skeletons: one whose caller let go stays alive (its id cannot be
    # reused by a new skeleton while its layout is cached)
    ids = {id(lay.skeleton) for lay in DLS_LAYOUT_CACHE.layouts()}
    del first, second
    gc.collect()
    assert {id(lay.skeleton) for lay in DLS_LAYOUT_CACHE.layouts()} == ids
    DLS_LAYOUT_CACHE.clear()


@pytest.mark.parametrize("numpy_loop", [False, True])
def test_solve_dls_from_two_threads(numpy_loop):
    """Two threads solving the same layout through solve_dls at once get exactly the answers
    of one thread alone (each takes a scratch of its own from the cache entry)."""
    if numpy_loop:
        sk = default_character().skeleton
        base = pins(sk)
        rng = np.random.default_rng(2)
        problems = [
            [
                IKTarget(t.joint, position=np.asarray(t.position) + rng.normal(0, 0.05, 3))
                for t in base
            ]
            for _ in range(12)
        ]
        length = 2
    else:
        sk = chain_skeleton()
        problems = [[IKTarget(7, g)] for g in reachable_targets(sk, 12, seed=3, moving=7)]
        length = 7
    q = sk.rest_rotations
    DLS_LAYOUT_CACHE.clear()
    expected = [solve_dls(sk, q, None, p, length).local_rotations for p in problems]
    results: dict[int, list] = {0: [], 1: []}
    errors: list[BaseException] = []
    start = threading.Barrier(2)

    def work(n: int) -> None:
        try:
            start.wait()
            for _ in range(5):
                for p in problems:
                    results[n].append(solve_dls(sk, q, None, p, length).local_rotations)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(n,)) for n in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    for n in (0, 1):
        assert len(results[n]) == 5 * len(problems)
        for k, got in enumerate(results[n]):
            np.testing.assert_array_equal(got, expected[k % len(problems)])
    assert len(DLS_LAYOUT_CACHE) == 1
    DLS_LAYOUT_CACHE.clear()
