"""Keyed animations in and out of glTF and BVH.

glTF (`save_keys_gltf`): the character (`rig.formats.save_gltf`) with one clip whose keys are
the keys, not frames: per bone one rotation sampler (and the root one translation sampler)
with the bone's key times as its input. A bone whose keys share one mode is written in that
mode (step: STEP, linear: LINEAR, cubic: CUBICSPLINE with the monotone tangents of
`rig.animate.curves`, so any glTF player draws the same curve). A bone that mixes modes is
written as CUBICSPLINE with each segment's tangents chosen for its mode: cubic segments the
monotone tangents, linear segments the chord (a straight line, normalised: nlerp rather than
slerp for rotations), step segments zero tangents (an eased segment: glTF has no way to hold
inside a cubic sampler). The exact modes of such bones are kept in the clip's
`extras.tangible_rig.interpolation` ({bone: "slc..." one letter per key}; also for a bone
whose last key alone differs, a mode no sampler shows), which
`load_keys_gltf` reads back; other tools see the CUBICSPLINE curve.

BVH (`save_keys_bvh`) has one frame rate and no keys: the curve is evaluated at the
project's fps from 0 to the last key and written frame by frame (`rig.formats.save_bvh`).

`load_keys_gltf` puts a glTF clip's keys on the timeline: each rotation channel's key times
and values become the bone's keys (its mode: STEP step, LINEAR linear, CUBICSPLINE cubic,
the file's tangents replaced by ours), the root's translation channel joins the root's keys
(at a time only one of its channels has a key the other is evaluated there). Translation
channels of other joints and scale channels are not keys here: those that move are named in
the returned notes.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.animate.curves import BoneCurve, CompiledKeys
from rig.animate.keys import DEFAULT_FPS, INTERPOLATIONS, Interpolation, Key, KeyedAnimation
from rig.animation import Animation, Channel
from rig.character import Character
from rig.errors import FormatError
from rig.formats.gltf.container import CHUNK_JSON, GLB_MAGIC
from rig.skeleton import Skeleton

__all__ = ["KeysImport", "keyed_clip", "load_keys_gltf", "save_keys_bvh", "save_keys_gltf"]

_GLTF_MODE = {"step": "STEP", "linear": "LINEAR", "cubic": "CUBICSPLINE"}
_OUR_MODE: dict[str, Interpolation] = {"STEP": "step", "LINEAR": "linear", "CUBICSPLINE": "cubic"}
_LETTER = {"step": "s", "linear": "l", "cubic": "c"}
_FROM_LETTER: dict[str, Interpolation] = {"s": "step", "l": "linear", "c": "cubic"}
EXTRAS_KEY = "tangible_rig"


def _segment_modes(curve: BoneCurve) -> set[int]:
    modes = curve.modes[:-1] if len(curve.modes) > 1 else curve.modes
    return set(int(m) for m in modes)


def _mixed_hermite(curve: BoneCurve) -> np.ndarray:
    """(N, 3, k) in-tangent, value, out-tangent per key for a bone mixing modes: each
    segment's tangents by its mode (module docstring)."""
    v, m, t = curve.values, curve.tangents, curve.times
    chord = np.diff(v, axis=0) / np.diff(t)[:, None]  # (N-1, k)
    out = np.stack([m, v, m], axis=1).copy()
    for s, mode in enumerate(curve.modes[:-1]):
        name = INTERPOLATIONS[int(mode)]
        slope = (
            chord[s] if name == "linear" else (np.zeros_like(chord[s]) if name == "step" else None)
        )
        if slope is not None:
            out[s, 2] = slope  # out-tangent of the segment's first key
            out[s + 1, 0] = slope  # in-tangent of its last
    return out


def _channel(joint: str, path: str, curve: BoneCurve, cols: slice) -> Channel:
    """The glTF channel of `curve`'s columns `cols` (module docstring)."""
    modes = _segment_modes(curve)
    values = curve.values[:, cols]
    if len(modes) == 1:
        name = INTERPOLATIONS[modes.pop()]
        if name == "cubic":
            m = curve.tangents[:, cols]
            return Channel(
                joint, path, curve.times, np.stack([m, values, m], axis=1), "CUBICSPLINE"
            )
        return Channel(joint, path, curve.times, values, _GLTF_MODE[name])
    hermite = _mixed_hermite(curve)[:, :, cols]
    return Channel(joint, path, curve.times, hermite, "CUBICSPLINE")


def keyed_clip(compiled: CompiledKeys) -> tuple[Animation, dict[str, str]]:
    """The glTF clip of the keys (rig.animation.Animation: STEP/LINEAR/CUBICSPLINE channels
    with the keys' times) and the modes of the bones whose keys are not all of one mode
    ({bone: one letter per key}, for the clip's extras)."""
    anim = compiled.animation
    channels: list[Channel] = []
    mixed: dict[str, str] = {}
    for j, curve in enumerate(compiled.curves):
        if curve is None:
            continue
        name = anim.joint_names[j]
        channels.append(_channel(name, "rotation", curve, slice(0, 4)))
        if j == anim.root:
            channels.append(_channel(name, "translation", curve, slice(4, 7)))
        letters = "".join(_LETTER[k.interpolation] for k in anim.tracks[j])
        if len(set(letters)) > 1:  # the sampler's one mode does not say every key's
            mixed[name] = letters
    if not channels:
        raise FormatError(f"animation {anim.name!r} has no keys to export; capture a key first")
    return Animation(anim.name, tuple(channels)), mixed


def _set_glb_extras(path: Path, name: str, extras: dict) -> None:
    """Add `extras` to the animation called `name` in the GLB at `path` (its JSON chunk is
    rewritten; the binary chunk is kept as it is)."""
    data = path.read_bytes()
    magic, version, _total = struct.unpack_from("<4sII", data, 0)
    length, kind = struct.unpack_from("<II", data, 12)
    if magic != GLB_MAGIC or kind != CHUNK_JSON:
        raise FormatError(f"{path}: not the GLB save_gltf writes")
    doc = json.loads(data[20 : 20 + length])
    for anim in doc.get("animations", []):
        if anim.get("name") == name:
            anim["extras"] = extras
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * ((4 - len(text) % 4) % 4)
    rest = data[20 + length :]
    head = struct.pack("<4sII", GLB_MAGIC, version, 12 + 8 + len(text) + len(rest))
    path.write_bytes(head + struct.pack("<II", len(text), CHUNK_JSON) + text + rest)


def save_keys_gltf(path: str | Path, character: Character, compiled: CompiledKeys) -> Path:
    """The character and its keyed clip as a .glb (module docstring)."""
    from rig.formats import save_gltf

    path = Path(path)
    clip, mixed = keyed_clip(compiled)
    save_gltf(path, character, [clip])
    if mixed:
        _set_glb_extras(path, clip.name, {EXTRAS_KEY: {"interpolation": mixed}})
    return path


def save_keys_bvh(path: str | Path, compiled: CompiledKeys) -> Path:
    """The keyed curve sampled at the project's fps, 0 s to the last key, as BVH."""
    from rig.formats import save_bvh

    anim = compiled.animation
    sk = compiled.skeleton
    if not anim.key_count:
        raise FormatError(f"animation {anim.name!r} has no keys to export; capture a key first")
    frames = int(round(anim.end_s * anim.fps)) + 1
    times = np.arange(frames) / anim.fps
    rotations, root = compiled.evaluate(times)
    translations = np.repeat(sk.rest_translations[None], frames, axis=0)
    translations[:, anim.root] = root
    return save_bvh(path, sk, (translations, rotations), fps=anim.fps)


@dataclass(frozen=True)
class KeysImport:
    """What `load_keys_gltf` read: the keys and what of the clip could not become keys."""

    animation: KeyedAnimation
    clip: str
    notes: tuple[str, ...]


def _snapped(times: np.ndarray, fps: float) -> np.ndarray:
    """Key times (N,) seconds put back on the frame grid where float32 moved them off it."""
    frames = np.round(times * fps)
    return np.where(np.abs(times * fps - frames) < 1e-3, frames / fps, times)


def _keys(times: np.ndarray, values: np.ndarray, modes: list[Interpolation]) -> list[Key]:
    return [
        Key(float(t), tuple(float(x) for x in v[:4]), None, mode)  # type: ignore[arg-type]
        for t, v, mode in zip(times, values, modes, strict=True)
    ]


def keys_from_clip(
    clip: Animation, skeleton: Skeleton, fps: float = DEFAULT_FPS, modes: dict | None = None
) -> KeysImport:
    """The keys of glTF clip `clip` on `skeleton` (see the module docstring); `modes`: the
    clip's extras' per-key modes ({bone: letters}) where it has them."""
    modes = modes or {}
    index = {n: i for i, n in enumerate(skeleton.names)}
    roots = [j for j, p in enumerate(skeleton.parents) if p < 0]
    root = roots[0] if roots else 0
    tracks: list[tuple[Key, ...]] = [()] * skeleton.num_joints
    notes: list[str] = []
    dropped: dict[str, list[str]] = {}  # path -> joints whose moving channel is not keyed
    by_joint = {
        (ch.joint, ch.path): Channel(
            ch.joint, ch.path, _snapped(ch.times, fps), ch.values, ch.interpolation
        )
        for ch in clip.channels
    }
    for (joint, path), ch in by_joint.items():
        j = index.get(joint) if isinstance(joint, str) else int(joint)
        if j is None:
            notes.append(f"channel {joint}/{path}: no such joint in the skeleton")
            continue
        if path == "scale" or (path == "translation" and j != root):
            held = ch.values[:, 1] if ch.interpolation == "CUBICSPLINE" else ch.values
            if np.ptp(held, axis=0).max() > 1e-6:  # a channel that holds one value loses nothing
                dropped.setdefault(path, []).append(skeleton.names[j])
            continue
        if path != "rotation":
            continue
        values = ch.values[:, 1] if ch.interpolation == "CUBICSPLINE" else ch.values
        letters = modes.get(skeleton.names[j])
        mode_list: list[Interpolation] = (
            [_FROM_LETTER[c] for c in letters]
            if isinstance(letters, str)
            and len(letters) == len(ch.times)
            and set(letters) <= set(_FROM_LETTER)
            else [_OUR_MODE[ch.interpolation]] * len(ch.times)
        )
        keys = _keys(ch.times, values, mode_list)
        if j == root:
            keys = _with_root_translation(
                keys, by_joint.get((joint, "translation")), ch, skeleton, j
            )
        tracks[j] = tuple(keys)
    root_name = skeleton.names[root]
    if not tracks[root] and (root_name, "translation") in by_joint:
        tr = by_joint[(root_name, "translation")]
        rest = skeleton.rest_rotations[root]
        times = tr.times
        values = np.repeat(rest[None], len(times), axis=0)
        keys = _keys(times, values, [_OUR_MODE[tr.interpolation]] * len(times))
        tracks[root] = tuple(_with_root_translation(keys, tr, None, skeleton, root))
    for path, joints in dropped.items():
        shown = ", ".join(joints[:4]) + (f" and {len(joints) - 4} more" if len(joints) > 4 else "")
        notes.append(
            f"the {path} of {shown} moves in the clip but is not keyed here (keys hold "
            "rotations and the root's translation)"
        )
    anim = KeyedAnimation(tuple(skeleton.names), tuple(tracks), root, fps, clip.name)
    return KeysImport(anim, clip.name, tuple(notes))


def _with_root_translation(
    keys: list[Key], translation: Channel | None, rotation: Channel | None, sk: Skeleton, root: int
) -> list[Key]:
    """The root's keys with translations: at the union of both channels' key times."""
    rest = tuple(float(x) for x in sk.rest_translations[root])
    if translation is None:
        return [Key(k.time, k.rotation, rest, k.interpolation) for k in keys]  # type: ignore[arg-type]
    times = np.union1d([k.time for k in keys], translation.times)
    pos = translation.sample(times)
    rot = rotation.sample(times) if rotation is not None else None
    by_time = {k.time: k for k in keys}
    out = []
    for i, t in enumerate(times):
        k = by_time.get(float(t))
        q = k.rotation if k is not None else tuple(float(x) for x in rot[i])  # type: ignore[index]
        mode = k.interpolation if k is not None else _OUR_MODE[translation.interpolation]
        out.append(Key(float(t), q, tuple(float(x) for x in pos[i]), mode))  # type: ignore[arg-type]
    return out


def _extras_modes(extras: object) -> dict:
    """{bone: letters} of a clip's `extras.tangible_rig.interpolation`, {} when it has none
    (a file from another tool); malformed entries are left to `keys_from_clip` to ignore."""
    ours = extras.get(EXTRAS_KEY) if isinstance(extras, dict) else None
    modes = ours.get("interpolation") if isinstance(ours, dict) else None
    return modes if isinstance(modes, dict) else {}


def load_keys_gltf(
    path: str | Path, skeleton: Skeleton, clip: str | int = 0, fps: float = DEFAULT_FPS
) -> KeysImport:
    """The keys of clip `clip` (name or index) of the glTF file `path`, on `skeleton` (the
    character being animated: joints matched by name)."""
    from rig.formats import load_gltf
    from rig.formats.gltf import read_document

    path = Path(path)
    character = load_gltf(path)
    if not character.animations:
        raise FormatError(f"{path}: has no animation to put on the timeline")
    names = [a.name for a in character.animations]
    if isinstance(clip, int):
        if not 0 <= clip < len(names):
            raise FormatError(f"{path}: no animation {clip}; it has {len(names)}")
        i = clip
    elif clip in names:
        i = names.index(clip)
    else:
        raise FormatError(f"{path}: no animation {clip!r}; it has {', '.join(names)}")
    modes: dict = {}
    for raw in read_document(path).json.get("animations") or []:
        if isinstance(raw, dict) and raw.get("name") == names[i]:
            modes = _extras_modes(raw.get("extras"))
    return keys_from_clip(character.animations[i], skeleton, fps, modes)
