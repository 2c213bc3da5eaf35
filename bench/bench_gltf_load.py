"""glTF loading benchmark: `rig.formats.gltf.load_gltf` against `trimesh.load`, side by side.

    python bench/bench_gltf_load.py [--rounds 5] [--nodes 100000] [--no-samples]

Files: a generated crowd of 80 skinned characters (80 skins of 12-joint chains, about 1,000
nodes, 80 meshes, an animation on every joint), a generated 100,000-node forest (1,000 chains
of 100 nodes, one small mesh), and every .glb/.gltf under ../shared/assets/gltf. Each row is the
median over `rounds` loads (after one warm-up load, which also checks that both loaders read
the file); the rounds alternate between the two loaders so that load changes hit them alike.
trimesh does not read skins or animations, so it does less work than we do. Run it alone on a
quiet machine: the load average is printed first.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ASSETS = (ROOT / ".." / "shared" / "assets").resolve()


class _Bin:
    """One GLB buffer: bufferViews and accessors appended as arrays (4-byte aligned)."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def accessor(self, array: np.ndarray, component: int, kind: str, **extra) -> int:
        data = np.ascontiguousarray(array).tobytes()
        self.views.append({"buffer": 0, "byteOffset": self.size, "byteLength": len(data)})
        pad = b"\0" * ((4 - len(data) % 4) % 4)
        self.chunks += [data, pad]
        self.size += len(data) + len(pad)
        acc = {"bufferView": len(self.views) - 1, "componentType": component, "count": len(array),
               "type": kind, **extra}  # fmt: skip
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def blob(self) -> bytes:
        return b"".join(self.chunks)


def glb(gltf: dict, blob: bytes) -> bytes:
    """A GLB container of the JSON `gltf` and the BIN chunk `blob`."""
    js = json.dumps(gltf, separators=(",", ":")).encode()
    js += b" " * ((4 - len(js) % 4) % 4)
    blob += b"\0" * ((4 - len(blob) % 4) % 4)
    total = 12 + 8 + len(js) + (8 + len(blob) if blob else 0)
    out = struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(js), 0x4E4F534A) + js
    if blob:
        out += struct.pack("<II", len(blob), 0x004E4942) + blob
    return out


def crowd_gltf(skins: int = 80, chain: int = 12, segments: int = 8, keys: int = 30) -> bytes:
    """GLB bytes of `skins` skinned tubes side by side, each on its own chain of `chain` joints
    (1 + skins * (chain + 1) nodes), with one animation turning every joint (`keys` keys)."""
    b = _Bin()
    nodes: list[dict] = [{"name": "crowd", "children": []}]
    meshes, skin_list, samplers, channels = [], [], [], []
    rings = chain + 1
    ys = np.linspace(0.0, 1.8, rings)
    ang = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    y, a = np.meshgrid(ys, ang, indexing="ij")
    ring_pos = np.stack([0.1 * np.cos(a), y, 0.1 * np.sin(a)], -1).reshape(-1, 3)
    ring_nrm = np.stack([np.cos(a), 0 * a, np.sin(a)], -1).reshape(-1, 3).astype("<f4")
    r, s = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    v00 = r * segments + s
    v01 = r * segments + (s + 1) % segments
    faces = np.concatenate(
        [
            np.stack([v00, v00 + segments, v01], -1),
            np.stack([v01, v00 + segments, v01 + segments], -1),
        ]
    ).reshape(-1)
    bone = np.minimum((ring_pos[:, 1] / 1.8 * (chain - 1)).round().astype(int), chain - 1)
    joints = np.zeros((len(ring_pos), 4), "<u2")
    joints[:, 0] = bone
    weights = np.zeros((len(ring_pos), 4), "<f4")
    weights[:, 0] = 1.0
    times = np.linspace(0.0, 1.0, keys).astype("<f4")
    t_acc = b.accessor(times, 5126, "SCALAR", min=[0.0], max=[1.0])
    angle = 0.3 * np.sin(np.linspace(0.0, 2 * np.pi, keys))
    rot = np.zeros((keys, 4), "<f4")
    rot[:, 2], rot[:, 3] = np.sin(angle / 2), np.cos(angle / 2)
    r_acc = b.accessor(rot, 5126, "VEC4")
    step = 1.8 / (chain - 1)
    for k in range(skins):
        offset = np.array([(k % 10) * 0.5, 0.0, (k // 10) * 0.5])
        pos = (ring_pos + offset).astype("<f4")
        attrs = {
            "POSITION": b.accessor(
                pos, 5126, "VEC3", min=pos.min(0).tolist(), max=pos.max(0).tolist()
            ),
            "NORMAL": b.accessor(ring_nrm, 5126, "VEC3"),
            "JOINTS_0": b.accessor(joints, 5123, "VEC4"),
            "WEIGHTS_0": b.accessor(weights, 5126, "VEC4"),
        }
        indices = b.accessor(faces.astype("<u2"), 5123, "SCALAR")
        meshes.append(
            {"name": f"tube{k}", "primitives": [{"attributes": attrs, "indices": indices}]}
        )
        first = len(nodes)
        ibm = np.tile(np.eye(4), (chain, 1, 1))
        for j in range(chain):
            node = {
                "name": f"c{k}_j{j}",
                "translation": offset.tolist() if j == 0 else [0, step, 0],
            }
            if j + 1 < chain:
                node["children"] = [first + j + 1]
            nodes.append(node)
            ibm[j, :3, 3] = -(offset + [0.0, step * j, 0.0])
            samplers.append({"input": t_acc, "output": r_acc})
            channels.append({"sampler": len(samplers) - 1,
                             "target": {"node": first + j, "path": "rotation"}})  # fmt: skip
        ibm_acc = b.accessor(np.swapaxes(ibm, 1, 2).reshape(chain, 16).astype("<f4"), 5126, "MAT4")
        skin_list.append({"joints": list(range(first, first + chain)), "inverseBindMatrices": ibm_acc,
                          "skeleton": first})  # fmt: skip
        nodes.append({"name": f"tube{k}", "mesh": k, "skin": k})
        nodes[0]["children"] += [first, len(nodes) - 1]
    blob = b.blob()
    gltf = {
        "asset": {"version": "2.0", "generator": "bench_gltf_load"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "meshes": meshes,
        "skins": skin_list,
        "animations": [{"name": "sway", "samplers": samplers, "channels": channels}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": len(blob)}],
    }
    return glb(gltf, blob)


def forest_gltf(nodes: int = 100_000, chain: int = 100) -> bytes:
    """GLB bytes of `nodes` nodes: chains of `chain` nodes (each a small translation and turn)
    under one root, and one triangle mesh on the root; no skins (one joint per node)."""
    b = _Bin()
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4")
    attrs = {"POSITION": b.accessor(pos, 5126, "VEC3", min=[0, 0, 0], max=[1, 1, 0])}
    out: list[dict] = [{"name": "root", "mesh": 0, "children": []}]
    q = [0.0, 0.0, float(np.sin(0.01)), float(np.cos(0.01))]
    while len(out) < nodes:
        first = len(out)
        n = min(chain, nodes - first)
        out[0]["children"].append(first)
        for j in range(n):
            node = {"name": f"n{first + j}", "translation": [0.0, 0.01, 0.0], "rotation": q}
            if j + 1 < n:
                node["children"] = [first + j + 1]
            out.append(node)
    blob = b.blob()
    gltf = {
        "asset": {"version": "2.0", "generator": "bench_gltf_load"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": out,
        "meshes": [{"primitives": [{"attributes": attrs}]}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": len(blob)}],
    }
    return glb(gltf, blob)


def _time(fn, path: Path) -> float:
    start = time.perf_counter()
    fn(path)
    return (time.perf_counter() - start) * 1e3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--nodes", type=int, default=100_000, help="nodes of the forest file")
    parser.add_argument("--no-samples", action="store_true", help="skip ../shared/assets")
    args = parser.parse_args(argv)

    import trimesh

    from rig.formats.gltf import load_gltf

    def ours(path: Path) -> None:
        load_gltf(path)

    def theirs(path: Path) -> None:
        trimesh.load(str(path))

    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores; "
          f"median of {args.rounds} loads, ms")  # fmt: skip
    with tempfile.TemporaryDirectory() as folder:
        files: list[tuple[str, Path]] = []
        crowd = Path(folder) / "crowd.glb"
        crowd.write_bytes(crowd_gltf())
        files.append(("crowd (1,041 nodes, 80 skins)", crowd))
        forest = Path(folder) / "forest.glb"
        forest.write_bytes(forest_gltf(args.nodes))
        files.append((f"forest ({args.nodes:,} nodes)", forest))
        if not args.no_samples and ASSETS.is_dir():
            for p in sorted((ASSETS / "gltf").rglob("*.gl[tb]*")):
                if p.suffix.lower() in (".glb", ".gltf"):
                    files.append((str(p.relative_to(ASSETS / "gltf")), p))
        width = max(len(name) for name, _ in files)
        print(f"{'file':<{width}}  {'ours':>9}  {'trimesh':>9}  {'ratio':>6}")
        worst = 0.0
        for name, path in files:
            ours(path)  # warm-up (imports, caches) and a check that both read it
            theirs(path)
            a, b = [], []
            for _ in range(args.rounds):
                a.append(_time(ours, path))
                b.append(_time(theirs, path))
            ta, tb = statistics.median(a), statistics.median(b)
            worst = max(worst, ta / tb)
            print(f"{name:<{width}}  {ta:9.1f}  {tb:9.1f}  {ta / tb:6.2f}")
            sys.stdout.flush()
        print(f"worst ratio {worst:.2f} (target: at most 3)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
