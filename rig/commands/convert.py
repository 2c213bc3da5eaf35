"""`rig convert`: motions between BVH and glTF, optionally retargeted onto a character."""

from __future__ import annotations

import argparse

HELP = "convert motion between BVH and glTF (.glb), optionally onto a --character"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="a .bvh, .glb or .gltf file with motion")
    parser.add_argument("-o", "--output", required=True, help="output: .bvh or .glb")
    parser.add_argument(
        "--character",
        metavar="C",
        help="retarget onto this character (.glb/.gltf or 'default'); a .glb output then "
        "carries its mesh",
    )
    parser.add_argument(
        "--animation", metavar="NAME|INDEX", help="which clip of a glTF input (default: first)"
    )
    parser.add_argument(
        "--fps", type=float, help="frame rate of the output (default: the input's, or 30)"
    )
    parser.add_argument("--order", default="ZYX", help="BVH rotation channel order (default ZYX)")
    parser.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="multiply BVH input lengths (e.g. 0.056444 for CMU units -> metres)",
    )
    parser.add_argument(
        "--no-ground",
        action="store_true",
        help="with --character: keep the source's root height (by default each frame stands "
        "the character's lowest sole on the floor, as the live foot pins do; jumps stay jumps)",
    )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rig.character import Character
    from rig.errors import FormatError
    from rig.formats import load_character, save_bvh, save_gltf
    from rig.formats.bvh import load_bvh
    from rig.formats.posing import foot_contacts, motion_on_skeleton, pick_animation

    src = Path(args.input)
    out = Path(args.output)
    suffix = out.suffix.lower()
    if suffix not in (".bvh", ".glb"):
        raise FormatError(f"{out}: cannot write {out.suffix or 'that'}; use .bvh or .glb")
    if args.no_ground and not args.character:
        raise FormatError(
            "--no-ground goes with --character (only a retargeted motion is grounded)"
        )
    if args.fps is not None and args.fps <= 0:
        raise FormatError(f"--fps must be positive, got {args.fps}")
    if src.suffix.lower() == ".bvh":
        sk, clip, fps_in = load_bvh(src, scale=args.scale)
        motion_skeleton, fps_in = sk, fps_in
        if args.animation not in (None, "0", clip.name):
            raise FormatError(f"{src}: a BVH file has one motion; drop --animation")
    else:
        source = load_character(src)  # keeps its meshes for a .glb output
        motion_skeleton = source.skeleton
        clip = pick_animation(source.animations, args.animation, str(src))
        fps_in = None
    fps = args.fps or fps_in or 30.0

    if args.character:
        target = load_character(args.character)
        ground = not args.no_ground
        anim = motion_on_skeleton(
            motion_skeleton, clip, target.skeleton, fps, ground=ground,
            contacts=foot_contacts(target) if ground else None,
        )  # fmt: skip
    elif src.suffix.lower() == ".bvh":
        target = Character(src.stem, motion_skeleton, [], [])
        anim = clip
    else:
        target = source
        anim = clip
    if suffix == ".bvh":
        save_bvh(out, target.skeleton, anim, fps=fps, order=args.order)
        frames = len(anim.frame_times(fps))
        print(f"wrote {out}: {target.skeleton.num_joints} joints, {frames} frames at {fps:g} fps")
    else:
        if args.fps is not None or fps_in is not None:
            # resample (BVH input, or an explicit rate) so the clip has one key per frame
            times = anim.frame_times(fps)
            tr, rot, _ = anim.sample_frames(target.skeleton, times)
            from rig.animation import Animation

            anim = Animation.from_frames(
                anim.name,
                fps,
                tr,
                rot,
                joints=list(target.skeleton.names),
                translation_joints=_translated(anim, target.skeleton),
            )
        save_gltf(out, target, animations=[anim])
        print(
            f"wrote {out}: {target.skeleton.num_joints} joints, {target.num_vertices} vertices, "
            f"animation {anim.name!r} ({anim.duration:.3f} s, {len(anim.channels)} channels)"
        )
    return 0


def _translated(anim, skeleton) -> list[int]:
    """Joint indices that the clip moves by translation."""
    index = {n: i for i, n in enumerate(skeleton.names)}
    out = []
    for ch in anim.channels:
        if ch.path != "translation":
            continue
        j = ch.joint if isinstance(ch.joint, int) else index.get(ch.joint)
        if j is not None and j not in out:
            out.append(int(j))
    return out
