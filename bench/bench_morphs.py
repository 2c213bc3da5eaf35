"""Morph target benchmark: applying M targets to a mesh before skinning, on the CPU
(rig.morphs.add_weighted_deltas into a caller-owned buffer, positions and normals) and on the
GPU (rig.view.morph_pass: the transform-feedback pre-pass, then glFinish), and what the
pre-pass adds to the renderer's skinning pass.

    python bench/bench_morphs.py [--rounds 7] [--targets 8] [--no-gpu]

Characters: the default character (bench_view's `tiled_character` tiled to about 100k vertices
as well) given M smooth random targets (tests/support/morphs.py); every target's weight is
non-zero (the worst case: zero weights are skipped). Times are per frame, the median over
rounds of the median of 20 frames; CPU and GPU rows interleaved round by round. The load
average is printed with the table: compare rows of one run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from rig.formats import default_character  # noqa: E402
from rig.morphs import add_weighted_deltas  # noqa: E402
from tests.support.morphs import with_morph_targets  # noqa: E402


def _median_ms(fn, frames: int = 20) -> float:
    times = []
    for _ in range(frames):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--targets", type=int, default=8)
    parser.add_argument("--no-gpu", action="store_true")
    args = parser.parse_args()
    from bench.bench_view import tiled_character

    names = tuple(f"t{i}" for i in range(args.targets))
    characters = {
        "default": with_morph_targets(default_character(), names),
        "tiled": with_morph_targets(tiled_character(default_character(), 100_000), names),
    }
    weights = np.linspace(0.1, 0.9, args.targets)
    flip = [weights, weights[::-1]]  # alternated frame by frame: the pass must run each time
    rows: dict[tuple[str, str], list[float]] = {}
    gpu = None
    if not args.no_gpu:
        import moderngl

        from rig.view.renderer import Renderer

        ctx = moderngl.create_standalone_context(require=330, backend="egl")
        fbo = ctx.simple_framebuffer((4, 4))
        fbo.use()
        gpu = {
            k: (Renderer(ctx, c), Renderer(ctx, _without_morphs(c))) for k, c in characters.items()
        }
    for _ in range(args.rounds):
        for key, character in characters.items():
            buffers = [
                (m, np.empty_like(m.positions), np.empty_like(m.normals)) for m in character.meshes
            ]

            def cpu(buffers=buffers) -> None:
                for mesh, out_p, out_n in buffers:
                    add_weighted_deltas(mesh.positions, mesh.morph_positions, weights, out_p)
                    add_weighted_deltas(mesh.normals, mesh.morph_normals, weights, out_n)

            rows.setdefault((key, "cpu morphs (positions + normals)"), []).append(_median_ms(cpu))
            if gpu is not None:
                morphed, plain = gpu[key]
                passes = [m.morph for m in morphed.meshes if m.morph is not None]

                def pre_pass(passes=passes, state=[0]) -> None:  # noqa: B006  (a counter)
                    state[0] ^= 1
                    for morph in passes:
                        morph.set_weights(flip[state[0]])
                        morph.run()
                    ctx.finish()

                def skin(renderer, state=[0]) -> None:  # noqa: B006
                    state[0] ^= 1
                    renderer.set_morph_weights(flip[state[0]])
                    renderer.skin()
                    ctx.finish()

                def skin_plain(renderer=plain) -> None:
                    renderer._skinned_palette_version = -1  # skin again, as a new palette would
                    renderer.skin()
                    ctx.finish()

                rows.setdefault((key, "gpu pre-pass alone"), []).append(_median_ms(pre_pass))
                rows.setdefault((key, "gpu pre-pass + skinning"), []).append(
                    _median_ms(lambda r=morphed: skin(r))
                )
                rows.setdefault((key, "gpu skinning, no morphs"), []).append(_median_ms(skin_plain))
    load = os.getloadavg()
    print(
        f"morph targets: {args.targets}, all weights non-zero; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )
    print(f"{'character':<10} {'vertices':>9}  {'what':<36} {'ms/frame':>9}")
    for (key, what), values in rows.items():
        v = characters[key].num_vertices
        print(f"{key:<10} {v:>9}  {what:<36} {statistics.median(values):>9.3f}")


def _without_morphs(character):
    import dataclasses

    from rig.character import Character

    meshes = [
        dataclasses.replace(m, morph_positions=None, morph_normals=None, morph_names=(),
                            morph_default_weights=np.zeros(0, np.float32))
        for m in character.meshes
    ]  # fmt: skip
    return Character(character.name, character.skeleton, meshes)


if __name__ == "__main__":
    main()
