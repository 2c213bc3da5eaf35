"""Inverse kinematics on a `Skeleton`: CCD, damped least squares (several effectors, position and
orientation targets) and the analytic two-bone solver, with locked joints and joint limits.

Conventions are those of `rig.transforms` (quaternions (x, y, z, w), column vectors, right-handed,
Y up, metres, radians). Every solver takes a pose (local_rotations (J, 4), local_translations
(J, 3) or None for the rest ones), changes only joint ROTATIONS (never translations), and returns
an `IKResult` with the new local rotations (J, 4), the residual error and the iterations.

Chains: a target on joint `j` with `chain_length = n` moves the n joints above j (its parent, the
grandparent, ...; None = every ancestor up to the root), plus j itself when the target has a
rotation. `locked` joints never change. With `limits=True` every changed joint is kept inside the
skeleton's Euler limits (see `rig.skeleton.apply_limits`); an axis whose min == max is treated as
fixed, so a knee limited to X only behaves as a hinge.

The package (this module is its API; import from `rig.ik`):
    targets     IKTarget, IKResult and the checks every solver shares
    two_bone    solve_two_bone (positions), solve_two_bone_chain (one chain of a pose),
                TwoBoneChains + solve_two_bone_batch (several chains of one pose at once)
    ccd         solve_ccd
    dls         DLSSolver, solve_dls, solve_layout; dls_layout: DLSLayout (immutable) and
                DLSScratch (a solve's buffers); dls_scalar: the small problems' loop;
                dls_schedule: the damping schedule both loops follow
    limits      the limit clamp and classification inside the solvers
    scalar      the Python-float kernels of the small chains (the numpy ones: rig.kernels)
    fast        FASTSolver, solve_fast, SkinHandle: elastic-energy IK (Jacobson et al. 2012);
                fast_setup: FASTModel (a character's precomputed matrices, read-only) and
                triangle_distortion (the skin distortion measure)
    handles     IK_SOLVERS (the solvers by name), IKHandle (a user's pin, kept with a key)
"""

from rig.ik.ccd import solve_ccd
from rig.ik.dls import DLS_LAYOUT_CACHE, DLSLayoutCache, DLSSolver, solve_dls, solve_layout
from rig.ik.dls_layout import DLSLayout, DLSLoop, DLSScratch
from rig.ik.fast import FASTLayout, FASTScratch, FASTSolver, SkinHandle, solve_fast
from rig.ik.fast_setup import FASTModel, triangle_distortion
from rig.ik.handles import IK_SOLVERS, IKHandle, IKSolverName
from rig.ik.targets import IKResult, IKTarget
from rig.ik.two_bone import (
    TwoBoneBatch,
    TwoBoneChains,
    TwoBoneSolution,
    solve_two_bone,
    solve_two_bone_batch,
    solve_two_bone_chain,
)

__all__ = [
    "IKTarget",
    "IKResult",
    "TwoBoneSolution",
    "TwoBoneChains",
    "TwoBoneBatch",
    "solve_ccd",
    "DLSSolver",
    "DLSLayout",
    "DLSScratch",
    "DLSLoop",
    "DLSLayoutCache",
    "DLS_LAYOUT_CACHE",
    "solve_dls",
    "solve_layout",
    "solve_two_bone",
    "solve_two_bone_chain",
    "solve_two_bone_batch",
    "FASTModel",
    "FASTLayout",
    "FASTScratch",
    "FASTSolver",
    "SkinHandle",
    "solve_fast",
    "triangle_distortion",
    "IK_SOLVERS",
    "IKSolverName",
    "IKHandle",
]
