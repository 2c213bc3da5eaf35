"""Building a `Character` from a glTF document: which nodes become joints, the skeleton and
its bind pose, the meshes bound to it and the animations that move it.

Model space of the returned `Character` is glTF's scene space: joint world transforms include
the transforms of the skeleton root's ancestors (baked into the root's rest transform), and
skinned vertex data is used as stored (the spec ignores the skinned mesh node's transform).
Unskinned mesh nodes are bound rigidly to their nearest ancestor joint (the node transform is
baked into their positions); a file without skins gets one joint per node.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.character import Character, SkinnedMesh
from rig.errors import FormatError, RigError
from rig.formats.gltf.accessors import mat4_from_columns, read_accessor
from rig.formats.gltf.animations import animated_nodes, read_animation
from rig.formats.gltf.container import parse_document, read_document
from rig.formats.gltf.document import GltfDocument
from rig.formats.gltf.materials import base_color_images, prefetch_images
from rig.formats.gltf.meshes import morph_default_weights, morph_target_names, read_primitive
from rig.formats.gltf.nodes import NodeTable, preorder, read_nodes, skeleton_nodes, unique_names
from rig.skeleton import Skeleton
from rig.transforms import matrix_to_trs


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector while loading: a large file's JSON is millions of
    objects, and every few hundred new ones (each node's lists, each array) make the collector
    walk them all again (half of a 100k-node load). Loading makes no reference cycles; the
    pause is process-wide, but short, and reference counting still frees memory."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def load_gltf(path: str | Path, allow_external_uris: bool = True) -> Character:
    """A `Character` from a .glb/.gltf file (see the module docstring for the model space).
    Buffer and image URIs resolve inside the file's folder only; `allow_external_uris=False`
    refuses every URI that is not a data: URI."""
    with _gc_paused():
        doc = read_document(path, allow_external_uris)
        return _load_checked(doc, Path(path).stem, Path(path))


def load_gltf_bytes(data: bytes, name: str, where: str | None = None) -> Character:
    """A `Character` from the bytes of a .glb or self-contained .gltf that has no folder (e.g.
    a character embedded in a take): no file is ever read, so every buffer or image must be in
    the GLB BIN chunk, a bufferView or a data: URI (FormatError otherwise).

    name   the file name it had (its stem names the character; ".glb" forces GLB parsing)
    where  what errors start with (default `name`)"""
    label = where or name
    glb = Path(name).suffix.lower() == ".glb" or None
    with _gc_paused():
        doc = parse_document(data, label, None, glb=glb)
        return _load_checked(doc, Path(name).stem, None)


def _load_checked(doc: GltfDocument, name: str, source: Path | None) -> Character:
    try:
        return _load_document(doc, name, source)
    except FormatError:
        raise
    except RigError as exc:  # a Skeleton, SkinnedMesh or Channel refusing what it was given
        raise doc.fail(str(exc)) from None
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as exc:
        # a case the checks above missed: still one line naming the file
        raise doc.fail(
            f"malformed glTF: a property is missing or has the wrong type ({exc})"
        ) from None


@dataclass(frozen=True)
class _JointNodes:
    """The nodes that become joints, in node order (the skeleton's preorder comes later).

    nodes     (K,) node indices, increasing
    position  (N,) each node's index in `nodes`, -1 for the nodes that are not joints
    parents   (K,) each joint node's parent as an index into `nodes`, -1 for roots
    """

    nodes: np.ndarray
    position: np.ndarray
    parents: np.ndarray


def _load_document(doc: GltfDocument, name: str, source: Path | None) -> Character:
    # the base colour textures decode on other threads while the nodes, skins and animations
    # are read (leaving the `with` waits for them, also when loading fails)
    image_cache: dict = {}
    images = base_color_images(doc)
    if not images:
        return _read_character(doc, name, source, image_cache)
    with ThreadPoolExecutor(min(len(images), 2), thread_name_prefix="gltf-image") as pool:
        prefetch_images(doc, images, pool, image_cache)
        return _read_character(doc, name, source, image_cache)


def _read_character(
    doc: GltfDocument, name: str, source: Path | None, image_cache: dict
) -> Character:
    nodes = read_nodes(doc)
    skin_joint_lists = [
        doc.refs(skin, "joints", f"skins[{si}]", "nodes")
        for si, skin in enumerate(doc.table("skins"))
    ]
    joints = _joint_nodes(doc, nodes, skin_joint_lists)
    rest = matrix_to_trs(_rest_local(nodes, joints))
    bind_world, bake = _bind_world(doc, nodes, joints, skin_joint_lists)
    skeleton, joint_node = _skeleton(doc, nodes, joints, rest, bind_world)
    node_to_joint = np.full(len(nodes.parents), -1, dtype=np.int64)
    node_to_joint[joint_node] = np.arange(len(joint_node))
    # skeleton roots carry their (non-joint) ancestors' transform in their rest pose; their
    # animation channels get it too
    parents, position = nodes.parents, joints.position
    baked = {
        int(node_to_joint[n]): nodes.world[parents[n]]
        for n in joints.nodes.tolist()
        if parents[n] >= 0 and position[parents[n]] < 0
    }
    node_morphs = _node_morph_names(doc, nodes)
    animations = [
        read_animation(doc, ai, anim, node_to_joint, skeleton, baked, node_morphs)
        for ai, anim in enumerate(doc.table("animations"))
    ]
    meshes = _meshes(
        doc, nodes, skeleton, joint_node, node_to_joint, skin_joint_lists, bake, image_cache
    )
    kept = [a for a in animations if a.channels or a.morph_channels]
    return Character(name, skeleton, meshes, kept, source)


def _mesh_name(doc: GltfDocument, mi: int) -> str:
    return doc.string(doc.table("meshes")[mi], "name", f"meshes[{mi}]") or f"mesh{mi}"


def _node_morph_names(doc: GltfDocument, nodes: NodeTable) -> dict[int, tuple[str, ...]]:
    """The morph target names (M,) of each mesh node whose mesh has morph targets."""
    out = {}
    mesh_table = doc.table("meshes")
    for ni, mi in enumerate(nodes.mesh):
        if mi >= 0:
            names = morph_target_names(doc, mi, mesh_table[mi], _mesh_name(doc, mi))
            if names:
                out[ni] = names
    return out


def _joint_nodes(
    doc: GltfDocument, nodes: NodeTable, skin_joint_lists: list[list[int]]
) -> _JointNodes:
    """Which nodes become joints: those `skeleton_nodes` picks for a skinned file, else every
    node of the default scene (or of all roots when there is no scene)."""
    parents = nodes.parents
    n_nodes = len(parents)
    if skin_joint_lists:
        joint_nodes = list(dict.fromkeys(n for sj in skin_joint_lists for n in sj))
        if not joint_nodes:
            raise doc.fail("the skin has no joints")
        included = skeleton_nodes(doc, nodes, joint_nodes, animated_nodes(doc))
    else:
        animated_nodes(doc)  # checks the channels' targets like the skinned path does
        scene_index = doc.integer(doc.json, "scene", "", 0)
        scenes = doc.table("scenes")
        if 0 <= scene_index < len(scenes):
            roots = doc.refs(scenes[scene_index], "nodes", f"scenes[{scene_index}]", "nodes")
        else:
            roots = [i for i in range(n_nodes) if parents[i] < 0]
        included = bytearray(n_nodes)
        stack = list(roots)
        while stack:
            i = stack.pop()
            if not included[i]:
                included[i] = 1
                stack.extend(nodes.children[i])
        if not any(included):
            raise doc.fail("has no nodes to build a skeleton from")
    order_nodes = np.flatnonzero(np.frombuffer(bytes(included), dtype=np.uint8))
    position = np.full(n_nodes, -1, dtype=np.int64)
    position[order_nodes] = np.arange(len(order_nodes))
    node_parents = np.asarray(parents, dtype=np.int64)[order_nodes]
    sk_parents = np.where(node_parents >= 0, position[np.maximum(node_parents, 0)], -1)
    return _JointNodes(order_nodes, position, sk_parents)


def _rest_local(nodes: NodeTable, joints: _JointNodes) -> np.ndarray:
    """(K, 4, 4) rest transforms of the joint nodes: local, but a skeleton root carries its
    ancestors' transforms (its scene-space transform)."""
    order_nodes = joints.nodes
    is_child = (joints.parents >= 0)[:, None, None]
    return np.where(is_child, nodes.local[order_nodes], nodes.world[order_nodes])


def _bind_world(
    doc: GltfDocument, nodes: NodeTable, joints: _JointNodes, skin_joint_lists: list[list[int]]
) -> tuple[np.ndarray, np.ndarray]:
    """(bind_world (K, 4, 4): each joint node's transform at bind time, the inverse of its
    inverse bind matrix (its rest world transform when no skin binds it), bake (4, 4): the
    transform baked into the skinned vertices, see below)."""
    skins = doc.table("skins")
    world, position = nodes.world, joints.position
    bind_world = world[joints.nodes].copy()
    for si in reversed(range(len(skins))):  # the first skin wins on conflicts
        sj = skin_joint_lists[si]
        where = f"skins[{si}]"
        ibm_index = doc.ref(skins[si], "inverseBindMatrices", where, "accessors")
        if ibm_index is None or not sj:
            mats = np.broadcast_to(np.eye(4), (len(sj), 4, 4))
        else:
            ibm = read_accessor(doc, ibm_index, f"skin {si} inverseBindMatrices")
            if ibm.shape != (len(sj), 16):
                raise doc.fail(f"skin {si}: inverseBindMatrices must be {len(sj)} MAT4")
            mats = mat4_from_columns(ibm)
        if len(sj):
            det = np.linalg.det(mats)
            if np.any(~(np.abs(det) > 1e-30)):
                k = int(np.flatnonzero(~(np.abs(det) > 1e-30))[0])
                raise doc.fail(f"inverse bind matrix of joint node {sj[k]} is singular")
            bind_world[position[sj]] = np.linalg.inv(mats)
    # Exporters often put the whole rig under a node (Z-up to Y-up, armature scale) that the
    # inverse bind matrices do not include: then every skin joint's rest @ inverse bind is the
    # same matrix C. Baking C into the skinned vertices (and out of the inverse binds) makes the
    # bind mesh the mesh seen at the rest pose, with an identity palette; skinning is unchanged.
    bake = np.eye(4)
    if skins:
        skin_nodes = np.array([n for sj in skin_joint_lists for n in sj], dtype=np.int64)
        rb = world[skin_nodes] @ np.linalg.inv(bind_world[position[skin_nodes]])
        size = max(1.0, float(np.abs(rb[:, :3, 3]).max()))
        if np.allclose(rb, rb[0], atol=1e-4 * size, rtol=0) and abs(np.linalg.det(rb[0])) > 1e-12:
            bake = rb[0]
            unique = np.unique(position[skin_nodes])
            bind_world[unique] = bake @ bind_world[unique]
    return bind_world, bake


def _skeleton(
    doc: GltfDocument,
    nodes: NodeTable,
    joints: _JointNodes,
    rest: tuple[np.ndarray, np.ndarray, np.ndarray],
    bind_world: np.ndarray,
) -> tuple[Skeleton, np.ndarray]:
    """(the Skeleton of the joint nodes, joint_node (J,): each joint's node).
    `rest` is the joint nodes' rest (t (K, 3), q (K, 4), s (K, 3)); degenerate rest or bind
    transforms are refused naming the node."""
    order_nodes, sk_parents = joints.nodes, joints.parents
    t, q, s = rest
    singular = ~(np.abs(np.linalg.det(bind_world)) > 1e-30)
    if np.any(singular):
        node = int(order_nodes[int(np.flatnonzero(singular)[0])])
        raise doc.fail(
            f"node {node}: its transform is singular (a zero scale?), so it cannot be a joint"
        )
    inverse_bind = np.linalg.inv(bind_world)
    for what, arr in (("rest transform", t), ("rest transform", q), ("rest transform", s),
                      ("bind transform", inverse_bind)):  # fmt: skip
        bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
        if bad.any():
            node = int(order_nodes[int(np.flatnonzero(bad)[0])])
            raise doc.fail(f"node {node}: its {what} is degenerate (a zero or huge scale?)")
    names = unique_names(nodes, order_nodes.tolist())
    order = preorder(sk_parents.tolist())
    new_index = np.empty(len(order), dtype=np.int64)
    new_index[order] = np.arange(len(order))
    picked = sk_parents[order]
    skeleton = Skeleton(  # the joint order of Skeleton.from_unordered, built in O(J)
        names=tuple(names[i] for i in order.tolist()),
        parents=np.where(picked >= 0, new_index[np.maximum(picked, 0)], -1),
        rest_translations=t[order],
        rest_rotations=q[order],
        rest_scales=s[order],
        inverse_bind=inverse_bind[order],
    )
    return skeleton, order_nodes[order]


def _meshes(
    doc: GltfDocument,
    nodes: NodeTable,
    skeleton: Skeleton,
    joint_node: np.ndarray,
    node_to_joint: np.ndarray,
    skin_joint_lists: list[list[int]],
    bake: np.ndarray,
    cache: dict,
) -> list[SkinnedMesh]:
    """The primitives of every mesh node, in node order: a skinned node's bound by its skin
    (vertices in bind-pose model space through `bake`), an unskinned node's bound rigidly to
    its nearest ancestor joint (its rest placement carried into that joint's bind pose)."""
    parents, world = nodes.parents, nodes.world
    joint_rest_world = world[joint_node]
    joint_bind_world = np.linalg.inv(skeleton.inverse_bind)
    meshes: list[SkinnedMesh] = []
    # `cache`: materials and decoded images (or their pending decodes), shared by the
    # primitives using them
    mesh_table = doc.table("meshes")
    for ni in range(len(parents)):
        mi = nodes.mesh[ni]
        if mi < 0:
            continue
        mesh = mesh_table[mi]
        skin_joints = None
        rigid = 0
        if nodes.skin[ni] >= 0:
            skin_joints = node_to_joint[np.asarray(skin_joint_lists[nodes.skin[ni]], np.int64)]
            xform = bake
        else:
            anc = ni
            while anc >= 0 and node_to_joint[anc] < 0:
                anc = parents[anc]
            rigid = int(node_to_joint[anc]) if anc >= 0 else 0
            # the node's rest placement, carried into the bind pose of the joint it follows
            rest = joint_rest_world[rigid]
            if not abs(np.linalg.det(rest[:3, :3])) > 1e-30:
                raise doc.fail(
                    f"node {ni}: the joint its mesh follows has a singular rest transform"
                )
            xform = joint_bind_world[rigid] @ np.linalg.inv(rest) @ world[ni]
        prims = doc.objects(mesh, "primitives", f"meshes[{mi}]")
        mesh_name = _mesh_name(doc, mi)
        names = morph_target_names(doc, mi, mesh, mesh_name)
        defaults = morph_default_weights(doc, mi, mesh, doc.table("nodes")[ni], ni, len(names))
        for pi, prim in enumerate(prims):
            part = read_primitive(
                doc, mi, pi, prim, skin_joints, xform, rigid, cache, names, defaults
            )
            if part is None:
                continue
            part.name = mesh_name if len(prims) == 1 else f"{mesh_name}.{pi}"
            meshes.append(part)
    return meshes
