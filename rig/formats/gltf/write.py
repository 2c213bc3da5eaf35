"""Writing a `Character` and its animation clips as binary glTF (.glb) with pygltflib, valid
for the Khronos validator: joint influences merged, sorted and renormalised in float32, unit
quaternions and normals in float32, no empty arrays or nulls in the JSON.

Morph targets: the meshes are the primitives of one glTF mesh, and glTF gives every primitive
of a mesh the same targets, so each primitive gets one target per name of
`Character.morph_names()` (zeros, an accessor without a bufferView, for names it lacks), the
mesh its default weights and `extras.targetNames`; an animation's `MorphChannel`s become the
mesh node's one `weights` channel (as they are when they cover every target with one key
array; resampled at the union of their key times otherwise, exact for LINEAR and STEP keys).

pygltflib is imported when saving only (loading reads the JSON itself, see `.document`).
"""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.animation import Animation, MorphChannel, hemisphere_signs
from rig.character import Character, SkinnedMesh
from rig.errors import FormatError
from rig.formats.gltf.accessors import COMPONENT_DTYPES
from rig.formats.gltf.container import CHUNK_BIN, CHUNK_JSON, GLB_MAGIC
from rig.formats.gltf.morph_write import morph_keys, write_targets
from rig.skeleton import Skeleton
from rig.transforms import quat_normalize


class _BinWriter:
    """Accumulates bufferViews and accessors of one GLB buffer (every view 4-byte aligned).
    The views' bytes are kept as given (bytes, or contiguous arrays: not copied, and not to
    be changed until `_write_glb` has written them) and written once, at the end."""

    def __init__(self, gltf) -> None:
        self.gltf = gltf
        self.pieces: list[bytes | np.ndarray] = []
        self.size = 0  # bytes of the buffer so far

    def view(self, data: bytes | np.ndarray, target: int | None = None) -> int:
        import pygltflib

        offset = self.size
        length = data.nbytes if isinstance(data, np.ndarray) else len(data)
        pad = (4 - (offset + length) % 4) % 4
        self.pieces += [data, b"\0" * pad] if pad else [data]
        self.size += length + pad
        self.gltf.bufferViews.append(
            pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=length, target=target)
        )
        return len(self.gltf.bufferViews) - 1

    def accessor(
        self,
        array: np.ndarray,
        kind: str,
        component: int,
        target: int | None = None,
        bounds: bool = False,
        normalized: bool = False,
    ) -> int:
        import pygltflib

        arr = np.ascontiguousarray(array, dtype=COMPONENT_DTYPES[component])
        count = len(arr)
        flat = arr.reshape(count, -1)
        view = self.view(arr, target)
        acc = pygltflib.Accessor(
            bufferView=view,
            byteOffset=0,
            componentType=component,
            count=count,
            type=kind,
            normalized=True if normalized else None,
        )
        if bounds:
            acc.min = [float(v) if component == 5126 else int(v) for v in flat.min(axis=0)]
            acc.max = [float(v) if component == 5126 else int(v) for v in flat.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def zeros(self, count: int, kind: str) -> int:
        """A float accessor of `count` zero elements without a bufferView (glTF reads it as
        zeros), with min and max (POSITION targets need them)."""
        import pygltflib

        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[kind]
        self.gltf.accessors.append(
            pygltflib.Accessor(
                byteOffset=None,  # pygltflib's default 0 needs a bufferView
                componentType=5126,
                count=count,
                type=kind,
                min=[0.0] * width,
                max=[0.0] * width,
            )
        )
        return len(self.gltf.accessors) - 1


def _unit_f32(v: np.ndarray, fallback) -> np.ndarray:
    """Unit vectors as float32 whose float32 length is 1 to the validator's tolerance."""
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), fallback)
    return out.astype(np.float32)


def _export_influences(joints: np.ndarray, weights: np.ndarray, sets: int):
    """Merge duplicate joints, sort by weight, pad/truncate to 4 * sets slots, renormalise so
    the float32 sum is 1 and zero-weight slots have joint 0 (glTF validator rules)."""
    v, k = joints.shape
    slots = 4 * sets
    j = joints.astype(np.int64)
    w = np.where(np.isfinite(weights) & (weights > 0), weights.astype(np.float64), 0.0)
    # merge duplicates: add a later slot's weight into the first slot with the same joint
    for a in range(k):
        for b in range(a + 1, k):
            same = (j[:, a] == j[:, b]) & (w[:, b] > 0)
            w[same, a] += w[same, b]
            w[same, b] = 0.0
    order = np.argsort(-w, axis=1, kind="stable")
    j = np.take_along_axis(j, order, axis=1)
    w = np.take_along_axis(w, order, axis=1)
    if k < slots:
        j = np.concatenate([j, np.zeros((v, slots - k), np.int64)], axis=1)
        w = np.concatenate([w, np.zeros((v, slots - k))], axis=1)
    j, w = j[:, :slots], w[:, :slots]
    total = w.sum(axis=1, keepdims=True)
    w = np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)
    w[total[:, 0] <= 0, 0] = 1.0
    w32 = w.astype(np.float32)
    # put the float32 rounding error on the largest weight
    w32[:, 0] += (np.float32(1.0) - w32.sum(axis=1, dtype=np.float32)).astype(np.float32)
    j = np.where(w32 > 0, j, 0)
    return j.astype(np.uint16), w32


def save_gltf(
    path: str | Path,
    character: Character,
    animations: Sequence[Animation | SampledClip] | None = None,
    embed_texture: bool = True,
) -> Path:
    """Write `character` (skeleton, skinned meshes, materials) and its animation clips
    (`animations`: `Animation`s, or `SampledClip`s of sampled frames, or the character's own)
    as a binary glTF (.glb). Returns the path."""
    import pygltflib

    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise FormatError(f"{path}: save_gltf writes binary glTF; use a .glb file name")
    anims = character.animations if animations is None else animations
    g = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator="tangible-rig"),
        scene=0,
        scenes=[],
        nodes=[],
        meshes=[],
        skins=[],
        accessors=[],
        bufferViews=[],
        buffers=[],
        materials=[],
        animations=[],
    )
    w = _BinWriter(g)
    roots = _write_skeleton(g, w, character)
    morph_names = character.morph_names()
    primitives = [
        _write_primitive(g, w, mi, mesh, embed_texture, morph_names)
        for mi, mesh in enumerate(character.meshes)
    ]
    mesh_node = -1
    if primitives:
        mesh_name = character.meshes[0].name if len(character.meshes) == 1 else character.name
        mesh = pygltflib.Mesh(name=mesh_name, primitives=primitives)
        if morph_names:
            from rig.morphs import character_morph_defaults

            mesh.weights = [float(x) for x in character_morph_defaults(character)]
            mesh.extras = {"targetNames": list(morph_names)}
        g.meshes.append(mesh)
        g.nodes.append(pygltflib.Node(name=character.name, mesh=0, skin=0))
        mesh_node = len(g.nodes) - 1
        roots = roots + [mesh_node]
    g.scenes.append(pygltflib.Scene(nodes=roots))
    for anim in anims:
        if isinstance(anim, SampledClip):
            _write_sampled_clip(g, w, path, character, anim, mesh_node)
        else:
            _write_animation(g, w, path, character, anim, mesh_node)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_glb(path, g, w)
    return path


def _write_skeleton(g: Any, w: _BinWriter, character: Character) -> list[int]:
    """One node per joint (rest TRS, children) and the skin of them all (inverse binds);
    returns the root joints' nodes."""
    import pygltflib

    sk = character.skeleton
    j_count = sk.num_joints
    rot = _unit_f32(sk.rest_rotations, [0.0, 0.0, 0.0, 1.0])
    for j in range(j_count):
        node = pygltflib.Node(name=sk.names[j])
        children = sk.children(j)
        if children:
            node.children = children
        t = sk.rest_translations[j]
        if np.any(t != 0):
            node.translation = [float(x) for x in t]
        if np.any(rot[j] != np.array([0, 0, 0, 1], dtype=np.float32)):
            node.rotation = [float(x) for x in rot[j]]
        s = sk.rest_scales[j]
        if np.any(s != 1):
            node.scale = [float(x) for x in s]
        g.nodes.append(node)
    roots = [j for j in range(j_count) if sk.parents[j] < 0]
    ibm = np.swapaxes(sk.inverse_bind, -1, -2).astype(np.float32).copy()  # column-major
    ibm[:, :3, 3] = 0.0
    ibm[:, 3, 3] = 1.0
    ibm_acc = w.accessor(ibm.reshape(j_count, 16), "MAT4", 5126)
    skin = pygltflib.Skin(joints=list(range(j_count)), inverseBindMatrices=ibm_acc)
    if len(roots) == 1:
        skin.skeleton = roots[0]
    g.skins.append(skin)
    return roots


def _write_primitive(
    g: Any,
    w: _BinWriter,
    mi: int,
    mesh: SkinnedMesh,
    embed_texture: bool,
    morph_names: tuple[str, ...] = (),
) -> Any:
    """Mesh `mi` as a primitive with its own material (and its texture, embedded as PNG) and
    one morph target per name of `morph_names` (see `morph_write.write_targets`)."""
    import pygltflib

    pos = np.asarray(mesh.positions, dtype=np.float32)
    attrs = pygltflib.Attributes()
    attrs.POSITION = w.accessor(pos, "VEC3", 5126, 34962, bounds=True)
    attrs.NORMAL = w.accessor(_unit_f32(mesh.normals, [0.0, 1.0, 0.0]), "VEC3", 5126, 34962)
    if mesh.uvs is not None:
        attrs.TEXCOORD_0 = w.accessor(np.asarray(mesh.uvs, np.float32), "VEC2", 5126, 34962)
    if mesh.colors is not None:
        colors = np.clip(np.asarray(mesh.colors, np.float32), 0.0, 1.0)
        attrs.COLOR_0 = w.accessor(colors, "VEC4", 5126, 34962)
    if mesh.tangents is not None:
        tangents = np.asarray(mesh.tangents, np.float64)
        unit = np.concatenate(
            [_unit_f32(tangents[:, :3], [1.0, 0.0, 0.0]),
             np.where(tangents[:, 3:] < 0, -1.0, 1.0).astype(np.float32)], axis=1,
        )  # fmt: skip
        attrs.TANGENT = w.accessor(unit, "VEC4", 5126, 34962)
    sets = 1 if mesh.joints.shape[1] <= 4 else 2
    jj, ww = _export_influences(mesh.joints, mesh.weights, sets)
    attrs.JOINTS_0 = w.accessor(jj[:, :4], "VEC4", 5123, 34962)
    attrs.WEIGHTS_0 = w.accessor(ww[:, :4], "VEC4", 5126, 34962)
    if sets == 2:
        attrs.JOINTS_1 = w.accessor(jj[:, 4:], "VEC4", 5123, 34962)
        attrs.WEIGHTS_1 = w.accessor(ww[:, 4:], "VEC4", 5126, 34962)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1)
    itype = 5123 if len(pos) <= 65535 else 5125
    indices = w.accessor(faces, "SCALAR", itype, 34963)
    pbr = pygltflib.PbrMetallicRoughness(
        baseColorFactor=[float(x) for x in np.clip(mesh.base_color, 0.0, 1.0)],
        metallicFactor=0.0,
        roughnessFactor=0.8,
    )
    if embed_texture and mesh.base_color_texture is not None and mesh.uvs is not None:
        from PIL import Image

        png = io.BytesIO()
        Image.fromarray(np.asarray(mesh.base_color_texture, np.uint8)).save(png, "PNG")
        if not g.images:
            g.images, g.textures, g.samplers = [], [], [pygltflib.Sampler()]
        g.images.append(pygltflib.Image(bufferView=w.view(png.getvalue()), mimeType="image/png"))
        g.textures.append(pygltflib.Texture(source=len(g.images) - 1, sampler=0))
        pbr.baseColorTexture = pygltflib.TextureInfo(index=len(g.textures) - 1)
    g.materials.append(pygltflib.Material(name=mesh.name, pbrMetallicRoughness=pbr))
    primitive = pygltflib.Primitive(attributes=attrs, indices=indices, material=mi, mode=4)
    if morph_names:
        primitive.targets = write_targets(w, mesh, morph_names, mesh.tangents is not None)
    return primitive


def _write_animation(
    g: Any, w: _BinWriter, path: Path, character: Character, anim: Animation, mesh_node: int = -1
) -> None:
    """Clip `anim` (its channels on joints the skeleton has, its morph weights channels on
    targets the meshes have, onto `mesh_node`) as a glTF animation; FormatError when its key
    times collapse in float32."""
    import pygltflib

    sk = character.skeleton
    j_count = sk.num_joints
    index = {n: i for i, n in enumerate(sk.names)}
    samplers: list[Any] = []
    channels: list[Any] = []
    for ch in anim.channels:
        j = ch.joint if isinstance(ch.joint, (int, np.integer)) else index.get(ch.joint)
        if j is None or not 0 <= int(j) < j_count:
            continue
        times = _key_times(path, anim.name, f"channel {ch.joint}/{ch.path}", ch.times)
        values = ch.values
        if ch.path == "rotation":
            values = _unit_f32(values, [0.0, 0.0, 0.0, 1.0])
        k = values.shape[-1]
        out = np.asarray(values, np.float32).reshape(-1, k)
        _add_channel(w, samplers, channels, times, out, int(j), ch.path, ch.interpolation)
    weights = morph_keys(character, anim) if mesh_node >= 0 else None
    if weights is not None:
        times, values, interpolation = weights
        times = _key_times(path, anim.name, "morph weights channel", times)
        _add_channel(w, samplers, channels, times, values, mesh_node, "weights", interpolation)
    if channels:
        g.animations.append(
            pygltflib.Animation(name=anim.name, samplers=samplers, channels=channels)
        )


def _key_times(path: Path, clip: str, what: str, times: np.ndarray) -> np.ndarray:
    """Key times (N,) seconds as float32; FormatError when they collapse in float32."""
    times32 = times.astype(np.float32)
    if len(times32) > 1 and not np.all(np.diff(times32) > 0):
        raise FormatError(
            f"{path}: animation {clip!r} {what}: key times collapse in float32; resample the "
            "clip at a lower rate"
        )
    return times32


def _add_channel(
    w: _BinWriter,
    samplers: list[Any],
    channels: list[Any],
    times: np.ndarray,
    values: np.ndarray,
    node: int,
    path: str,
    interpolation: str,
) -> None:
    """One sampler (key times (N,) float32, values (N, k) float32) and its channel on `node`.
    A `weights` channel (values (N, M) or (N, 3, M) morph weights) is a SCALAR output of
    N * M (x 3) floats, key by key, as glTF stores them."""
    import pygltflib

    inp = w.accessor(times, "SCALAR", 5126, bounds=True)
    if path == "weights":
        outp = w.accessor(np.asarray(values, np.float32).reshape(-1), "SCALAR", 5126)
    else:
        outp = w.accessor(values, "VEC4" if values.shape[-1] == 4 else "VEC3", 5126)
    samplers.append(pygltflib.AnimationSampler(input=inp, output=outp, interpolation=interpolation))
    channels.append(
        pygltflib.AnimationChannel(
            sampler=len(samplers) - 1,
            target=pygltflib.AnimationChannelTarget(node=node, path=path),
        )
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class SampledClip:
    """A clip sampled at `fps` (T frames of J joints) in the float32 keys a .glb stores, the
    bytes `save_gltf` writes for `Animation.from_frames` of the same frames (LINEAR keys),
    built frame block by frame block by `SampledClipBuilder` (a long take's clip without its
    float64 frames).

    rotations     (J, T, 4) float32 unit local rotations, each on the hemisphere of the
                  joint's one in the frame before
    translations  ((joint index, (T, 3) float32 metres), ...) the joints whose translation
                  moves
    morph_targets (N,) the morph targets `morph_weights` drives (empty: none)
    morph_weights (T, N) float32 their weights, frame by frame (LINEAR keys)
    """

    name: str
    fps: float
    rotations: np.ndarray
    translations: tuple[tuple[int, np.ndarray], ...]
    morph_targets: tuple[str, ...] = ()
    morph_weights: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))


class SampledClipBuilder:
    """Builds a `SampledClip` of `frames` frames from blocks of frames in order: `add(local
    rotations, translations)` per block, then `clip()`.

    skeleton    the character's (its joint names are the channels' nodes)
    translated  the joints whose translations each block gives (every other joint keeps one
                translation throughout, as in an export where the root alone moves)
    morph_targets  (N,) morph target names whose weights (n, N) each block gives (empty:
                none); written as the mesh's weights channel
    """

    def __init__(
        self,
        name: str,
        fps: float,
        skeleton: Skeleton,
        frames: int,
        translated: Sequence[int],
        morph_targets: Sequence[str] = (),
    ) -> None:
        if frames < 1:
            raise FormatError(f"animation {name!r}: no frames")
        self.name = name
        self.fps = fps
        self.skeleton = skeleton
        self.frames = frames
        self.translated = [int(j) for j in translated]
        self._rotations = np.empty((skeleton.num_joints, frames, 4), np.float32)
        self._translations = np.empty((frames, len(self.translated), 3))
        self.morph_targets = tuple(morph_targets)
        self._morph_weights = np.zeros((frames, len(self.morph_targets)), np.float32)
        self._done = 0
        self._before: tuple[np.ndarray, np.ndarray] | None = None  # hemisphere carry

    def add(
        self,
        rotations: np.ndarray,
        translations: np.ndarray,
        morph_weights: np.ndarray | None = None,
    ) -> None:
        """The next n frames: local rotations (n, J, 4), the translations (n, K, 3) metres
        of the K `translated` joints and the weights (n, N) of the N `morph_targets` (None
        when there are none)."""
        n = len(rotations)
        a = self._done
        if a + n > self.frames:
            raise FormatError(f"animation {self.name!r}: more than {self.frames} frames")
        if not (np.all(np.isfinite(rotations)) and np.all(np.isfinite(translations))):
            raise FormatError(f"animation {self.name!r}: non-finite keys in frames {a}..{a + n}")
        unit = quat_normalize(rotations)
        signs = hemisphere_signs(unit, self._before)
        self._before = (unit[-1], signs[-1]) if n else self._before
        keys = _unit_f32(unit * signs[..., None], [0.0, 0.0, 0.0, 1.0])
        self._rotations[:, a : a + n] = keys.transpose(1, 0, 2)
        self._translations[a : a + n] = translations
        if self.morph_targets:
            weights = np.asarray(morph_weights, np.float64)
            if weights.shape != (n, len(self.morph_targets)) or not np.all(np.isfinite(weights)):
                raise FormatError(
                    f"animation {self.name!r}: frames {a}..{a + n} need finite morph weights "
                    f"({n}, {len(self.morph_targets)}), got {weights.shape}"
                )
            self._morph_weights[a : a + n] = weights
        self._done = a + n

    def clip(self) -> SampledClip:
        if self._done != self.frames:
            raise FormatError(
                f"animation {self.name!r}: {self._done} of {self.frames} frames were given"
            )
        moving = np.any(np.abs(self._translations - self._translations[:1]) > 1e-12, axis=(0, 2))
        translations = tuple(
            (j, self._translations[:, k].astype(np.float32))
            for k, j in enumerate(self.translated)
            if moving[k]
        )
        return SampledClip(
            name=self.name, fps=self.fps, rotations=self._rotations, translations=translations,
            morph_targets=self.morph_targets, morph_weights=self._morph_weights,
        )  # fmt: skip


def _write_sampled_clip(
    g: Any, w: _BinWriter, path: Path, character: Character, clip: SampledClip, mesh_node: int = -1
) -> None:
    """`clip` as a glTF animation, channel for channel as `_write_animation` writes
    `Animation.from_frames` of the same frames: every joint's rotation, then the moving
    translations, then (onto `mesh_node`) the morph weights it carries, LINEAR at its frames."""
    import pygltflib

    sk = character.skeleton
    j_count, t_count = clip.rotations.shape[:2]
    if j_count != sk.num_joints:
        raise FormatError(
            f"{path}: clip {clip.name!r} has {j_count} joints, the skeleton {sk.num_joints}"
        )
    index = {n: i for i, n in enumerate(sk.names)}  # a name's node (the last one of that name)
    # one array of key times for every sampler (each gets an accessor of its own, as before)
    times = _key_times(
        path, clip.name, f"channel {sk.names[0]}/rotation",
        np.arange(t_count, dtype=np.float64) / clip.fps,
    )  # fmt: skip
    samplers: list[Any] = []
    channels: list[Any] = []
    for j in range(j_count):
        node = index[sk.names[j]]
        _add_channel(w, samplers, channels, times, clip.rotations[j], node, "rotation", "LINEAR")
    for j, values in clip.translations:
        node = index[sk.names[j]]
        _add_channel(w, samplers, channels, times, values, node, "translation", "LINEAR")
    if clip.morph_targets and mesh_node >= 0:
        morph = MorphChannel(clip.morph_targets, times.astype(np.float64), clip.morph_weights)
        keys = morph_keys(character, Animation(clip.name, (), morph_channels=(morph,)))
        if keys is not None:
            weight_times, weights, interpolation = keys
            weight_times = _key_times(path, clip.name, "morph weights channel", weight_times)
            _add_channel(
                w, samplers, channels, weight_times, weights, mesh_node, "weights", interpolation
            )
    g.animations.append(pygltflib.Animation(name=clip.name, samplers=samplers, channels=channels))


def _write_glb(path: Path, g: Any, w: _BinWriter) -> None:
    """The GLB container of glTF `g` (its one buffer declared here) with the BIN chunk of
    `w`'s pieces, written to `path` piece by piece."""
    import pygltflib

    g.buffers.append(pygltflib.Buffer(byteLength=w.size))
    json_bytes = _clean_json(g).encode("utf-8")
    json_bytes += b" " * ((4 - len(json_bytes) % 4) % 4)
    total = 12 + 8 + len(json_bytes) + (8 + w.size if w.size else 0)
    with open(path, "wb") as out:
        out.write(struct.pack("<4sII", GLB_MAGIC, 2, total))
        out.write(struct.pack("<II", len(json_bytes), CHUNK_JSON))
        out.write(json_bytes)
        if w.size:
            out.write(struct.pack("<II", w.size, CHUNK_BIN))
            for piece in w.pieces:
                out.write(piece if isinstance(piece, bytes) else piece.data)


def _clean_json(g) -> str:
    """The glTF JSON without nulls, empty arrays/objects (the schema rejects empty arrays)."""

    def clean(x):
        if isinstance(x, dict):
            out = {}
            for k, v in x.items():
                v = clean(v)
                if v is None or v == [] or v == {}:
                    continue
                out[k] = v
            return out
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x

    data = clean(json.loads(g.to_json()))
    return json.dumps(data, separators=(",", ":"))
