"""`rig library`: a motion library (index clips, pose similarity, motion graphs, search)."""

from __future__ import annotations

import argparse
from typing import Any

HELP = "a motion library: index clips, similarity matrix, motion-graph walks, search by motion"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="library_command", metavar="ACTION", required=True)
    p = sub.add_parser("build", help="index every BVH/glTF clip under folders into LIB")
    p.add_argument("folders", nargs="+", metavar="DIR", help="folders searched recursively")
    p.add_argument("-o", "--output", required=True, metavar="LIB", help="the library folder")
    p.set_defaults(_action=_build)

    p = sub.add_parser("info", help="list a library's clips, frames and durations")
    p.add_argument("library", metavar="LIB")
    p.set_defaults(_action=_info)

    p = sub.add_parser("similarity", help="draw the pose similarity matrix as a PNG")
    p.add_argument("library", metavar="LIB")
    p.add_argument("--clips", nargs=2, metavar=("A", "B"), help="rows of clip A, columns of B")
    p.add_argument("-o", "--output", required=True, metavar="PNG")
    _graph_options(p)
    p.set_defaults(_action=_similarity)

    p = sub.add_parser("walk", help="a random walk on the motion graph, as .bvh or .glb")
    p.add_argument("library", metavar="LIB")
    p.add_argument("--seconds", type=float, default=30.0, help="length (default 30)")
    p.add_argument("--seed", type=int, help="random seed (default: a new walk each time)")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help=".bvh or .glb")
    _graph_options(p)
    p.set_defaults(_action=_walk)

    p = sub.add_parser("follow", help="a walk along a floor path (CSV x,z metres, or SVG)")
    p.add_argument("library", metavar="LIB")
    p.add_argument("--path", required=True, metavar="FILE", help=".csv of x,z or .svg polyline")
    p.add_argument(
        "--svg-scale", type=float, default=0.01, help="metres per SVG unit (default 0.01)"
    )
    p.add_argument("-o", "--output", required=True, metavar="FILE", help=".bvh or .glb")
    _graph_options(p)
    p.set_defaults(_action=_follow)

    p = sub.add_parser("search", help="rank clips containing a motion like a take or clip")
    p.add_argument("library", metavar="LIB")
    p.add_argument("query", metavar="QUERY", help="a take (.mcap) or a clip (.bvh, .glb)")
    p.add_argument("--top", type=int, default=10, help="how many clips (default 10)")
    p.add_argument(
        "--joints",
        metavar="NAMES",
        help="comma-separated joints the query drives (default: those the take's puppet "
        "moves, or the clip's joints the library's skeleton matches)",
    )
    p.set_defaults(_action=_search)


def _graph_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--threshold",
        type=float,
        help="largest RMS pose distance of a transition, metres (default 0.04)",
    )


def run(args: argparse.Namespace) -> int:
    return int(args._action(args) or 0)


def _build(args: argparse.Namespace) -> int:
    from rig.library.index import build_library
    from rig.progress import Progress

    with Progress("indexing clips", total=None) as bar:

        def step(done: int, total: int, name: str) -> None:
            bar.update(completed=done, total=total, description=name)

        report = build_library(args.folders, args.output, on_file=step)
    for file, error in report.failed:
        print(f"skipped {error}" if error.startswith(file) else f"skipped {file}: {error}")
    print(
        f"{args.output}: {report.clips} clips, {report.frames} frames; indexed "
        f"{len(report.indexed)} new or changed, kept {len(report.unchanged)} unchanged files, "
        f"{len(report.failed)} failed, {len(report.removed)} removed"
    )
    return 0


def _info(args: argparse.Namespace) -> int:
    from rig.library.index import load_library

    library = load_library(args.library)
    width = max(len(c.name) for c in library.clips)
    print(f"{'clip':<{width}}  frames  seconds  source")
    for c in library.clips:
        print(f"{c.name:<{width}}  {c.frames:6d}  {c.duration_s:7.2f}  {c.file}")
    total = sum(c.duration_s for c in library.clips)
    print(
        f"{len(library.clips)} clips, {library.frame_count} frames at {library.fps:g} fps, "
        f"{total:.1f} s"
    )
    return 0


def _graph(library: Any, threshold: float | None, distances: Any = None) -> Any:
    from rig.errors import RigError
    from rig.library.graph import DEFAULT_THRESHOLD_M, build_graph

    if threshold is not None and not threshold > 0:
        raise RigError(f"--threshold must be a positive distance in metres, got {threshold}")
    return build_graph(library, threshold or DEFAULT_THRESHOLD_M, distances=distances)


def _describe_graph(graph: Any) -> str:
    return (
        f"motion graph: {graph.segment_count} segments ({graph.frames} frames, "
        f"{graph.frames / graph.library.fps:.1f} s) and {len(graph.transitions)} transitions "
        f"in the largest strongly connected component (of {graph.segments_total} segments, "
        f"{graph.candidates} transitions at {graph.threshold_m:g} m)"
    )


def _similarity(args: argparse.Namespace) -> int:
    import numpy as np

    from rig.errors import RigError
    from rig.library.distance import distance_matrix, window_clouds
    from rig.library.graph import library_distances
    from rig.library.index import load_library
    from rig.library.similarity_image import similarity_image

    if not str(args.output).lower().endswith(".png"):
        raise RigError(f"{args.output}: the similarity matrix is written as a .png")
    library = load_library(args.library)
    starts, d = library_distances(library)
    graph = _graph(library, args.threshold, (starts, d))
    source = graph.transitions.source
    target = graph.transitions.target
    if args.clips:
        a, b = (library.clip_index(n) for n in args.clips)
        rows = starts[library.clip_of[starts] == a]
        cols = starts[library.clip_of[starts] == b]
        if not len(rows) or not len(cols):
            raise RigError(f"{args.clips}: a clip is shorter than the comparison window")
        k = graph.window
        d = distance_matrix(
            window_clouds(library.positions, rows, k), window_clouds(library.positions, cols, k)
        )
        pick = np.isin(source, rows) & np.isin(target, cols)
        marks = np.stack([source[pick] - rows[0], target[pick] - cols[0]], axis=1)
        row_bounds = col_bounds = np.zeros(0, np.int64)
    else:
        # transitions start at window starts: their rows and columns in the matrix
        marks = np.stack([np.searchsorted(starts, source), np.searchsorted(starts, target)], 1)
        first = np.searchsorted(starts, library.clip_starts[1:-1])
        row_bounds = col_bounds = first
    similarity_image(args.output, np.sqrt(d), row_bounds, col_bounds, marks)
    print(f"wrote {args.output}: {d.shape[0]} x {d.shape[1]} windows, {len(marks)} transitions")
    print(_describe_graph(graph))
    return 0


def _check_output(path: str) -> str:
    from rig.errors import RigError

    suffix = path.lower().rsplit(".", 1)[-1] if "." in path else ""
    if suffix not in ("bvh", "glb"):
        raise RigError(f"{path}: write the motion as .bvh or .glb")
    return suffix


def _write_motion(path: str, motion: Any) -> None:
    """Write a SynthesizedMotion on the default character (BVH: its skeleton; .glb: with its
    mesh)."""
    import numpy as np

    from rig.animation import Animation
    from rig.formats import default_character, save_bvh, save_gltf

    character = default_character()
    sk = character.skeleton
    t = np.repeat(sk.rest_translations[None], len(motion.root), axis=0)
    t[:, 0] = motion.root
    if _check_output(path) == "bvh":
        save_bvh(path, sk, (t, motion.rotations), fps=motion.fps)
    else:
        clip = Animation.from_frames(
            "library walk", motion.fps, t, motion.rotations, list(sk.names), [0]
        )
        save_gltf(path, character, [clip])


def _describe_motion(path: str, graph: Any, motion: Any) -> str:
    from rig.library.contacts import foot_skating
    from rig.library.features import world_positions

    positions = world_positions(graph.library.skeleton, motion.rotations, motion.root)
    skate = foot_skating(graph.library.skeleton, positions, motion.fps)
    return (
        f"wrote {path}: {len(motion.root)} frames ({motion.duration_s:.1f} s at "
        f"{motion.fps:g} fps), {len(motion.blend_starts)} transitions, foot skating "
        f"{skate:.3f} m/s"
    )


def _walk(args: argparse.Namespace) -> int:
    from rig.library.index import load_library
    from rig.library.synthesis import random_walk

    _check_output(args.output)
    graph = _graph(load_library(args.library), args.threshold)
    print(_describe_graph(graph))
    motion = random_walk(graph, args.seconds, seed=args.seed)
    _write_motion(args.output, motion)
    print(_describe_motion(args.output, graph, motion))
    return 0


def _follow(args: argparse.Namespace) -> int:
    import numpy as np

    from rig.library.index import load_library
    from rig.library.synthesis import follow_path, read_path

    _check_output(args.output)
    points = read_path(args.path, svg_scale=args.svg_scale)
    graph = _graph(load_library(args.library), args.threshold)
    print(_describe_graph(graph))
    motion = follow_path(graph, points)
    _write_motion(args.output, motion)
    print(_describe_motion(args.output, graph, motion))
    deviation = _path_deviation(points, motion.root[:, [0, 2]])
    end = np.linalg.norm(motion.root[-1, [0, 2]] - points[-1])
    print(f"path: {deviation:.2f} m largest distance from the path, ends {end:.2f} m from its end")
    return 0


def _path_deviation(points: Any, xz: Any) -> float:
    """Metres: the largest distance of the floor points xz (T, 2) from the polyline points
    (P, 2)."""
    import numpy as np

    a, b = points[:-1], points[1:]
    d = b - a
    t = np.clip(
        np.einsum("tpk,pk->tp", xz[:, None] - a[None], d) / np.einsum("pk,pk->p", d, d), 0, 1
    )
    nearest = a[None] + t[..., None] * d[None]
    return float(np.linalg.norm(xz[:, None] - nearest, axis=-1).min(axis=1).max())


def _search(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from rig.errors import RigError
    from rig.library.index import load_library
    from rig.library.search import search_library

    if args.top < 1:
        raise RigError(f"--top must be at least 1, got {args.top}")
    library = load_library(args.library)
    query = Path(args.query)
    if not query.is_file():
        raise FileNotFoundError(2, "No such file or directory", str(query))
    if query.suffix.lower() == ".mcap":
        rotations, root, driven = _take_query(query, library)
    else:
        from rig.formats import default_character
        from rig.formats.posing import foot_contacts
        from rig.library.features import clip_motions

        clip = clip_motions(
            query, library.skeleton, library.fps, foot_contacts(default_character())
        )[0]
        rotations, root, driven = clip.rotations, clip.root, clip.matched_joints
    if args.joints:
        names = [n.strip() for n in args.joints.split(",") if n.strip()]
        unknown = [n for n in names if n not in library.skeleton.names]
        if unknown:
            raise RigError(
                f"--joints: no joint {', '.join(unknown)} in the library's skeleton (it has "
                f"{', '.join(library.skeleton.names)})"
            )
        driven = np.isin(np.array(library.skeleton.names), names)
    matches = search_library(library, rotations, root, driven, top=args.top)
    used = [n for n, d in zip(library.skeleton.names, driven, strict=True) if d]
    print(f"query {query.name}: {len(root) / library.fps:.2f} s, driven bones: {', '.join(used)}")
    width = max(len(m.name) for m in matches)
    print(f"rank  {'clip':<{width}}  start s  end s  score m")
    for rank, m in enumerate(matches, start=1):
        print(f"{rank:4d}  {m.name:<{width}}  {m.start_s:7.2f}  {m.end_s:5.2f}  {m.score_m:7.4f}")
    return 0


def _take_query(path: Any, library: Any) -> tuple[Any, Any, Any]:
    """A take posed on the default character at the library's rate, without pins (the
    puppet's own bones): local rotations (T, J, 4), root (T, 3), driven (J,) bool (the bones
    whose rotation leaves the rest pose at some frame: the ones the puppet drives)."""
    import numpy as np

    from device.recording import Take, decode_take
    from rig.errors import FormatError, RigError
    from rig.session import frame_times_ns, load_take_character, take_channels, take_poses
    from rig.transforms import quat_angle

    with Take.open(path) as take:
        character, _ = load_take_character("default", take)
        if tuple(character.skeleton.names) != tuple(library.skeleton.names):
            raise RigError(f"{library.path}: the library is not on the default character")
        decoded = decode_take(take, take.start_ns, take.end_ns + 1)
        if not decoded.segments:
            raise FormatError(f"{path}: the take holds no samples")
        frame_ns = frame_times_ns(take.start_ns, take.end_ns, library.fps)
        keys, _ = take_channels(decoded)
        poses = take_poses(character, take, decoded, frame_ns, keys, pins=False)
    rest = character.skeleton.rest_rotations[None]
    moved = quat_angle(poses.local_rotations, np.broadcast_to(rest, poses.local_rotations.shape))
    driven = np.any(moved > 1e-6, axis=0)
    return poses.local_rotations, poses.root_translation, driven
