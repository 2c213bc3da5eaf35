"""Regenerate rig/data/default_character.glb from the CC0 MakeHuman base mesh.

    python tools/make_default_character.py [--mesh ../shared/assets/mesh/makehuman_base_hm08.obj]

Keeps the OBJ group `body` (triangulated), places the joints of `rig.formats.default` at the
centroids of MakeHuman's `joint-*` helper groups, scales to metres with the feet on y = 0,
computes bone heat weights (`rig.weights`), writes the .glb with `rig.formats.gltf.save_gltf`
and loads it back with the glTF loader to check it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MESH = ROOT / ".." / "shared" / "assets" / "mesh" / "makehuman_base_hm08.obj"


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from rig.formats.default import DATA_FILE, build_default_character
    from rig.formats.gltf import load_gltf, save_gltf

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", type=Path, default=DEFAULT_MESH, help="MakeHuman hm08 OBJ")
    parser.add_argument("-o", "--output", type=Path, default=ROOT / "rig" / "data" / DATA_FILE)
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    character = build_default_character(args.mesh.resolve(), progress=True)
    t1 = time.perf_counter()
    save_gltf(args.output, character, animations=[])
    back = load_gltf(args.output)
    mesh = back.meshes[0]
    lo, hi = back.bounds()
    size = args.output.stat().st_size
    print(
        f"{args.output}: {back.skeleton.num_joints} joints, {mesh.num_vertices} vertices, "
        f"{len(mesh.faces)} triangles, height {hi[1] - lo[1]:.3f} m, {size / 1e6:.2f} MB "
        f"(weights {t1 - t0:.1f} s)"
    )
    assert back.skeleton.names == character.skeleton.names
    assert np.allclose(mesh.positions, character.meshes[0].positions, atol=1e-6)
    if size > 2_000_000:
        print("warning: the default character is larger than 2 MB", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
