"""The IK solvers by name, and `IKHandle`: a handle the user placed (the viewer's mouse pins),
the small typed record a key pose keeps of it.

    IK_SOLVERS   the solver names, in the order the viewer cycles them: "two_bone" (the
                 analytic two-bone solver with a pole), "dls" (damped least squares with
                 limits), "fast" (elastic-energy IK, rig.ik.fast), "ccd"
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal, cast, get_args

import numpy as np

from rig.errors import RigError

__all__ = ["IKSolverName", "IK_SOLVERS", "IKHandle", "check_solver_name"]

IKSolverName = Literal["two_bone", "dls", "fast", "ccd"]
IK_SOLVERS: tuple[IKSolverName, ...] = get_args(IKSolverName)
_BY_NAME: dict[str, IKSolverName] = {name: name for name in IK_SOLVERS}


def check_solver_name(name: str) -> IKSolverName:
    """`name` as an IKSolverName (RigError naming the choices otherwise)."""
    solver = _BY_NAME.get(name)
    if solver is None:
        raise RigError(f"unknown IK solver {name!r}; choose one of {', '.join(IK_SOLVERS)}")
    return solver


@dataclass(frozen=True, kw_only=True)
class IKHandle:
    """A joint held at a model-space target by the user (a mouse pin): `joint` (name),
    `target` (3,) metres, `solver` (which IK solved it) and `chain_length` (joints above it
    that move). Immutable and JSON-ready (`as_dict` / `from_dict`), to be stored with a key."""

    joint: str
    target: tuple[float, float, float]
    solver: IKSolverName = "dls"
    chain_length: int = 2

    def __post_init__(self) -> None:
        target = tuple(float(x) for x in np.asarray(self.target, dtype=np.float64).reshape(-1))
        if len(target) != 3 or not all(np.isfinite(target)):
            raise RigError(f"IK handle on {self.joint!r}: target must be 3 finite numbers")
        object.__setattr__(self, "target", target)
        check_solver_name(self.solver)
        if self.chain_length < 1:
            raise RigError(f"IK handle on {self.joint!r}: chain_length must be at least 1")

    def as_dict(self) -> dict[str, object]:
        return {
            "joint": self.joint,
            "target": list(self.target),
            "solver": self.solver,
            "chain_length": self.chain_length,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> IKHandle:
        """The handle of `as_dict`'s output (RigError naming what is missing or wrong)."""
        try:
            joint, target = data["joint"], data["target"]
        except KeyError as exc:
            raise RigError(f"IK handle: missing {exc.args[0]!r} in {dict(data)!r}") from None
        if not isinstance(joint, str) or not isinstance(target, list | tuple):
            raise RigError(f"IK handle: joint must be a name and target a list, got {data!r}")
        solver = check_solver_name(str(data.get("solver", "dls")))
        chain = data.get("chain_length", 2)
        if not isinstance(chain, int):
            raise RigError(f"IK handle on {joint!r}: chain_length must be an integer")
        return cls(
            joint=joint,
            target=cast(tuple[float, float, float], tuple(target)),
            solver=solver,
            chain_length=chain,
        )
