"""Square peg-in-hole under task-space impedance control, with a camera-like noisy hole estimate.

A 20 mm square peg into a 21 mm square hole (0.5 mm clearance per side), 25 mm deep; the square looks
the same every 90 degrees. Everything else (controller, randomisation, observation, reward, fault guard,
the waypoint expert) is the shared insertion machinery of envs/insertion.py.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from envs.insertion import GRAVITY, InsertionConfig, InsertionEnv, WaypointExpert

__all__ = ["GOAL_HEIGHT", "GRAVITY", "PegInsertion", "PegInsertionConfig", "PegInsertionExpert", "default_config"]

# Peg centre height above the hole frame when the peg rests on the hole's bottom
# (bottom face at z = -25 mm, peg half-height 30 mm).
GOAL_HEIGHT = 0.005


@dataclasses.dataclass(frozen=True)
class PegInsertionConfig(InsertionConfig):
    """Everything a run may change about the task (the shared insertion defaults)."""

    part_depth: ClassVar[float] = 0.03  # the peg's half-height


def default_config() -> PegInsertionConfig:
    return PegInsertionConfig()


class PegInsertion(InsertionEnv):
    """MJX peg insertion. `step` takes an absolute target pose for the impedance controller."""

    xml = "peg_insertion.xml"
    part = "peg"
    goal_height = GOAL_HEIGHT
    yaw_symmetry = 4  # a square: every 90 degrees
    clearance_geom = "peg"  # the peg's 20 mm square in the 21 mm hole
    clearance = 0.0005  # m per side

    def __init__(self, config: PegInsertionConfig | None = None):
        super().__init__(config or default_config())


@dataclasses.dataclass(frozen=True)
class PegInsertionExpert(WaypointExpert):
    """Above the hole (peg bottom 20 mm over the rim), then down to 2 mm below the seat."""

    lift_height: float = 0.045  # m above the inserted pose: peg bottom 20 mm over the rim
    approach_time: tuple[float, float] = (0.8, 1.1)  # s
    descent_time: tuple[float, float] = (0.6, 0.8)  # s
    wobble: float = 0.004  # m, peak lateral deviation on the approach
    press_depth: float = 0.002  # m, target below the seated pose: a firm seat
