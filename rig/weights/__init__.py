"""Automatic skinning weights: bone heat diffusion (Baran and Popovic 2007, "Pinocchio").

For every bone b the weights w_b (V,) solve the screened heat equation on the surface

    (L + A H) w_b = A H p_b

L       (V, V) cotangent Laplacian, positive semi-definite (L_ij = -(cot a_ij + cot b_ij) / 2)
A       (V, V) diagonal lumped vertex areas (a third of the adjacent triangle areas); it turns the
        area-normalised Laplacian of the paper into this symmetric system
H       (V, V) diagonal heat: H_ii = c / d_i^2, d_i the distance from vertex i to its nearest
        VISIBLE bone (c = 1, 0 if no bone is visible)
p_b     (V,) 1 where b is vertex i's nearest visible bone (1/k when k bones tie within 1e-8
        relative distance), else 0

All bones share one matrix: one sparse LU factorization (scipy.sparse.linalg.splu) and a single
solve with B right-hand sides. The weights are clamped to [0, 1], summed per joint (a joint with
several children owns several segments), reduced to the `max_influences` largest and normalised.

Visibility ("is the straight segment from the vertex to its closest point on the bone inside
the mesh?") is tested against a voxelised inside/outside volume, as Pinocchio does with its
distance field: the surface is rasterised into a grid (pitch = longest extent /
`voxel_resolution`), a morphological closing seals holes up to a few voxels wide (eye sockets,
open necks), everything not reachable from the grid border is inside, and each vertex-to-bone
segment is sampled every half voxel; per vertex only the nearest bone (and its ties) is tested,
then the next nearest while none is visible (at most 4). It is numpy/scipy only, about 0.1 s
for the 13k-vertex MakeHuman body, and indifferent to non-manifold or multi-part input. Its
limit is the voxel size: gaps narrower than about two voxels (touching fingers) are not seen
as outside.

Coincident vertices (the UV/normal seams of glTF meshes) are welded first so that heat flows
across seams; they get identical weights. Leaf joints' guessed segments are cut where they
leave the mesh.

Robustness, per connected component of the mesh (each reported in `BoneHeatResult.notes`):
- no vertex of the component sees any bone (open or badly placed surface): visibility ignored
  for that component ("visibility ignored");
- zero-area (degenerate) triangles or non-manifold edges: the Laplacian of that component is
  regularised, cotangents clamped to [0, 1e3] plus a tiny uniform (graph Laplacian) term
  ("regularised Laplacian");
- the factorization fails or gives non-finite weights: inverse-square-distance weights to the
  visible candidate bones, or all bones if none is visible ("inverse distance");
- vertices used by no triangle get inverse-distance weights too.
Nothing here raises on bad geometry; only malformed arrays raise RigError.

The modules: `surface` (triangles, welding, the cotangent Laplacian), `bones` (bone segments
and distances), `visibility` (the voxel volume and the segment tests), `heat` (`bone_heat`:
the heat, the solve, the fallbacks and the top-k normalisation).

The second method, bounded biharmonic weights (Jacobson et al. 2011), fills the closed surface
with tetrahedra and solves a bounded QP per joint over them: `bbw` (`bounded_biharmonic`),
`tets` (fTetWild meshing, point location and insertion); `energy` (`dirichlet_energy`) measures
how smooth weights are over the surface (see `bbw` for how the two methods compare by it);
`reweight` gives a whole character new weights by either method (`rig weights`).
"""

from rig.weights.bbw import BBWResult, bounded_biharmonic, bounded_biharmonic_weights
from rig.weights.bones import bone_segments
from rig.weights.energy import dirichlet_energy
from rig.weights.heat import BoneHeatResult, bone_heat, bone_heat_weights
from rig.weights.surface import cotangent_laplacian
from rig.weights.visibility import inside_volume

__all__ = [
    "BBWResult",
    "BoneHeatResult",
    "bone_heat",
    "bone_heat_weights",
    "bone_segments",
    "bounded_biharmonic",
    "bounded_biharmonic_weights",
    "cotangent_laplacian",
    "dirichlet_energy",
    "inside_volume",
]
