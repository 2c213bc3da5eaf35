"""glTF animations as `rig.animation.Animation`s: each channel that moves a joint's
translation, rotation or scale, its key times checked increasing (repeats dropped) and its
values re-expressed for a skeleton root that carries its non-joint ancestors' transform;
each `weights` channel of a mesh node with morph targets as a `MorphChannel` of its targets'
names (the first channel wins when two nodes instancing one mesh both animate it).
Samplers and key times shared among channels (exporters do) are read once.
"""

from __future__ import annotations

import numpy as np

from rig.animation import Animation, Channel, MorphChannel
from rig.formats.gltf.accessors import read_accessor
from rig.formats.gltf.document import GltfDocument, shown
from rig.skeleton import Skeleton
from rig.transforms import matrix_to_trs, quat_mul


def animated_nodes(doc: GltfDocument) -> set[int]:
    """The nodes an animation channel moves (translation, rotation or scale), its targets
    checked."""
    out = set()
    for ai, anim in enumerate(doc.table("animations")):
        for ci, ch in enumerate(doc.objects(anim, "channels", f"animations[{ai}]")):
            target = doc.obj(ch, "target", f"animations[{ai}].channels[{ci}]")
            if target is None:
                continue
            where = f"animations[{ai}].channels[{ci}].target"
            node = doc.ref(target, "node", where, "nodes")
            if node is not None and doc.string(target, "path", where) in (
                "translation",
                "rotation",
                "scale",
            ):
                out.add(node)
    return out


def _bake_parent(path: str, values: np.ndarray, parent: np.ndarray, cubic: bool) -> np.ndarray:
    """Channel values (N, k) or (N, 3, k) of a root joint re-expressed with its baked parent
    transform `parent` (4, 4) applied: M = parent @ T R S. Exact for a parent with uniform
    scale; interpolation commutes with these linear maps (tangents take the linear part)."""
    t, q, s = matrix_to_trs(parent)
    if path == "rotation":
        return quat_mul(np.broadcast_to(q, values.shape), values)
    if path == "scale":
        return values * np.abs(s).mean()
    out = values @ parent[:3, :3].T
    if cubic:
        out[:, 1] += parent[:3, 3]  # only the values move; tangents are directions
    else:
        out += parent[:3, 3]
    return out


def _key_times(doc: GltfDocument, inp: int, what: str, cache: dict):
    """(times (N,) float64 without repeats, which keys to keep (N0,) bool or None for all, N0)
    of sampler input accessor `inp`, checked once per accessor (exporters share key times
    among the channels of a clip). Repeated key times keep the first key of each run."""
    key = ("times", inp)
    if key not in cache:
        times = read_accessor(doc, inp, what + " input").astype(np.float64).reshape(-1)
        step = np.diff(times)
        if len(step) and step.min() < 0:
            raise doc.fail(f"{what}: key times are not increasing")
        if len(step) and not step.min() > 0:
            keep = np.concatenate([[True], step > 0])
            cache[key] = (times[keep], keep, len(times))
        else:
            cache[key] = (times, None, len(times))
    return cache[key]


def _sampler_keys(
    doc: GltfDocument,
    inp: int,
    out: int,
    path: str,
    interp: str,
    what: str,
    cache: dict,
    width: int = 0,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(times (N,), values (N, k) or (N, 3, k)) float64 of a sampler, checked, with repeated
    key times dropped; None for a sampler without keys. `width`: M, the morph targets of a
    weights sampler."""
    times, keep, n = _key_times(doc, inp, what, cache)
    values = read_accessor(doc, out, what + " output").astype(np.float64)
    if path == "weights":  # SCALAR, M weights per key (x 3 for CUBICSPLINE), M = `width`
        if values.ndim != 1 or len(values) % width:
            raise doc.fail(f"{what}: weights output must be SCALAR, {width} per key")
        values = values.reshape(-1, width)
    k = width if path == "weights" else 4 if path == "rotation" else 3
    values = values.reshape(len(values), -1)
    if values.shape[1] != k:
        raise doc.fail(f"{what}: {path} output must have {k} components")
    if interp == "CUBICSPLINE":
        if len(values) != 3 * n:
            raise doc.fail(f"{what}: CUBICSPLINE output needs 3 x {n} elements")
        values = values.reshape(n, 3, k)
    elif len(values) != n:
        raise doc.fail(f"{what}: {len(values)} output values for {n} key times")
    if n == 0:
        return None
    return times, values if keep is None else values[keep]


def _sampler(doc: GltfDocument, ch: dict, samplers: list[dict], where: str, cw: str, what: str):
    """(interpolation, input accessor, output accessor) of channel `ch`'s sampler, checked."""
    sampler_index = doc.integer(ch, "sampler", cw)
    if sampler_index is None or not 0 <= sampler_index < len(samplers):
        raise doc.fail(f"{what}: sampler {shown(ch.get('sampler'))} does not exist")
    sampler = samplers[sampler_index]
    sw = f"{where}.samplers[{sampler_index}]"
    interp = doc.string(sampler, "interpolation", sw, "LINEAR")
    if interp not in ("STEP", "LINEAR", "CUBICSPLINE"):
        raise doc.fail(f"{what}: unknown interpolation {interp!r}")
    inp = doc.ref(sampler, "input", sw, "accessors")
    out = doc.ref(sampler, "output", sw, "accessors")
    if inp is None or out is None:
        raise doc.fail(f"{sw} needs input and output")
    return interp, inp, out


def read_animation(
    doc: GltfDocument,
    ai: int,
    anim: dict,
    node_to_joint: np.ndarray,
    skeleton: Skeleton,
    baked: dict[int, np.ndarray] | None = None,
    node_morphs: dict[int, tuple[str, ...]] | None = None,
) -> Animation:
    """Animation `ai`: its joint channels, and its weights channels on the mesh nodes of
    `node_morphs` (node -> its mesh's morph target names)."""
    channels: list[Channel] = []
    morph_channels: list[MorphChannel] = []
    seen: set[tuple[int, str]] = set()
    driven: set[str] = set()
    cache: dict = {}
    where = f"animations[{ai}]"
    samplers = doc.objects(anim, "samplers", where)
    for ci, ch in enumerate(doc.objects(anim, "channels", where)):
        what = f"animation {ai} channel {ci}"
        cw = f"{where}.channels[{ci}]"
        target = doc.obj(ch, "target", cw)
        if target is None:
            continue
        node = doc.ref(target, "node", f"{cw}.target", "nodes")
        path = doc.string(target, "path", f"{cw}.target")
        if node is not None and path == "weights" and node_morphs and node in node_morphs:
            names = node_morphs[node]
            if driven.intersection(names):
                continue  # another node instancing the same mesh: its first channel drives it
            interp, inp, out = _sampler(doc, ch, samplers, where, cw, what)
            morph_key = (inp, out, path, interp, len(names))
            if morph_key not in cache:
                cache[morph_key] = _sampler_keys(
                    doc, inp, out, path, interp, what, cache, len(names)
                )
            keyed_weights = cache[morph_key]
            if keyed_weights is not None:
                driven.update(names)
                weight_times, weight_values = keyed_weights
                morph_channels.append(MorphChannel(names, weight_times, weight_values, interp))
            continue
        if node is None or path not in ("translation", "rotation", "scale"):
            continue  # weights of meshes without targets, pointer targets: not ours to play
        joint = int(node_to_joint[node])
        if joint < 0 or (joint, path) in seen:
            continue
        interp, inp, out = _sampler(doc, ch, samplers, where, cw, what)
        key = (inp, out, path, interp)
        if key not in cache:  # exporters share samplers and key times among many channels
            cache[key] = _sampler_keys(doc, inp, out, path, interp, what, cache)
        keyed = cache[key]
        if keyed is None:
            continue
        times, values = keyed
        seen.add((joint, path))
        if baked and joint in baked:
            values = _bake_parent(path, values, baked[joint], interp == "CUBICSPLINE")
        channels.append(Channel(skeleton.names[joint], path, times, values, interp))
    name = doc.string(anim, "name", where) or f"animation{ai}"
    return Animation(name, tuple(channels), morph_channels=tuple(morph_channels))
