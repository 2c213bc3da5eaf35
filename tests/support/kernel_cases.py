"""Fixed inputs driven through every per-frame kernel's public entry point (rig.kernels' FK and
palettes, Mapping.apply, OneEuroFilter.step, the skinners, a LivePipeline export), whichever
version runs: the compiled one, or the numpy fallback (RIG_NO_NUMBA=1). The fallback test
computes these in a subprocess with the fallback and compares them with this process's.

    python -m tests.support.kernel_cases OUT.npz    # writes the outputs, prints the mode
"""

from __future__ import annotations

import sys

import numpy as np

from rig import compiled, kernels
from rig import transforms as tf
from rig.calibration import Calibration
from rig.character import Character
from rig.filters import OneEuroFilter
from rig.live import LivePipeline
from rig.mapping import Mapping
from rig.skinning import DualQuaternionSkinner, LinearBlendSkinner
from tests.support.humanoid import build_skeleton, build_topology
from tests.support.skeletons import random_skeleton


def _unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    return tf.quat_normalize(rng.normal(size=(n, 4)))


def kernel_outputs() -> dict[str, np.ndarray]:
    """name -> output array of each entry point on fixed (seeded) inputs."""
    rng = np.random.default_rng(2024)
    out: dict[str, np.ndarray] = {}
    sk = random_skeleton(40, seed=3, scales=True)
    j = sk.num_joints
    q = _unit_quats(rng, j)
    plan = kernels.fk_plan(sk.parents, sk.rest_scales)
    world = kernels.fk(plan, q, sk.rest_translations, np.empty((j, 4, 4)), kernels.FKScratch(plan))
    out["fk"] = world
    pal = kernels.palette(world, sk.inverse_bind, np.empty((j, 4, 4)))
    out["palette"] = pal
    out["palette_dq_scaled"] = kernels.palette_dq(pal, np.empty((j, 8)), scaled=True)

    topology, names = build_topology()
    skeleton = build_skeleton()
    mapping = Mapping(topology, skeleton, None, names)
    rotations = np.array(skeleton.rest_rotations)
    out["mapping"] = np.stack(
        [
            mapping.apply(rng.uniform(-3.5, 3.5, topology.channel_count), rotations).copy()
            for _ in range(5)
        ]
    )

    filt = OneEuroFilter(topology.channel_count)
    x = rng.uniform(-np.pi, np.pi, topology.channel_count)
    steps = []
    for k in range(200):
        x = tf.as_float((x + rng.normal(0, 0.2, x.shape) + np.pi) % (2 * np.pi) - np.pi)
        steps.append(filt.step(x, k * 1e-3).copy())
    out["filter"] = np.stack(steps)

    v, bones = 500, 6
    positions = rng.normal(size=(v, 3)).astype(np.float32)
    normals = tf.quat_normalize(rng.normal(size=(v, 4)))[:, :3]
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    joints = rng.integers(0, bones, (v, 4))
    weights = rng.random((v, 4))
    weights[rng.random((v, 4)) < 0.25] = 0.0
    weights[::17] = 0.0  # weightless vertices stay at the bind pose
    palette = tf.trs_to_matrix(rng.normal(size=(bones, 3)), _unit_quats(rng, bones))
    out["lbs"] = np.stack(LinearBlendSkinner(joints, weights, bones, positions, normals)(palette))
    out["dqs"] = np.stack(
        DualQuaternionSkinner(joints, weights, bones, positions, normals)(palette)
    )

    live = LivePipeline(Character("test", skeleton, []), None, module_names=names,
                        calibration=Calibration())  # fmt: skip
    n = 300
    angles = rng.uniform(-1.0, 1.0, (n, topology.channel_count))
    posed = live.pose_samples(
        topology,
        np.arange(n, dtype=np.int64) * 1000,
        angles,
        np.zeros(angles.shape, dtype=bool),
        np.arange(0, n, 16),
    )
    out["pose_samples"] = posed.local_rotations
    return out


def main(argv: list[str]) -> int:
    np.savez(argv[1], **kernel_outputs())
    print("compiled" if compiled.ENABLED else "numpy")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
