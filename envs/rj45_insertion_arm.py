"""RJ-45-like plug into its socket with the plug held by a 7-DoF arm (a Franka Emika Panda model) under
operational-space impedance control through its joint torques (envs/insertion_arm.py).

rj45_insertion in every way a policy sees; the plug is geoms of the arm's hand
(envs/assets/panda_arm.xml), its frame the site "plug".
"""

from __future__ import annotations

import dataclasses

from envs.insertion_arm import ArmConfig, ArmInsertion
from envs.rj45_insertion import RJ45Insertion, RJ45InsertionConfig, RJ45InsertionExpert

__all__ = ["RJ45InsertionArm", "RJ45InsertionArmConfig", "RJ45InsertionArmExpert", "default_config"]


@dataclasses.dataclass(frozen=True)
class RJ45InsertionArmConfig(ArmConfig, RJ45InsertionConfig):
    """rj45_insertion's config with the arm's fields (envs/insertion_arm.ArmConfig)."""


def default_config() -> RJ45InsertionArmConfig:
    return RJ45InsertionArmConfig()


class RJ45InsertionArm(ArmInsertion, RJ45Insertion):
    """MJX RJ-45 insertion on the arm. `step` takes an absolute target pose for the plug's frame."""

    held_geom = "plug"  # the plug's 0.1 kg on its body
    # At rj45_insertion.xml's 4, a plug jammed askew under PPO's initial exploration noise (std 0.5) flung
    # the arm in 13 of 256 episodes; at 8 in none.
    solver_iterations = 8

    def __init__(self, config: RJ45InsertionArmConfig | None = None):
        super().__init__(config or default_config())


@dataclasses.dataclass(frozen=True)
class RJ45InsertionArmExpert(RJ45InsertionExpert):
    """rj45_insertion's expert: the same target poses, the arm's controller follows them."""
