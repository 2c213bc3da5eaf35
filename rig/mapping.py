"""Device modules -> skeleton bones: which module turns which bones, about which axes.

A `Mapping` is built from a device `Topology`, a character `Skeleton` and optional overrides
(a mapping file, `rig.mapping_file`), once per topology: the live pipeline builds a new one on
every topology change and never patches an old one. Then, once per displayed frame,

    mapping.apply(angles (C,) radians, out_local_rotations (J, 4)) -> out_local_rotations

turns the device's channel angles into the local rotations of the bones it drives (the other
bones of `out` are left untouched, so they keep whatever they held: the rest pose, or the last
pose of a part that was unplugged).

Which module drives which bones comes from the automatic correspondence
(`rig.correspondence`), then the file's overrides. A module that drives a chain of bones
(the device genuinely has fewer modules than bones there) distributes its rotation over them:
equal shares of the rotation angle about the same axis, each expressed in its bone's frame
(leaf bones, which move nothing downstream, take no share unless alone), so the composed
rotation equals the module's rotation.

Axes: a module's rotation acts in its up-link port frame F (device zero pose, hub frame =
character model space unless `[device] rotation_deg` says otherwise); a bone's delta acts in
its rest world frame G. The remap is B = G^-1 F: delta = B R B^T (a signed permutation when
both are axis aligned, e.g. `axes = ["x", "-z", "y"]`).

Per channel, before the rotation: angle' = clip(sign * gain * angle + offset, limits).

`apply` is one compiled loop (`_apply_rows`, rig.mapping_compiled) when rig.compiled.ENABLED,
loaded when the mapping is built; `apply_numpy` is the fallback and the reference it is tested
against.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping as MappingABC
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import tomli_w

from rig import compiled, kernels
from rig.correspondence import (
    CorrespondenceGroup,
    DeviceNode,
    correspondence_groups,
    device_tree,
    skeleton_rest_world,
)
from rig.errors import ConfigError
from rig.mapping_compiled import _apply_rows
from rig.mapping_file import AXIS_NAMES, MappingOverrides, module_key, override_bones
from rig.skeleton import Skeleton
from rig.transforms import quat_to_matrix

if TYPE_CHECKING:
    from device.topology import Module, Topology

__all__ = ["JointMapping", "Mapping"]


@dataclass(frozen=True, eq=False)
class JointMapping:
    """What one device joint module drives.

    bones      skeleton joint names, upstream first (one for a target, several for a chain)
    weights    share of the module's rotation each bone takes (sum 1 unless limited by a file)
    basis      (3, 3) remap from the module's frame to the first bone's frame (delta = B R B^T)
    axes       the remap as axis names (e.g. ("x", "-z", "y")) when it is a signed permutation
    sign, gain, offset (A,) per module axis (offset radians); limits (A, 2) radians (+-inf if none)
    source     "auto" or "file" (an override changed it)
    reason     why the automatic correspondence chose these bones (or that a file did)
    """

    module_id: int
    module_index: int
    name: str | None
    bones: tuple[str, ...]
    weights: tuple[float, ...]
    basis: np.ndarray
    axes: tuple[str, str, str] | None
    sign: np.ndarray
    gain: np.ndarray
    offset: np.ndarray
    limits: np.ndarray
    source: str = "auto"
    reason: str = ""

    def describe(self) -> str:
        who = self.name or module_key(self.module_id)
        if len(self.bones) == 1:
            target = self.bones[0]
        else:
            target = "chain " + "+".join(
                f"{b}({w:.2f})" for b, w in zip(self.bones, self.weights, strict=True)
            )
        axes = "[" + ", ".join(self.axes) + "]" if self.axes else "(oblique)"
        return f"{who} ({module_key(self.module_id)}) -> {target}  axes {axes}  [{self.source}]"


class Mapping:
    """Device channels -> skeleton local rotations for one topology; read-only once built.

    joints          tuple[JointMapping] in module index order (the modules that drive bones)
    unmapped_modules  ids of joint modules that drive nothing
    unmatched_modules ids of joint modules the automatic correspondence found no bones for
                    (the device has more arms there than the character: a tail on a
                    character without one); also in `warnings`, and they drive nothing
                    unless a file gives them bones
    driven_bones    (J,) bool: bones `apply` writes
    warnings        tuple[str] (e.g. an override naming a module that is not plugged in)

    previous        the mapping of the topology before (optional): if the new topology is
                    that one with modules unplugged (the rest unchanged), the remaining
                    modules keep their bones and the bones of the unplugged ones are no
                    longer driven (the live pipeline holds them); any other change
                    (modules added or moved) registers afresh.
    """

    def __init__(
        self,
        topology: Topology,
        skeleton: Skeleton,
        overrides: MappingOverrides | None = None,
        module_names: MappingABC[int, str] | None = None,
        previous: Mapping | None = None,
    ) -> None:
        self.topology = topology
        self.skeleton = skeleton
        self.overrides = overrides
        self.module_names = dict(module_names or {})
        self.generation = int(topology.generation)
        self.channel_count = int(topology.channel_count)
        self._warnings: list[str] = []
        dev = device_tree(topology, overrides.device_rotation if overrides else None)
        rest_pos, rest_rot = skeleton_rest_world(skeleton)
        self._rest_pos, self._rest_rot = rest_pos, rest_rot
        # rest world frames G (J, 3, 3) and device port frames F (M, 3, 3), built once
        self._rest_mat = quat_to_matrix(rest_rot)
        self._frame_mat = quat_to_matrix(np.array([n.frame for n in dev]).reshape(-1, 4))
        survivors = _survivors(previous, topology) if previous is not None else None
        self.unmatched_modules: tuple[int, ...] = ()
        if survivors is not None and previous is not None and previous.overrides is overrides:
            # modules were unplugged and nothing else changed: the rest of the puppet keeps
            # its registration (re-registering would stretch a shortened arm over the
            # bones its lost modules drove; those bones are held instead)
            joints = [replace(m, module_index=survivors[m.module_id]) for m in previous.joints
                      if m.module_id in survivors]  # fmt: skip
            self._warnings.extend(previous.warnings)
            self.unmatched_modules = tuple(
                mid for mid in previous.unmatched_modules if mid in survivors
            )
        else:
            groups = correspondence_groups(dev, skeleton, rest_pos, self.module_names)
            joints = self._build_joints(dev, groups)
            unmatched = _unmatched(dev, groups)
            if overrides is not None:
                joints = self._apply_overrides(dev, joints, overrides)
            given = {m.module_id for m in joints}  # a file may give unmatched modules bones
            self.unmatched_modules = tuple(mid for mid in unmatched if mid not in given)
            self._warn_unmatched()
        self.joints: tuple[JointMapping, ...] = tuple(sorted(joints, key=lambda m: m.module_index))
        mapped = {m.module_id for m in self.joints}
        self.unmapped_modules: tuple[int, ...] = tuple(
            int(n.module.module_id)
            for n in dev
            if len(n.module.axes) > 0 and int(n.module.module_id) not in mapped
        )
        self.warnings: tuple[str, ...] = tuple(self._warnings)
        self._compile(dev)

    # -- building ---------------------------------------------------------------------------

    def _name_of(self, module: Module) -> str | None:
        return self.module_names.get(int(module.module_id))

    def _basis(self, dev: list[DeviceNode], mi: int, bone: int) -> np.ndarray:
        """B = G^-1 F (3, 3): module `mi`'s port frame -> `bone`'s rest world frame."""
        return self._rest_mat[bone].T @ self._frame_mat[mi]

    def _build_joints(
        self, dev: list[DeviceNode], groups: list[CorrespondenceGroup]
    ) -> list[JointMapping]:
        sk = self.skeleton
        has_children = np.zeros(sk.num_joints, dtype=bool)
        has_children[sk.parents[sk.parents >= 0]] = True
        out = []
        for g in groups:
            bones = list(g.bones)
            if len(g.modules) == 1:
                # one module drives a chain: equal shares over the bones that move something
                movers = [b for b in bones if has_children[b]] or bones
                w = [1.0 / len(movers) if b in movers else 0.0 for b in bones]
                out.append(self._joint(dev, g.modules[0], bones, w, "auto", reason=g.reason))
            else:
                # several modules, one bone: each module's full rotation, composed in order
                for mi in g.modules:
                    out.append(self._joint(dev, mi, bones, [1.0], "auto", reason=g.reason))
        return out

    def _warn_unmatched(self) -> None:
        """A warning naming the modules the correspondence left without bones."""
        out = self.unmatched_modules
        if out:
            who = ", ".join(self.module_names.get(mid) or module_key(mid) for mid in out)
            self._warnings.append(
                f"{len(out)} joint module(s) match no part of the character and drive "
                f"nothing: {who} (the device has more arms or modules there than the "
                "character has bones; a mapping file can give them bones)"
            )

    def _joint(
        self,
        dev: list[DeviceNode],
        mi: int,
        bones: list[int],
        weights: list[float],
        source: str,
        basis: np.ndarray | None = None,
        reason: str = "",
    ) -> JointMapping:
        module = dev[mi].module
        a = len(module.axes)
        if basis is None:
            basis = self._basis(dev, mi, bones[0])
        basis.setflags(write=False)
        limits = np.tile([-np.inf, np.inf], (a, 1))
        return JointMapping(
            module_id=int(module.module_id),
            module_index=mi,
            name=self._name_of(module),
            bones=tuple(self.skeleton.names[b] for b in bones),
            weights=tuple(float(x) for x in weights),
            basis=basis,
            axes=_axes_names(basis),
            sign=np.ones(a),
            gain=np.ones(a),
            offset=np.zeros(a),
            limits=limits,
            source=source,
            reason=reason,
        )

    def _apply_overrides(
        self, dev: list[DeviceNode], joints: list[JointMapping], ov: MappingOverrides
    ) -> list[JointMapping]:
        sk = self.skeleton
        by_key: dict[str, int] = {}
        for i, n in enumerate(dev):
            if len(n.module.axes) == 0:
                continue
            mid = int(n.module.module_id)
            by_key[module_key(mid)] = i
            by_key[str(mid)] = i
            name = self._name_of(n.module)
            if name:
                by_key[name] = i
        by_module = {m.module_index: [m] for m in joints}
        for m in joints:
            by_module.setdefault(m.module_index, [])
            if m not in by_module[m.module_index]:
                by_module[m.module_index].append(m)
        for o in ov.joints:
            k = o.key
            if k.lower().startswith("0x"):
                try:
                    k = module_key(int(k, 16))
                except ValueError:
                    raise ConfigError(
                        f"{ov.where(o)}: {o.key!r} is not a hexadecimal module id"
                    ) from None
            mi = by_key.get(k)
            if mi is None:
                hint = ""
                if not k.lower().startswith("0x") and not k.isdigit():
                    known = sorted({n for n in self.module_names.values() if n})
                    hint = (
                        f" (module names: {', '.join(known)})"
                        if known
                        else " (this device does not name its modules: use the module id, "
                        'e.g. "0x0000006F"; `rig monitor` lists them)'
                    )
                self._warnings.append(
                    f"{ov.where(o)}: no joint module {o.key!r} is plugged in; override unused{hint}"
                )
                continue
            module = dev[mi].module
            a = len(module.axes)
            if not o.enabled:
                by_module[mi] = []
                continue
            current = by_module.get(mi, [])
            if o.bones is not None:
                bones = override_bones(ov, o, sk)
                weights = list(o.weights) if o.weights else [1.0 / len(bones)] * len(bones)
                total = sum(weights)
                weights = [w / total for w in weights]
                # the bones now belong to this module only
                taken = set(o.bones)
                # (from the automatic mapping: two file entries naming one bone compose on
                # it, as the automatic mapping composes a wrist's twist and bend modules)
                for other, lst in by_module.items():
                    if other != mi:
                        by_module[other] = [
                            m for m in lst if m.source == "file" or not taken.intersection(m.bones)
                        ]
                base = self._joint(dev, mi, bones, weights, "file", reason="the mapping file")
            elif current:
                base = current[0]
            else:
                raise ConfigError(
                    f"{ov.where(o)}: module {o.key!r} drives no bone automatically; give "
                    'target = "BONE" or chain = [...]'
                )
            basis = base.basis
            if o.axes is not None:
                basis = o.axes.copy()

            def per_axis(values, default, what, a=a, o=o):
                if values is None:
                    return default
                if len(values) == 1:
                    return np.full(a, values[0])
                if len(values) != a:
                    raise ConfigError(
                        f"{ov.where(o, what)}: module {o.key!r} has {a} axes but {len(values)} "
                        "values are given (give one value or one per axis)"
                    )
                return np.array(values, dtype=np.float64)

            limits = base.limits
            if o.limits is not None:
                if len(o.limits) == 1:
                    limits = np.tile(o.limits[0], (a, 1))
                elif len(o.limits) == a:
                    limits = np.array(o.limits, dtype=np.float64)
                else:
                    raise ConfigError(
                        f"{ov.where(o, 'limits_deg')}: module {o.key!r} has {a} axes but "
                        f"{len(o.limits)} limit pairs are given"
                    )
            basis.setflags(write=False)
            new = JointMapping(
                module_id=base.module_id,
                module_index=mi,
                name=base.name,
                bones=base.bones,
                weights=base.weights,
                basis=basis,
                axes=_axes_names(basis),
                sign=per_axis(o.sign, base.sign, "sign"),
                gain=per_axis(o.gain, base.gain, "gain"),
                offset=per_axis(o.offset, base.offset, "offset_deg"),
                limits=limits,
                source="file",
                reason=base.reason if o.bones is None else "the mapping file",
            )
            by_module[mi] = [new]
        return [m for lst in by_module.values() for m in lst]

    def _compile(self, dev: list[DeviceNode]) -> None:
        """Index arrays and per-entry matrices for `apply` (built once, read-only)."""
        sk = self.skeleton
        c = self.channel_count
        axis_vec = np.zeros((c, 3))
        sign_gain = np.zeros(c)  # channels no module maps stay at angle 0
        offset = np.zeros(c)
        lo = np.full(c, -np.inf)
        hi = np.full(c, np.inf)
        slots = np.full((max(len(self.joints), 1), 4), c, dtype=np.intp)  # c = identity row
        for k, m in enumerate(self.joints):
            module = dev[m.module_index].module
            first = int(module.channel_offset)
            for i, ax in enumerate(module.axes):
                ch = first + i
                axis_vec[ch, int(ax.axis)] = 1.0
                sign_gain[ch] = m.sign[i] * m.gain[i]
                offset[ch] = m.offset[i]
                lo[ch], hi[ch] = m.limits[i]
                slots[k, i] = ch
        # entries: (module slot k, bone, matrix P = w * det(B) * G_b^-1 G_b0 B)
        entry_joint: list[int] = []
        entry_bone: list[int] = []
        entry_mat: list[np.ndarray] = []
        for k, m in enumerate(self.joints):
            b0 = sk.names.index(m.bones[0])
            g0 = self._rest_mat[b0]
            basis = m.basis * np.sign(np.linalg.det(m.basis))  # a mirror remap is a rotation
            for name, w in zip(m.bones, m.weights, strict=True):
                b = sk.names.index(name)
                gb = self._rest_mat[b]
                entry_joint.append(k)
                entry_bone.append(b)
                entry_mat.append(w * (gb.T @ g0 @ basis))
        bones = sorted(set(entry_bone))
        per_bone = {b: [e for e, eb in enumerate(entry_bone) if eb == b] for b in bones}
        depth = max((len(v) for v in per_bone.values()), default=1)
        e_count = len(entry_bone)
        bone_slots = np.full((len(bones), depth), e_count, dtype=np.intp)
        for r, b in enumerate(bones):
            # compose upstream modules first (module index order)
            es = sorted(per_bone[b], key=lambda e: self.joints[entry_joint[e]].module_index)
            bone_slots[r, : len(es)] = es
        self._axis_vec = _ro(axis_vec)
        self._sign_gain = _ro(sign_gain)
        self._offset = _ro(offset)
        self._lo = _ro(lo)
        self._hi = _ro(hi)
        self._slots = _ro(slots[: len(self.joints)])
        self._entry_joint = _ro(np.array(entry_joint, dtype=np.intp))
        self._entry_mat = _ro(np.array(entry_mat).reshape(-1, 3, 3))
        self._bone_slots = _ro(bone_slots)
        self._bones = _ro(np.array(bones, dtype=np.intp))
        self._bone_rest = _ro(np.array(sk.rest_rotations[bones]).reshape(-1, 4))
        driven = np.zeros(sk.num_joints, dtype=bool)
        driven[bones] = True
        self.driven_bones = _ro(driven)
        # scratch buffers (apply is called from one thread: the live pipeline's)
        self._theta = np.zeros(c)
        self._q_channel = np.zeros((c + 1, 4))
        self._q_channel[c, 3] = 1.0
        self._q_entry = np.zeros((e_count + 1, 4))
        self._q_entry[e_count, 3] = 1.0
        self._q_module = np.zeros((len(self.joints), 4))
        if compiled.ENABLED and len(self._bones):
            # load the compiled kernel now (a mapping is built on a topology change), so
            # the first frame of the new topology does not compile
            self.apply(np.zeros(c), np.array(sk.rest_rotations, dtype=np.float64))

    # -- per frame --------------------------------------------------------------------------

    def mapped_angles(self, angles: np.ndarray) -> np.ndarray:
        """Channel angles after sign, gain, offset and limits (C,) radians (a new array)."""
        a = np.asarray(angles, dtype=np.float64) * self._sign_gain + self._offset
        return np.clip(a, self._lo, self._hi)

    def apply(self, angles: np.ndarray, out_local_rotations: np.ndarray) -> np.ndarray:
        """Write the driven bones' local rotations for channel `angles` (C,) radians into
        `out_local_rotations` (J, 4) (others untouched) and return it."""
        if angles.shape != (self.channel_count,):
            raise ValueError(
                f"mapping: expected ({self.channel_count},) angles for topology generation "
                f"{self.generation}, got {angles.shape}"
            )
        if len(self._bones) == 0:
            return out_local_rotations
        if compiled.ENABLED:
            _apply_rows(
                angles, self._sign_gain, self._offset, self._lo, self._hi, self._axis_vec,
                self._slots, self._entry_joint, self._entry_mat, self._bone_slots,
                self._bones, self._bone_rest, self._q_channel, self._q_module, self._q_entry,
                out_local_rotations,
            )  # fmt: skip
            return out_local_rotations
        return self.apply_numpy(angles, out_local_rotations)

    def apply_numpy(self, angles: np.ndarray, out_local_rotations: np.ndarray) -> np.ndarray:
        """`apply` in numpy (no shape check): the fallback, and the reference the compiled
        `_apply_rows` is tested against."""
        if len(self._bones) == 0:
            return out_local_rotations
        c = self.channel_count
        theta = self._theta
        np.multiply(angles, self._sign_gain, out=theta)
        theta += self._offset
        np.clip(theta, self._lo, self._hi, out=theta)
        theta *= 0.5
        qc = self._q_channel
        np.multiply(self._axis_vec, np.sin(theta)[:, None], out=qc[:c, :3])
        np.cos(theta, out=qc[:c, 3])
        # module rotation = product of its axes' rotations in axis order
        s = self._slots
        q = qc[s[:, 0]]
        for i in range(1, s.shape[1]):
            q = kernels.quat_mul(q, qc[s[:, i]])
        # per entry: rotation vector of the module, scaled by the share, in the bone's frame
        rv = kernels.quat_to_rotation_vector(q)[self._entry_joint]
        rv = np.einsum("eij,ej->ei", self._entry_mat, rv)
        kernels.quat_from_rotation_vector(rv, out=self._q_entry[:-1])
        bs = self._bone_slots
        qe = self._q_entry
        qb = qe[bs[:, 0]]
        for i in range(1, bs.shape[1]):
            qb = kernels.quat_mul(qb, qe[bs[:, i]])
        out_local_rotations[self._bones] = kernels.quat_mul(self._bone_rest, qb)
        return out_local_rotations

    def describe(self) -> list[str]:
        """One line per driven module, then unmapped modules and undriven bones."""
        lines = [m.describe() for m in self.joints]
        for mid in self.unmapped_modules:
            name = self.module_names.get(mid)
            lines.append(f"{name or module_key(mid)} ({module_key(mid)}) -> (nothing)")
        rest = [n for n, d in zip(self.skeleton.names, self.driven_bones, strict=True) if not d]
        if rest:
            lines.append("bones at rest: " + ", ".join(rest))
        return lines

    def joint_for_bone(self, bone: str) -> JointMapping | None:
        for m in self.joints:
            if bone in m.bones:
                return m
        return None

    def to_toml(self) -> str:
        """This mapping as a mapping file (a starting point for hand edits), each entry after
        a comment saying why it was chosen; modules that drive nothing and bones left at rest
        are listed in comments. Written with tomli-w, so any bone or module name (quotes,
        backslashes, dots) reads back."""
        parts = [
            "# Tangible Rig mapping (generated); edit and pass with --mapping\n"
            f"# device: {len(self.topology.modules)} modules, {self.channel_count} channels; "
            f"character: {self.skeleton.num_joints} bones\n"
        ]
        for m in self.joints:
            entry: dict[str, Any] = {}
            if len(m.bones) == 1:
                entry["target"] = m.bones[0]
            else:
                entry["chain"] = list(m.bones)
                entry["weights"] = [float(f"{w:.4g}") for w in m.weights]
            if m.axes:
                entry["axes"] = list(m.axes)
            key = m.name or module_key(m.module_id)
            why = m.reason or ("the mapping file" if m.source == "file" else "automatic")
            parts.append(_comment(why) + tomli_w.dumps({"joints": {key: entry}}))
        for mid in self.unmapped_modules:
            key = self.module_names.get(mid) or module_key(mid)
            why = (
                "matches no part of the character"
                if mid in self.unmatched_modules
                else "disabled by the mapping file"
            )
            example = tomli_w.dumps({"joints": {key: {"target": "BONE"}}})
            parts.append(
                _comment(f"{key} ({module_key(mid)}) drives nothing: {why}; to use it:")
                + "".join(f"# {line}\n" for line in example.splitlines())
            )
        rest = [n for n, d in zip(self.skeleton.names, self.driven_bones, strict=True) if not d]
        if rest:
            parts.append(_comment("bones no module drives (they stay at rest): " + ", ".join(rest)))
        return "\n".join(parts)


def _comment(text: str, width: int = 96) -> str:
    """`text` as TOML comment lines of at most about `width` characters."""
    lines = textwrap.wrap(" ".join(text.split()), width - 2) or [""]
    return "".join(f"# {line}\n" for line in lines)


def _unmatched(dev: list[DeviceNode], groups: list[CorrespondenceGroup]) -> tuple[int, ...]:
    """Ids of the joint modules of `dev` that no correspondence group holds."""
    held = {mi for g in groups for mi in g.modules}
    return tuple(
        int(n.module.module_id) for i, n in enumerate(dev) if n.module.axes and i not in held
    )


def _survivors(previous: Mapping, topology: Topology) -> dict[int, int] | None:
    """module id -> new module index if `topology` is `previous.topology` with modules
    removed (each remaining module unchanged and plugged into the same port of the same
    parent), else None (modules were added or moved: register afresh)."""
    old = {int(m.module_id): m for m in previous.topology.modules}
    out: dict[int, int] = {}
    for i, m in enumerate(topology.modules):
        o = old.get(int(m.module_id))
        if o is None:
            return None
        if (
            int(o.kind) != int(m.kind)
            or int(o.parent_id) != int(m.parent_id)
            or (i > 0 and int(o.parent_port) != int(m.parent_port))
            or len(o.axes) != len(m.axes)
            or [(tuple(p.rotation), tuple(p.offset)) for p in o.ports]
            != [(tuple(p.rotation), tuple(p.offset)) for p in m.ports]
        ):
            return None
        out[int(m.module_id)] = i
    return out


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _axes_names(basis: np.ndarray) -> tuple[str, str, str] | None:
    """Column i of a signed permutation = the bone axis of device axis i, as names."""
    r = np.round(basis)
    a = np.abs(r)
    # plain comparisons, not np.allclose: a mapping of a big tree calls this per module
    if np.abs(basis - r).max() > 1e-3 or (a.sum(axis=0) != 1).any() or (a.sum(axis=1) != 1).any():
        return None
    out = []
    for i in range(3):
        k = int(np.argmax(np.abs(r[:, i])))
        out.append(("-" if r[k, i] < 0 else "") + AXIS_NAMES[k])
    return tuple(out)  # type: ignore[return-value]
