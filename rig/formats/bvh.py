"""BioVision Hierarchy (.bvh) motion: a joint hierarchy with offsets, and per-frame channels.

Reading accepts any channel order per joint (rotations are intrinsic in the listed order, so
"Zrotation Xrotation Yrotation" is R = Rz Rx Ry), 3 or 6 channels (position channels on any
joint replace that joint's offset components), End Sites (kept as leaf joints named
"<parent>_end"), leaf joints without an End Site, CRLF line endings and tabs.

Units: BVH files carry none; `scale` multiplies every length (CMU files are in units of about
0.0564 m: `load_bvh(path, scale=0.056444)` gives metres).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rig.animation import Animation
from rig.errors import FormatError
from rig.skeleton import Skeleton, forward_kinematics
from rig.transforms import (
    quat_conjugate,
    quat_from_axis_angle,
    quat_mul,
    quat_rotate,
    quat_to_euler,
)

CMU_UNIT_METRES = 0.056444  # (1 / 0.45) * 2.54 / 100: CMU ASF length unit in metres
_AXES = {
    "X": np.array([1.0, 0.0, 0.0]),
    "Y": np.array([0.0, 1.0, 0.0]),
    "Z": np.array([0.0, 0.0, 1.0]),
}
_CHANNEL = re.compile(r"^([XYZ])(position|rotation)$", re.IGNORECASE)


class _Tokens:
    """Whitespace tokens of the hierarchy with their 1-based line numbers."""

    def __init__(self, path: Path, lines: list[str]) -> None:
        self.path = path
        self.items: list[tuple[str, int]] = []
        for n, line in enumerate(lines, start=1):
            for tok in line.replace("{", " { ").replace("}", " } ").split():
                self.items.append((tok, n))
        self.pos = 0

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def line(self) -> int:
        if self.pos < len(self.items):
            return self.items[self.pos][1]
        return self.items[-1][1] if self.items else 1

    def next(self, what: str) -> str:
        if self.pos >= len(self.items):
            raise FormatError(f"{self.path}: unexpected end of the HIERARCHY (expected {what})")
        tok = self.items[self.pos][0]
        self.pos += 1
        return tok

    def expect(self, word: str) -> None:
        line = self.line()
        tok = self.next(word)
        if tok.upper() != word.upper():
            raise FormatError(f"{self.path}:{line}: expected {word!r}, found {tok!r}")

    def number(self, what: str) -> float:
        line = self.line()
        tok = self.next(what)
        try:
            return float(tok)
        except ValueError:
            raise FormatError(f"{self.path}:{line}: {what}: {tok!r} is not a number") from None


def _parse_hierarchy(path: Path, tokens: _Tokens):
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    end_sites: list[bool] = []

    def joint(parent: int) -> None:
        name_parts = []
        while tokens.peek() not in (None, "{"):
            name_parts.append(tokens.next("a joint name"))
        name = " ".join(name_parts) or f"joint{len(names)}"
        line = tokens.line()
        tokens.expect("{")
        index = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append([0.0, 0.0, 0.0])
        channels.append([])
        end_sites.append(False)
        while True:
            tok = tokens.peek()
            if tok is None:
                raise FormatError(f"{path}:{line}: joint {name!r} is not closed with '}}'")
            up = tok.upper()
            if up == "OFFSET":
                tokens.next("OFFSET")
                offsets[index] = [tokens.number(f"OFFSET of {name!r}") for _ in range(3)]
            elif up == "CHANNELS":
                tokens.next("CHANNELS")
                cline = tokens.line()
                n = tokens.number(f"CHANNELS count of {name!r}")
                if n != int(n) or not 0 <= n <= 9:
                    raise FormatError(f"{path}:{cline}: bad CHANNELS count {n} for {name!r}")
                chans = [tokens.next("a channel name") for _ in range(int(n))]
                for c in chans:
                    if not _CHANNEL.match(c):
                        raise FormatError(
                            f"{path}:{cline}: joint {name!r}: unknown channel {c!r} "
                            "(expected Xposition ... Zrotation)"
                        )
                channels[index] = [c[0].upper() + c[1:].lower() for c in chans]
            elif up in ("JOINT", "ROOT"):
                tokens.next("JOINT")
                joint(index)
            elif up == "END":
                tokens.next("End")
                tokens.expect("Site")
                eline = tokens.line()
                tokens.expect("{")
                end_index = len(names)
                names.append(f"{name}_end")
                parents.append(index)
                channels.append([])
                end_sites.append(True)
                offsets.append([0.0, 0.0, 0.0])
                while tokens.peek() != "}":
                    if tokens.peek() is None:
                        raise FormatError(f"{path}:{eline}: End Site of {name!r} is not closed")
                    word = tokens.next("OFFSET")
                    if word.upper() != "OFFSET":
                        raise FormatError(f"{path}:{eline}: unexpected {word!r} in an End Site")
                    offsets[end_index] = [tokens.number("End Site OFFSET") for _ in range(3)]
                tokens.next("}")
            elif up == "}":
                tokens.next("}")
                return
            else:
                raise FormatError(f"{path}:{tokens.line()}: unexpected {tok!r} in joint {name!r}")

    tokens.expect("HIERARCHY")
    while (ahead := tokens.peek()) is not None and ahead.upper() == "ROOT":
        tokens.next("ROOT")
        joint(-1)
    if not names:
        raise FormatError(f"{path}: the HIERARCHY has no ROOT joint")
    # make names unique (End Site names can collide with real joints)
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        if n in seen:
            names[i] = f"{n}_{i}"
        seen[names[i]] = i
    return names, parents, np.array(offsets, dtype=np.float64), channels, end_sites


def load_bvh(path: str | Path, scale: float = 1.0) -> tuple[Skeleton, Animation, float]:
    """Read a BVH file -> (skeleton, animation, fps).

    The skeleton's rest pose is the hierarchy's offsets (times `scale`) with identity rotations;
    the animation has a rotation channel per joint with channels and a translation channel per
    joint with position channels, LINEAR keys at 1 / Frame Time frames per second."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig", errors="replace")
    except IsADirectoryError:
        raise FormatError(f"{path}: is a directory, not a BVH file") from None
    lines = text.splitlines()
    motion_line = next(
        (i for i, line in enumerate(lines) if line.strip().upper().startswith("MOTION")), None
    )
    if motion_line is None:
        raise FormatError(f"{path}: no MOTION section (is this a BVH file?)")
    try:
        names, parents, offsets, channels, end_sites = _parse_hierarchy(
            path, _Tokens(path, lines[:motion_line])
        )
    except RecursionError:
        raise FormatError(f"{path}: the joint hierarchy is nested too deeply") from None
    total = sum(len(c) for c in channels)

    # --- MOTION header
    i = motion_line + 1
    frames = frame_time = None
    while i < len(lines) and (frames is None or frame_time is None):
        line = lines[i].strip()
        i += 1
        if not line:
            continue
        key, _, value = line.partition(":")
        try:
            if key.strip().lower() == "frames":
                frames = int(value)
            elif key.strip().lower() == "frame time":
                frame_time = float(value)
            else:
                raise ValueError
        except ValueError:
            raise FormatError(
                f"{path}:{i}: expected 'Frames: N' and 'Frame Time: seconds', found {line!r}"
            ) from None
    if frames is None or frame_time is None:
        raise FormatError(f"{path}: the MOTION section lacks 'Frames:' or 'Frame Time:'")
    if frame_time <= 0 or not np.isfinite(frame_time):
        raise FormatError(f"{path}: Frame Time must be positive, got {frame_time}")
    if frames < 1:
        raise FormatError(f"{path}: the file has no frames (Frames: {frames})")

    # --- frame lines
    values: list[str] = []
    count = 0
    for n in range(i, len(lines)):
        parts = lines[n].split()
        if not parts:
            continue
        if len(parts) != total:
            raise FormatError(
                f"{path}:{n + 1}: motion frame {count} has {len(parts)} values, expected "
                f"{total} (the sum of the CHANNELS counts)"
            )
        count += 1
        values.extend(parts)
    if count != frames:
        raise FormatError(
            f"{path}: the header says {frames} frames but the file has {count} "
            "(truncated or extra lines)"
        )
    try:
        data = np.array(values, dtype=np.float64).reshape(frames, total)
    except ValueError:
        raise FormatError(
            f"{path}: a motion line contains something that is not a number"
        ) from None
    if not np.all(np.isfinite(data)):
        raise FormatError(f"{path}: the motion contains non-finite values")

    # --- channels -> local pose
    j_count = len(names)
    rest = offsets * scale
    translations = np.repeat(rest[None], frames, axis=0)
    rotations = np.zeros((frames, j_count, 4))
    rotations[..., 3] = 1.0
    col = 0
    moving: list[int] = []
    for j, chans in enumerate(channels):
        q = None
        for c in chans:
            axis, kind = c[0], c[1:].lower()
            v = data[:, col]
            col += 1
            if kind == "position":
                translations[:, j, "XYZ".index(axis)] = v * scale
                if j not in moving:
                    moving.append(j)
            else:
                qa = quat_from_axis_angle(_AXES[axis], np.radians(v))
                q = qa if q is None else quat_mul(q, qa)  # intrinsic: listed order, left to right
        if q is not None:
            rotations[:, j] = q
    skeleton = _skeleton(names, parents, rest)
    animated = [j for j in range(j_count) if channels[j]]
    column = {j: k for k, j in enumerate(animated)}
    rot_joints = [j for j in animated if any(c.endswith("rotation") for c in channels[j])]
    anim = Animation.from_frames(
        path.stem,
        1.0 / frame_time,
        translations[:, animated],
        rotations[:, animated],
        joints=[names[j] for j in animated],
        translation_joints=[column[j] for j in moving],
    )
    # drop rotation channels of joints that only have position channels (rest rotation holds)
    keep = tuple(
        ch for ch in anim.channels if ch.path != "rotation" or names.index(ch.joint) in rot_joints
    )
    anim = Animation(anim.name, keep, anim.duration)
    return skeleton, anim, 1.0 / frame_time


def _skeleton(names: Sequence[str], parents: Sequence[int], rest: np.ndarray) -> Skeleton:
    """The skeleton of BVH offsets `rest` (J, 3): identity rest rotations, unit scales, bound
    at its rest pose."""
    j = len(names)
    rotations = np.tile([0.0, 0.0, 0.0, 1.0], (j, 1))
    scales = np.ones((j, 3))
    sk = Skeleton(tuple(names), np.array(parents, np.int32), rest, rotations, scales,
                  np.tile(np.eye(4), (j, 1, 1)))  # fmt: skip
    bind = forward_kinematics(sk, sk.rest_rotations)
    return Skeleton(sk.names, sk.parents, rest, rotations, scales, np.linalg.inv(bind))


def _is_end_site(skeleton: Skeleton, j: int) -> bool:
    return not skeleton.children(j) and skeleton.names[j].lower().endswith("_end")


def save_bvh(
    path: str | Path,
    skeleton: Skeleton,
    motion: Animation | tuple[np.ndarray | None, np.ndarray],
    fps: float | None = None,
    order: str = "ZYX",
) -> Path:
    """Write a BVH file.

    motion   an Animation (sampled at `fps` from its start to its duration), or frames
             (translations (T, J, 3) or None, rotations (T, J, 4)) of local pose at `fps`
    fps      frames per second (default: 30 for an Animation without a clear key rate)
    order    rotation channel order, e.g. "ZYX" writes "Zrotation Yrotation Xrotation"
             (intrinsic, R = Rz Ry Rx)
    Root joints get 6 channels, other joints 3 unless their translation is animated; leaf
    joints named "*_end" become End Sites. BVH has no rest rotations: joints are re-expressed
    in frames aligned with the model axes at rest (so the file's rest pose is the skeleton's
    and joint world positions are kept); scales are not written."""
    path = Path(path)
    order = order.upper()
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise FormatError(f"{path}: BVH rotation order must be a permutation of XYZ, got {order!r}")
    if isinstance(motion, Animation):
        if fps is None:
            fps = _key_rate(motion) or 30.0
        times = motion.frame_times(fps)
        translations, rotations, _ = motion.sample_frames(skeleton, times)
    else:
        if fps is None:
            raise FormatError(f"{path}: give fps when saving raw frames")
        trans_in, rotations = motion
        rotations = np.asarray(rotations, dtype=np.float64)
        t_count = len(rotations)
        translations = (
            np.repeat(skeleton.rest_translations[None], t_count, axis=0)
            if trans_in is None
            else np.asarray(trans_in, dtype=np.float64)
        )
    t_count, j_count = rotations.shape[:2]
    if j_count != skeleton.num_joints:
        raise FormatError(
            f"{path}: frames have {j_count} joints, the skeleton {skeleton.num_joints}"
        )
    # BVH has no rest rotations: express every joint in a frame that is model-axis aligned at
    # rest (F'_j = F_j G_j^-1 with G_j the joint's rest world rotation), so that the file's rest
    # pose is the skeleton's and world positions are unchanged:
    # r'_j = G_p r_j G_j^-1, t'_j = G_p t_j.
    rest_world = np.zeros((j_count, 4))
    for j in range(j_count):
        p = skeleton.parents[j]
        r = skeleton.rest_rotations[j]
        rest_world[j] = r if p < 0 else quat_mul(rest_world[p], r)
    parent_q = np.where(
        (skeleton.parents >= 0)[:, None],
        rest_world[np.maximum(skeleton.parents, 0)],
        [0, 0, 0, 1.0],
    )
    offsets = quat_rotate(parent_q, skeleton.rest_translations)
    translations = quat_rotate(parent_q[None], translations)
    rotations = quat_mul(quat_mul(parent_q[None], rotations), quat_conjugate(rest_world)[None])
    size = max(float(np.abs(offsets).max(initial=0.0)), 1e-9)
    moves = np.any(np.abs(translations - offsets[None]) > 1e-9 * size, axis=(0, 2))
    euler = np.degrees(np.unwrap(quat_to_euler(rotations, order, intrinsic=True), axis=0))
    rot_names = [f"{a}rotation" for a in order]
    columns: list[np.ndarray] = []
    out: list[str] = ["HIERARCHY"]

    def fmt(v: float) -> str:
        # 9 significant digits: a round trip well inside 1e-6 of the skeleton's size; plain
        # decimals (no exponent), which every BVH reader parses.
        s = f"{v:.9g}"
        if "e" in s:
            s = f"{v:.12f}".rstrip("0").rstrip(".")
        return "0" if s in ("-0", "") else s

    def write(j: int, depth: int) -> None:
        pad = "\t" * depth
        if _is_end_site(skeleton, j):
            out.append(f"{pad}End Site")
            out.append(pad + "{")
            off = " ".join(fmt(v) for v in offsets[j])
            out.append(f"{pad}\tOFFSET {off}")
            out.append(pad + "}")
            return
        root = skeleton.parents[j] < 0
        out.append(f"{pad}{'ROOT' if root else 'JOINT'} {skeleton.names[j]}")
        out.append(pad + "{")
        off = " ".join(fmt(v) for v in offsets[j])
        out.append(f"{pad}\tOFFSET {off}")
        if root or moves[j]:
            out.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {' '.join(rot_names)}")
            columns.append(translations[:, j])
        else:
            out.append(f"{pad}\tCHANNELS 3 {' '.join(rot_names)}")
        columns.append(euler[:, j])
        for c in skeleton.children(j):
            write(c, depth + 1)
        out.append(pad + "}")

    for r in np.flatnonzero(skeleton.parents < 0):
        write(int(r), 0)
    data = np.concatenate(columns, axis=1) if columns else np.zeros((t_count, 0))
    out.append("MOTION")
    out.append(f"Frames: {t_count}")
    out.append(f"Frame Time: {1.0 / fps:.8f}")
    body = [" ".join(fmt(v) for v in row) for row in data]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out + body) + "\n", encoding="utf-8")
    return path


def _key_rate(anim: Animation) -> float | None:
    """The frame rate of a clip whose channels all have uniformly spaced keys, else None."""
    steps = []
    for ch in anim.channels:
        if len(ch.times) > 2:
            d = np.diff(ch.times)
            if np.ptp(d) > 1e-6 * d.mean():
                return None
            steps.append(d.mean())
    if not steps:
        return None
    return float(round(1.0 / float(np.median(steps)), 6))
