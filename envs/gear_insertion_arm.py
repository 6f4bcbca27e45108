"""Gear onto its keyed shaft with the gear held by a 7-DoF arm (a Franka Emika Panda model) under
operational-space impedance control through its joint torques (envs/insertion_arm.py).

gear_insertion in every way a policy sees; the gear is geoms of the arm's hand
(envs/assets/panda_arm.xml), its frame the site "gear".
"""

from __future__ import annotations

import dataclasses

from envs.gear_insertion import GearInsertion, GearInsertionConfig, GearInsertionExpert
from envs.insertion_arm import ArmConfig, ArmInsertion

__all__ = ["GearInsertionArm", "GearInsertionArmConfig", "GearInsertionArmExpert", "default_config"]


@dataclasses.dataclass(frozen=True)
class GearInsertionArmConfig(ArmConfig, GearInsertionConfig):
    """gear_insertion's config with the arm's fields (envs/insertion_arm.ArmConfig)."""


def default_config() -> GearInsertionArmConfig:
    return GearInsertionArmConfig()


class GearInsertionArm(ArmInsertion, GearInsertion):
    """MJX gear insertion on the arm. `step` takes an absolute target pose for the gear's frame."""

    held_geom = "web"  # the gear's 0.1 kg on its web (the visual cylinder)
    # At gear_insertion.xml's 4, a gear jammed askew under PPO's initial exploration noise (std 0.5) flung
    # the arm in 7 of 256 episodes (the gear at up to 30 m/s, no NaN to catch); at 8 in none (16: the same).
    solver_iterations = 8

    def __init__(self, config: GearInsertionArmConfig | None = None):
        super().__init__(config or default_config())


@dataclasses.dataclass(frozen=True)
class GearInsertionArmExpert(GearInsertionExpert):
    """gear_insertion's expert: the same target poses, the arm's controller follows them."""
