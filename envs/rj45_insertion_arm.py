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

    # Stiffer again than the peg's 1000 N/m: the arm lags its target sideways on the descent by ~0.75 mm at
    # 1000 N/m, more than the plug's 0.3 mm clearance, and friction holds the plug where it lands, on the
    # socket's face (13.9 to 14.0 mm above the seat) in 64 of 64 expert episodes; at 2000 N/m in
    # 12 of 64; at 3000 N/m 64 of 64 are seated by step 40.
    stiffness_pos: float = 3000.0  # N/m


def default_config() -> RJ45InsertionArmConfig:
    return RJ45InsertionArmConfig()


class RJ45InsertionArm(ArmInsertion, RJ45Insertion):
    """MJX RJ-45 insertion on the arm. `step` takes an absolute target pose for the plug's frame."""

    held_geom = "plug"  # the plug's 0.1 kg on its body

    def __init__(self, config: RJ45InsertionArmConfig | None = None):
        super().__init__(config or default_config())


@dataclasses.dataclass(frozen=True)
class RJ45InsertionArmExpert(RJ45InsertionExpert):
    """rj45_insertion's expert: the same target poses, the arm's controller follows them."""
