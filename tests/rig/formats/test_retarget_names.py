"""The alias table's naming schemes: each scheme's names of the humanoid match ours by name
(`match_joints`) and stand for the same canonical joints (`joint_role`)."""

from __future__ import annotations

import pytest

from rig.formats.retarget import ALIASES, joint_role, match_joints
from rig.skeleton import Skeleton
from tests.support.humanoid import build_skeleton

# our canonical name -> the name in each scheme
SCHEMES = {
    "mixamo": {"hips": "mixamorig:Hips", "l_upper_arm": "mixamorig:LeftArm",
               "r_forearm": "mixamorig:RightForeArm", "l_thigh": "mixamorig:LeftUpLeg",
               "r_shin": "mixamorig:RightLeg", "l_foot": "mixamorig:LeftFoot"},
    "cmu": {"hips": "root", "l_upper_arm": "lhumerus", "r_forearm": "rradius",
            "l_thigh": "lfemur", "r_shin": "rtibia", "l_foot": "lfoot"},
    "unity": {"hips": "Hips", "l_upper_arm": "LeftUpperArm", "r_forearm": "RightLowerArm",
              "l_thigh": "LeftUpperLeg", "r_shin": "RightLowerLeg", "l_foot": "LeftFoot"},
    "vrm": {"hips": "hips", "l_upper_arm": "leftUpperArm", "r_forearm": "rightLowerArm",
            "l_thigh": "leftUpperLeg", "r_shin": "rightLowerLeg", "l_foot": "leftFoot"},
    "blender": {"hips": "Hips", "l_upper_arm": "upper_arm.L", "r_forearm": "forearm.R",
                "l_thigh": "thigh.L", "r_shin": "shin.R", "l_foot": "foot.L"},
}  # fmt: skip


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_scheme_names_match_ours(scheme):
    ours = build_skeleton()
    renamed = SCHEMES[scheme]
    theirs = Skeleton(
        names=tuple(renamed.get(n, f"other_{i}") for i, n in enumerate(ours.names)),
        parents=ours.parents,
        rest_translations=ours.rest_translations,
        rest_rotations=ours.rest_rotations,
        rest_scales=None,
        inverse_bind=None,
    )
    pairs = match_joints(theirs, ours)  # target (ours) joint -> source (theirs) joint
    for canonical, name in renamed.items():
        assert joint_role(name) == canonical, name
        assert pairs[ours.index(canonical)] == theirs.index(name), name


def test_roles_are_keys_of_the_table_and_unknown_names_have_none():
    assert joint_role("upper_arm.R") == "r_upper_arm" and "r_upper_arm" in ALIASES
    assert joint_role("Armature|mixamorig:LeftHand") == "l_hand"
    assert joint_role("tail.003") is None and joint_role("") is None
