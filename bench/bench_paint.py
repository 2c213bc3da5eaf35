"""Weight-painting benchmark: what one dab of the viewer's brush costs, stage by stage.

    python bench/bench_paint.py [--repeats 30] [--size 640x480]

For the default character (13k vertices) and a dense cylinder (about 100k vertices), on an
EGL context: the read-back of the GPU-skinned positions, the ray pick over all triangles,
the falloff, the dab (add and smooth, rig.weights.paint), the upload of the changed rows to
the renderer and the heat map's buffer, and a whole dab through the viewer (a synthetic
mouse press). Prints the median milliseconds of the repeats and the load average (the
machine is shared: compare runs made together).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import numpy as np


def _median_ms(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def _bench(name: str, character, size: tuple[int, int], repeats: int, ctx) -> list[tuple]:
    from rig.view.app import Viewer, ViewOptions
    from rig.view.picking import pick_surface, pixel_ray, project_points
    from rig.view.sources import RestPoseSource
    from rig.weights.paint import BrushOperation, brush_falloff, paint_dab

    fbo = ctx.simple_framebuffer(size)
    fbo.use()
    viewer = Viewer(ctx, character, RestPoseSource(character), ViewOptions(size=size))
    viewer.show_hud = False
    viewer.draw(size)

    def draw() -> None:
        fbo.use()
        viewer.draw(size)
        ctx.finish()

    plain_frame_ms = _median_ms(draw, repeats)  # the same frame without the heat map
    viewer.handle_key("w")
    painter = viewer.weight_painter
    assert painter is not None
    viewer.show_skeleton = False  # press on the skin, not on a joint
    positions, _ = viewer.renderer.skinned_vertices()
    pos = positions.astype(np.float64)
    vp = viewer.camera.view_projection()
    target = pos[np.argmin(np.linalg.norm(pos - pos.mean(axis=0), axis=1))]
    pixel, _ = project_points(vp, size, target[None])
    x, y = (float(c) for c in pixel[0])
    ray = pixel_ray(vp, size, x, y)
    hit = pick_surface(pos, painter.faces, ray)
    if hit is None:  # the centre is not on the skin: take a visible vertex
        hit = pick_surface(pos, painter.faces, pixel_ray(vp, size, size[0] / 2, size[1] / 2))
    assert hit is not None, f"{name}: nothing under the pixel"
    falloff = brush_falloff(pos, hit.point, painter.radius)
    rows = np.flatnonzero(falloff > 0)
    j, w = painter.joints, painter.weights

    def press() -> None:
        fbo.use()
        viewer.mouse_press(x, y, 1)
        viewer.mouse_release(x, y, 1)

    stages = [
        ("read back skinned positions", lambda: viewer.renderer.skinned_vertices()),
        ("pick the surface (all triangles)", lambda: pick_surface(pos, painter.faces, ray)),
        ("falloff", lambda: brush_falloff(pos, hit.point, painter.radius)),
        ("dab: add", lambda: paint_dab(j, w, 0, falloff, BrushOperation.ADD, 0.5)),
        (
            "dab: smooth",
            lambda: paint_dab(
                j, w, 0, falloff, BrushOperation.SMOOTH, 0.5, neighbours=painter.neighbours
            ),
        ),
        ("upload changed rows + heat map + frame", lambda: (painter._upload(rows), draw())),
        ("a frame drawn in paint mode", draw),
        ("whole dab (mouse press + release)", press),
    ]
    out = [(name, character.num_vertices, len(rows), "a frame, paint mode off", plain_frame_ms)]
    out += [
        (name, character.num_vertices, len(rows), label, _median_ms(fn, repeats))
        for label, fn in stages
    ]
    viewer.release()
    fbo.release()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args()
    import moderngl

    from rig.formats import default_character
    from tests.support.characters import cylinder_character

    width, height = (int(v) for v in args.size.split("x"))
    ctx = moderngl.create_standalone_context(require=330, backend="egl")
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    rows: list[tuple] = []
    rows += _bench("default", default_character(), (width, height), args.repeats, ctx)
    dense = cylinder_character(segments=256, rings=400)
    rows += _bench("cylinder", dense, (width, height), args.repeats, ctx)
    print(f"{'character':10} {'vertices':>9} {'brushed':>8}  {'stage':38} {'ms':>8}")
    for name, vertices, brushed, label, ms in rows:
        print(f"{name:10} {vertices:9d} {brushed:8d}  {label:38} {ms:8.2f}")
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")


if __name__ == "__main__":
    main()
