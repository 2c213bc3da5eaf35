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
from typing import TextIO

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
    and joint world positions are kept); scales are not written. `BvhWriter` writes the same
    file frame block by frame block."""
    path = Path(path)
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
    frames = BvhFrames(path, skeleton, order)
    frames.check(rotations)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as file:
        writer = BvhWriter(
            file, frames, frames=len(rotations), fps=fps,
            translated=frames.animated_translations(translations),
        )  # fmt: skip
        writer.write(translations, rotations)
    return path


class BvhFrames:
    """The joint frames of a skeleton in a BVH file, built once: BVH has no rest rotations, so
    every joint is expressed in a frame that is model-axis aligned at rest (F'_j = F_j G_j^-1
    with G_j the joint's rest world rotation), so that the file's rest pose is the skeleton's
    and world positions are unchanged: r'_j = G_p r_j G_j^-1, t'_j = G_p t_j.

    rest_world (J, 4) G_j; parent (J, 4) G_p (identity at roots); offsets (J, 3) metres, the
    rest translations in the file's frames; order the rotation channel order ("ZYX": R = Rz
    Ry Rx, intrinsic)."""

    def __init__(self, path: Path, skeleton: Skeleton, order: str = "ZYX") -> None:
        order = order.upper()
        if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
            raise FormatError(
                f"{path}: BVH rotation order must be a permutation of XYZ, got {order!r}"
            )
        self.path = path
        self.skeleton = skeleton
        self.order = order
        j_count = skeleton.num_joints
        rest_world = np.zeros((j_count, 4))
        for j in range(j_count):
            p = skeleton.parents[j]
            r = skeleton.rest_rotations[j]
            rest_world[j] = r if p < 0 else quat_mul(rest_world[p], r)
        self.rest_world = rest_world
        self.parent = np.where(
            (skeleton.parents >= 0)[:, None],
            rest_world[np.maximum(skeleton.parents, 0)],
            [0, 0, 0, 1.0],
        )
        self.offsets = quat_rotate(self.parent, skeleton.rest_translations)

    def check(self, rotations: np.ndarray) -> None:
        """FormatError unless `rotations` is (T, J, 4) of this skeleton's J joints."""
        j_count = rotations.shape[1] if rotations.ndim == 3 else -1
        if j_count != self.skeleton.num_joints:
            raise FormatError(
                f"{self.path}: frames have {j_count} joints, the skeleton "
                f"{self.skeleton.num_joints}"
            )

    def translations(self, local: np.ndarray) -> np.ndarray:
        """Local translations (T, J, 3) -> the file's (T, J, 3)."""
        return quat_rotate(self.parent[None], local)

    def animated_translations(self, local: np.ndarray) -> np.ndarray:
        """(J,) bool: the joints whose translation in the frames `local` (T, J, 3) leaves its
        rest offset (they get position channels beside the roots')."""
        size = max(float(np.abs(self.offsets).max(initial=0.0)), 1e-9)
        moved = np.abs(self.translations(local) - self.offsets[None]) > 1e-9 * size
        return np.any(moved, axis=(0, 2))

    def euler_radians(self, rotations: np.ndarray) -> np.ndarray:
        """Local rotations (T, J, 4) -> the file's Euler angles (T, J, 3) radians in
        [-pi, pi], in channel order (not unwrapped)."""
        r = quat_mul(quat_mul(self.parent[None], rotations), quat_conjugate(self.rest_world)[None])
        return quat_to_euler(r, self.order, intrinsic=True)


def _fmt(v: float) -> str:
    # 9 significant digits: a round trip well inside 1e-6 of the skeleton's size; plain
    # decimals (no exponent), which every BVH reader parses.
    s = f"{v:.9g}"
    if "e" in s:
        s = f"{v:.12f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _motion_lines(data: np.ndarray) -> str:
    """Motion lines of `data` (n, K): each value as `_fmt` writes it, one line a row. The
    values `f"{v:.9g}"` prints plainly (1e-4 <= |v| < 9e8: no exponent, no "-0") take the
    fast way; zeros are "0"; the rest go through `_fmt`."""
    n, width = data.shape
    flat = data.ravel().tolist()  # Python floats format faster than numpy scalars
    cells = [f"{v:.9g}" for v in flat]
    size = np.abs(data.ravel())
    for i in np.flatnonzero(~((size >= 1e-4) & (size < 9e8))).tolist():
        v = flat[i]
        cells[i] = "0" if v == 0 else _fmt(v)
    return "".join(" ".join(cells[r * width : (r + 1) * width]) + "\n" for r in range(n))


def unwrap_rows(
    angles: np.ndarray, before: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """`np.unwrap(angles, axis=0)` (period 2 pi) of angles (T, ...) radians, taken in blocks:
    `before` is the state the block before returned (None for the first), so the blocks give
    the bytes of one call over all rows (the corrections are summed row after row, as
    `np.cumsum` does). Returns (unwrapped (T, ...), the state for the next block: the last
    row as given, the correction summed up to it)."""
    period = 2.0 * np.pi
    high, low = np.pi, -np.pi
    rows = angles if before is None else np.concatenate([before[0][None], angles])
    dd = np.diff(rows, axis=0)
    ddmod = np.mod(dd - low, period) + low
    # a step of exactly +pi stays +pi (np.unwrap's rule for the ambiguous boundary)
    np.copyto(ddmod, high, where=(ddmod == low) & (dd > 0))
    correction = ddmod - dd
    np.copyto(correction, 0, where=abs(dd) < high)
    out = np.array(angles, copy=True, dtype=np.float64)
    if before is None:
        summed = correction.cumsum(axis=0)
        out[1:] = angles[1:] + summed
        last = summed[-1] if len(summed) else np.zeros(angles.shape[1:])
    else:
        summed = np.concatenate([before[1][None], correction]).cumsum(axis=0)[1:]
        out[:] = angles + summed
        last = summed[-1] if len(summed) else before[1]
    return out, (np.array(angles[-1]) if len(angles) else before[0], last)  # type: ignore[index]


class BvhWriter:
    """A BVH file written frame block by frame block onto an open text `file`: the
    hierarchy and the MOTION header (`frames` frames at `fps`) now, the motion lines of
    each `write(translations, rotations)` after it; the bytes are those of `save_bvh` of all
    the frames at once (the Euler angles are unwrapped across blocks).

    translated (J,) bool: joints that get position channels beside the roots (see
    `BvhFrames.animated_translations`)."""

    def __init__(
        self,
        file: TextIO,
        joint_frames: BvhFrames,
        *,
        frames: int,
        fps: float,
        translated: np.ndarray,
    ) -> None:
        self._file = file
        self._frames = joint_frames
        skeleton = joint_frames.skeleton
        offsets = joint_frames.offsets
        rot_names = [f"{a}rotation" for a in joint_frames.order]
        out: list[str] = ["HIERARCHY"]
        # (joint, with its position) in file order: the columns of a motion line
        self._columns: list[tuple[int, bool]] = []

        def write(j: int, depth: int) -> None:
            pad = "\t" * depth
            off = " ".join(_fmt(v) for v in offsets[j])
            if _is_end_site(skeleton, j):
                out.extend([f"{pad}End Site", pad + "{", f"{pad}\tOFFSET {off}", pad + "}"])
                return
            root = skeleton.parents[j] < 0
            out.append(f"{pad}{'ROOT' if root else 'JOINT'} {skeleton.names[j]}")
            out.append(pad + "{")
            out.append(f"{pad}\tOFFSET {off}")
            positioned = bool(root or translated[j])
            if positioned:
                out.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {' '.join(rot_names)}")
            else:
                out.append(f"{pad}\tCHANNELS 3 {' '.join(rot_names)}")
            self._columns.append((j, positioned))
            for c in skeleton.children(j):
                write(c, depth + 1)
            out.append(pad + "}")

        for r in np.flatnonzero(skeleton.parents < 0):
            write(int(r), 0)
        out += ["MOTION", f"Frames: {frames}", f"Frame Time: {1.0 / fps:.8f}"]
        file.write("\n".join(out) + "\n")
        self._unwrap: tuple[np.ndarray, np.ndarray] | None = None

    def write(self, translations: np.ndarray, rotations: np.ndarray) -> None:
        """The motion lines of n frames: local translations (n, J, 3) metres and rotations
        (n, J, 4), the frames after those of the previous call."""
        self._frames.check(rotations)
        if not len(rotations):
            return
        moved = self._frames.translations(translations)
        radians, self._unwrap = unwrap_rows(self._frames.euler_radians(rotations), self._unwrap)
        euler = np.degrees(radians)
        columns: list[np.ndarray] = []
        for j, positioned in self._columns:
            if positioned:
                columns.append(moved[:, j])
            columns.append(euler[:, j])
        data = np.concatenate(columns, axis=1) if columns else np.zeros((len(rotations), 0))
        self._file.write(_motion_lines(data))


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
