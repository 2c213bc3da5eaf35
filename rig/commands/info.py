"""`rig info`: summarise a character, motion or mesh file."""

from __future__ import annotations

import argparse

HELP = "summarise a character or motion file (joints, meshes, weights, animations, bounds)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="a .glb/.gltf/.bvh/.obj/.ply/.stl file, or 'default'")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument("--joints", action="store_true", help="also list every joint")


def run(args: argparse.Namespace) -> int:
    import json

    from rig.formats.summary import summarize

    info = summarize(args.file)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    _print(info, args.joints)
    return 0


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"


def _print(info: dict, joints: bool) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    t = Table(title=f"{info['file']} ({info['kind']})", show_header=False, title_justify="left")
    t.add_column("", style="bold")
    t.add_column("")
    t.add_row("joints", str(info["joints"]))
    if info.get("roots"):
        t.add_row("roots", ", ".join(info["roots"]) + f"  (depth {info['depth']})")
    t.add_row("vertices", str(info["vertices"]))
    t.add_row("triangles", str(info["triangles"]))
    if info["meshes"]:
        t.add_row(
            "influences / vertex",
            f"max {info['influences_max']}, mean {info['influences_mean']:.2f}",
        )
    if "fps" in info:
        t.add_row("frame rate", f"{info['fps']:.3f} fps, {info.get('frames', 0)} frames")
    b = info["bounds"]
    t.add_row("bounds", f"{_vec(b['min'])} .. {_vec(b['max'])}")
    t.add_row("size", f"{_vec(b['size'])}, diagonal {b['diagonal']:.3f}")
    console.print(t)
    if info["meshes"]:
        m = Table(title="meshes", title_justify="left")
        for col in ("name", "vertices", "triangles", "influences max", "mean", "texture"):
            m.add_column(col, justify="left" if col in ("name", "texture") else "right")
        for mesh in info["meshes"]:
            tex = (
                "-" if mesh["texture"] is None else "x".join(str(v) for v in mesh["texture"][::-1])
            )
            m.add_row(
                mesh["name"],
                str(mesh["vertices"]),
                str(mesh["triangles"]),
                str(mesh["influences_max"]),
                f"{mesh['influences_mean']:.2f}",
                tex,
            )
        console.print(m)
    if info["animations"]:
        a = Table(title="animations", title_justify="left")
        for col in ("#", "name", "duration s", "channels", "T/R/S", "keys", "interpolation"):
            a.add_column(col, justify="left" if col in ("name", "interpolation") else "right")
        for i, anim in enumerate(info["animations"]):
            p = anim["channels_by_path"]
            a.add_row(
                str(i),
                anim["name"],
                f"{anim['duration']:.3f}",
                str(anim["channels"]),
                f"{p['translation']}/{p['rotation']}/{p['scale']}",
                str(anim["keys"]),
                ", ".join(anim["interpolation"]),
            )
        console.print(a)
    _print_morphs(console, info)
    if joints and info.get("joint_names"):
        j = Table(title="joints (bind positions)", title_justify="left")
        j.add_column("#", justify="right")
        j.add_column("name")
        j.add_column("position")
        for i, (n, p) in enumerate(
            zip(info["joint_names"], info["joint_bind_positions"], strict=True)
        ):
            j.add_row(str(i), n, _vec(p))
        console.print(j)


def _print_morphs(console, info: dict) -> None:
    """The morph targets of each mesh that has some, and the animations' weights channels."""
    from rich.table import Table

    morphed = [mesh for mesh in info["meshes"] if mesh.get("morph_targets")]
    if morphed:
        m = Table(title="morph targets", title_justify="left")
        for col in ("mesh", "count", "deltas", "names", "default weights"):
            m.add_column(col, justify="right" if col == "count" else "left")
        for mesh in morphed:
            m.add_row(
                mesh["name"],
                str(len(mesh["morph_targets"])),
                ", ".join(mesh["morph_attributes"]),
                ", ".join(mesh["morph_targets"]),
                ", ".join(f"{w:g}" for w in mesh["morph_default_weights"]),
            )
        console.print(m)
    rows = [
        (i, anim["name"], ch)
        for i, anim in enumerate(info["animations"])
        for ch in anim.get("weights_channels", [])
    ]
    if rows:
        w = Table(title="morph weights channels", title_justify="left")
        for col in ("#", "animation", "targets", "keys", "interpolation", "time s"):
            w.add_column(col, justify="right" if col in ("#", "keys") else "left")
        for i, name, ch in rows:
            w.add_row(
                str(i),
                name,
                ", ".join(ch["targets"]),
                str(ch["keys"]),
                ch["interpolation"],
                f"{ch['start']:.3f}..{ch['end']:.3f}",
            )
        console.print(w)
