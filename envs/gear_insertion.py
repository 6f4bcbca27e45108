"""Gear onto a keyed (double-flat) shaft, pressed home, under task-space impedance control.

The gear's blind 16.6 x 8.6 mm bore takes the 16 x 8 mm shaft with 0.3 mm clearance per side and about
2.1 degrees of yaw play, every 180 degrees only, so the goal yaw is the admissible one nearest the start.
The compliant wrist turns a gear that lands a few degrees off into place (4 degrees: yes, 6: no; the
estimate is off by up to 3), and the shaft's end has sharp edges, so the gear only goes on from within a
few tenths of a millimetre of the axis: the camera-like estimate is off by up to 0.9 mm here (2.5 mm for
the peg, whose 0.5 mm clearance and solid body let it tilt into the hole from further off).

Four soft bumps on the shaft's flats make the last 3.5 mm a press fit: the gear only passes them when
pushed with about 4 N, so a target at the seated pose leaves it on the bumps, 4.3 mm short of the seat
(success needs 2 mm). The goal a prior is given therefore lies `press_depth` = 12 mm below the estimated
seat (a 400 N/m spring pushes about 6.5 N at the bumps). See envs/assets/gear_insertion.xml for the
geometry and contact parameters.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

from envs.insertion import InsertionConfig, InsertionEnv, WaypointExpert

# Gear origin (the ring's centre) above the shaft's end face when seated: the hub cap's underside is
# 5 mm above the origin and rests on the shaft's end.
GOAL_HEIGHT = -0.005
# Where the gear stops when it is not pushed hard enough: on the press-fit bumps, this far above the seat.
STALL_HEIGHT = 0.0043


@dataclasses.dataclass(frozen=True)
class GearInsertionConfig(InsertionConfig):
    """Everything a run may change about the task; defaults differ from the peg's where listed."""

    part_depth: ClassVar[float] = 0.008  # the bore's walls, below the ring's centre

    hole_yaw_range: float = math.pi / 2  # +- rad: the shaft looks the same every 180 degrees
    estimate_xy_error: float = 0.0009  # m, radius: the prior alone seats the gear in about half the episodes
    press_depth: float = 0.012  # m: the prior's goal below the estimated seat (~6.5 N at the bumps)
    success_tolerance: float = 0.002  # kappa, m: below the 4.3 mm where an unpushed gear stops


def default_config() -> GearInsertionConfig:
    return GearInsertionConfig()


class GearInsertion(InsertionEnv):
    """MJX gear insertion. `step` takes an absolute target pose for the impedance controller."""

    xml = "gear_insertion.xml"
    part = "gear"
    goal_height = GOAL_HEIGHT
    yaw_symmetry = 2  # a double-flat shaft: every 180 degrees
    clearance_geom = "shaft"  # the 16 x 8 mm shaft in the 16.6 x 8.6 mm bore
    clearance = 0.0003  # m per side

    def __init__(self, config: GearInsertionConfig | None = None):
        super().__init__(config or default_config())


@dataclasses.dataclass(frozen=True)
class GearInsertionExpert(WaypointExpert):
    """Above the shaft (gear's lower face 22 mm over the shaft's end), then down and pressed 12 mm
    below the seat, the same push the prior is given; the descent leaves time to pass the bumps."""

    lift_height: float = 0.035  # m above the seated pose
    approach_time: tuple[float, float] = (0.8, 1.0)  # s
    descent_time: tuple[float, float] = (0.6, 0.8)  # s
    wobble: float = 0.004  # m, peak lateral deviation on the approach
    press_depth: float = 0.012  # m below the seated pose: the press
