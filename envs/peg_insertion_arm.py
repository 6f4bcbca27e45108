"""Square peg-in-hole with the peg held by a 7-DoF arm (a Franka Emika Panda model) under
operational-space impedance control through its joint torques (envs/insertion_arm.py).

peg_insertion in every way a policy sees; the peg is a geom of the arm's hand
(envs/assets/panda_arm.xml), its frame the site "peg".
"""

from __future__ import annotations

import dataclasses

from envs.insertion_arm import POSTURE, ArmConfig, ArmInsertion
from envs.peg_insertion import PegInsertion, PegInsertionConfig, PegInsertionExpert

__all__ = ["POSTURE", "PegInsertionArm", "PegInsertionArmConfig", "PegInsertionArmExpert", "default_config"]


@dataclasses.dataclass(frozen=True)
class PegInsertionArmConfig(ArmConfig, PegInsertionConfig):
    """peg_insertion's config with the arm's fields (envs/insertion_arm.ArmConfig)."""


def default_config() -> PegInsertionArmConfig:
    return PegInsertionArmConfig()


class PegInsertionArm(ArmInsertion, PegInsertion):
    """MJX peg insertion on the arm. `step` takes an absolute target pose for the peg's frame."""

    held_geom = "peg"  # the peg's 0.1 kg

    def __init__(self, config: PegInsertionArmConfig | None = None):
        super().__init__(config or default_config())


@dataclasses.dataclass(frozen=True)
class PegInsertionArmExpert(PegInsertionExpert):
    """peg_insertion's expert: the same target poses, the arm's controller follows them."""
