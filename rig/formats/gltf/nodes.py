"""The glTF node hierarchy in arrays: checked nodes, local and scene-space transforms, the
breadth-first order, and which nodes become the joints of a skinned file.

Everything here is linear in the node count and never recursive (100k-deep chains load):
value types are checked for all nodes at once, and walks up the hierarchy stop at nodes an
earlier walk passed.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from rig import kernels
from rig.formats.gltf.accessors import mat4_from_columns
from rig.formats.gltf.document import GltfDocument, json_kind, shown
from rig.transforms import trs_to_matrix


@dataclass
class NodeTable:
    """The node hierarchy in arrays (N nodes).

    local    (N, 4, 4) local transforms; world (N, 4, 4) scene-space transforms (metres)
    parents  N parent nodes or -1; depth: N depths, 0 for roots (lists: read one at a time)
    order    the N nodes, parents before children (breadth first from the roots)
    mesh, skin  N indices or -1; names: N node names (None where unnamed)
    children    per node, its child nodes
    """

    local: np.ndarray
    world: np.ndarray
    parents: list[int]
    depth: list[int]
    order: list[int]
    mesh: list[int]
    skin: list[int]
    names: list[str | None]
    children: list[list[int]]


def read_nodes(doc: GltfDocument) -> NodeTable:
    """Check every node and build the hierarchy and transforms in time linear in N."""
    nodes = doc.table("nodes")
    n = len(nodes)
    parents = [-1] * n
    children: list[list[int]] = [[]] * n
    mesh: list = [None] * n  # raw JSON values until checked, then -1 for none
    skin: list = [None] * n
    names: list[str | None] = [None] * n
    trs_t = [[0.0, 0.0, 0.0]] * n
    trs_r = [[0.0, 0.0, 0.0, 1.0]] * n
    trs_s = [[1.0, 1.0, 1.0]] * n
    matrices: dict[int, list] = {}
    # The loop does only what must be per node (the hierarchy, shapes); value types are
    # checked for all nodes at once afterwards, and the slow per-node checks run only to word
    # an error naming the node, the key and the value.
    for i, node in enumerate(nodes):
        kids = node.get("children")
        if kids is not None:
            if type(kids) is not list:
                raise doc.fail(f"nodes[{i}].children must be an array, not {json_kind(kids)}")
            for c in kids:
                if type(c) is not int or not 0 <= c < n:
                    raise doc.fail(f"node {i} has child {shown(c)}, which does not exist")
                if parents[c] >= 0:
                    raise doc.fail(f"node {c} has two parents ({parents[c]} and {i})")
                parents[c] = i
            children[i] = kids
        v = node.get("translation")
        if v is not None:
            if type(v) is not list or len(v) != 3:
                doc.nums(node, "translation", f"nodes[{i}]", 3)  # raises
            trs_t[i] = v
        v = node.get("rotation")
        if v is not None:
            if type(v) is not list or len(v) != 4:
                doc.nums(node, "rotation", f"nodes[{i}]", 4)
            trs_r[i] = v
        v = node.get("scale")
        if v is not None:
            if type(v) is not list or len(v) != 3:
                doc.nums(node, "scale", f"nodes[{i}]", 3)
            trs_s[i] = v
        if "matrix" in node:
            mat = doc.nums(node, "matrix", f"nodes[{i}]", 16)
            if mat is not None:
                matrices[i] = mat
        v = node.get("mesh")
        if v is not None:
            mesh[i] = v
        v = node.get("skin")
        if v is not None:
            skin[i] = v
        names[i] = node.get("name")

    for key, store in (("translation", trs_t), ("rotation", trs_r), ("scale", trs_s)):
        if not set(map(type, itertools.chain.from_iterable(store))) <= {int, float}:
            size = len(store[0])
            for i, node in enumerate(nodes):
                doc.nums(node, key, f"nodes[{i}]", size)
    for key, values, table in (("mesh", mesh, "meshes"), ("skin", skin, "skins")):
        present = [v for v in values if v is not None]
        count = len(doc.table(table))
        if not (
            set(map(type, present)) <= {int}
            and (not present or (min(present) >= 0 and max(present) < count))
        ):
            for i, node in enumerate(nodes):
                doc.ref(node, key, f"nodes[{i}]", table)  # raises at the first bad one
        values[:] = [-1 if v is None else v for v in values]
    if not set(map(type, names)) <= {str, type(None)}:
        for i, node in enumerate(nodes):
            doc.string(node, "name", f"nodes[{i}]")
    local = _local_transforms(doc, trs_t, trs_r, trs_s, matrices)
    order, depth = _breadth_first(doc, parents, children)
    # world = world[parent] @ local, parents first: the one FK kernel (linear, no recursion)
    world = kernels.compose(kernels.fk_plan(parents), local, np.empty_like(local))
    return NodeTable(local, world, parents, depth, order, mesh, skin, names, children)


def _local_transforms(
    doc: GltfDocument,
    trs_t: list[list],
    trs_r: list[list],
    trs_s: list[list],
    matrices: dict[int, list],
) -> np.ndarray:
    """(N, 4, 4) local transforms of the nodes from their TRS lists (N of 3, 4, 3 numbers,
    types checked) and their `matrix` values (node index -> 16 column-major numbers); the
    values checked finite, rotations non-zero, matrices affine."""
    nodes = doc.table("nodes")
    n = len(nodes)
    t = np.array(trs_t, dtype=np.float64).reshape(n, 3)
    r = np.array(trs_r, dtype=np.float64).reshape(n, 4)
    s = np.array(trs_s, dtype=np.float64).reshape(n, 3)
    for key, arr in (("translation", t), ("rotation", r), ("scale", s)):
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():  # 1e999 in the JSON reads as infinity
            i = int(np.flatnonzero(bad)[0])
            doc.nums(nodes[i], key, f"nodes[{i}]", arr.shape[1])  # raises, naming the element
    length = np.linalg.norm(r, axis=1)
    if np.any(length < 1e-6):
        i = int(np.flatnonzero(length < 1e-6)[0])
        raise doc.fail(f"nodes[{i}].rotation = {shown(nodes[i]['rotation'])} is not a rotation")
    local = trs_to_matrix(t, r / length[:, None], s) if n else np.zeros((0, 4, 4))
    for i, m in matrices.items():
        mat = mat4_from_columns(np.asarray(m, dtype=np.float64))
        if np.abs(mat[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
            raise doc.fail(
                f"nodes[{i}].matrix = {shown(m)} is not an affine transform "
                "(its last row must be 0, 0, 0, 1)"
            )
        local[i] = mat
    return local


def _breadth_first(
    doc: GltfDocument, parents: list[int], children: list[list[int]]
) -> tuple[list[int], list[int]]:
    """(order: the N nodes breadth first from the roots, depth: N depths), or FormatError
    naming a node on a cycle. Every node is reached exactly once unless it is on a cycle (a
    node has at most one parent), so this is linear and never recursive."""
    n = len(parents)
    order = [i for i in range(n) if parents[i] < 0]
    depth = [0] * n
    k = 0
    while k < len(order):
        i = order[k]
        k += 1
        d = depth[i] + 1
        for c in children[i]:
            depth[c] = d
        order.extend(children[i])
    if len(order) != n:
        reached = bytearray(n)
        for i in order:
            reached[i] = 1
        first = reached.index(0)
        raise doc.fail(f"the node hierarchy has a cycle through node {first}")
    return order, depth


def unique_names(nodes: NodeTable, picked: list[int]) -> list[str]:
    """Joint names of the nodes `picked`: the node's name, "node<i>" when it has none, and a
    suffix "_<i>" on a repeated name."""
    raw = [nodes.names[i] or f"node{i}" for i in picked]
    if len(set(raw)) == len(raw):
        return raw
    names: list[str] = []
    seen: set[str] = set()
    for i in picked:
        base = nodes.names[i] or f"node{i}"
        name = base
        k = 0
        while name in seen:  # "a", "a" -> "a", "a_7" (never a clash with a later "a_7")
            name = f"{base}_{i}" if k == 0 else f"{base}_{i}_{k}"
            k += 1
        seen.add(name)
        names.append(name)
    return names


def preorder(parents: list[int]) -> np.ndarray:
    """(J,) the depth-first preorder of a forest given by `parents` (roots and children in
    index order), as `Skeleton.from_unordered` orders joints; iterative, linear in J."""
    n = len(parents)
    children: list[list[int]] = [[] for _ in range(n)]
    roots: list[int] = []
    for i, p in enumerate(parents):
        (roots if p < 0 else children[p]).append(i)
    order: list[int] = []
    stack = roots[::-1]
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(children[i][::-1])
    return np.array(order, dtype=np.int64)


def skeleton_nodes(
    doc: GltfDocument, nodes: NodeTable, joint_nodes: list[int], animated: set[int]
) -> bytearray:
    """The nodes that become joints of a skinned file: everything from the skin joints' common
    ancestor down to each joint (from each root when there is none), plus an animated ancestor
    of that common ancestor (root motion on an "Armature" node) and what lies between. Linear:
    every walk up stops at a node an earlier walk passed."""
    parents, depth = nodes.parents, nodes.depth
    n = len(parents)
    on_path = bytearray(n)
    x = joint_nodes[0]
    while x >= 0:
        on_path[x] = 1
        x = parents[x]
    meet = [-2] * n  # the node of the first joint's path each visited node leads up to
    lca_depth = depth[joint_nodes[0]]
    common = True
    for j in joint_nodes[1:]:
        walk = []
        x = j
        while x >= 0 and not on_path[x] and meet[x] == -2:
            walk.append(x)
            x = parents[x]
        hit = -1 if x < 0 else (x if on_path[x] else meet[x])
        for w in walk:
            meet[w] = hit
        if hit < 0:
            common = False
        else:
            lca_depth = min(lca_depth, depth[hit])
    top = 0
    if common:
        top = lca_depth
        x = joint_nodes[0]
        while depth[x] > lca_depth:
            x = parents[x]
        x = parents[x]  # strictly above the common ancestor
        while x >= 0:
            if x in animated:
                top = depth[x]
            x = parents[x]
    included = bytearray(n)
    for j in joint_nodes:
        x = j
        while x >= 0 and not included[x] and depth[x] >= top:
            included[x] = 1
            x = parents[x]
    return included
