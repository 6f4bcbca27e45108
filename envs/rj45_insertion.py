"""RJ-45-like connector into its socket, latched home, under task-space impedance control.

A 12 x 8 mm plug body into a 12.6 x 8.6 mm opening (0.3 mm clearance per side), with a latch tab on one
face that runs in a slot 0.2 mm wider than it per side: the plug fits one way round only (no yaw
symmetry), with about 1.8 degrees of yaw play (the compliant wrist turns a plug that lands up to about
4 degrees off into place, not 6). The camera-like estimate is off by up to 1.5 mm.

Two soft bumps in the slot make a latch near the bottom: the tab passes them only when pushed with about
4.5 N, so a target at the seated pose leaves the plug on the latch, about 6 mm short of the floor
(success needs 2 mm); once past, the bumps snap over the tab and hold the plug down. The goal a prior is
given therefore lies `press_depth` = 10 mm below the estimated seat (a 400 N/m spring pushes about 6.4 N
at the latch). See envs/assets/rj45_insertion.xml for the geometry and contact parameters.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from envs.insertion import InsertionConfig, InsertionEnv, WaypointExpert

# Plug origin (its body's centre) above the socket's face when seated: the 20 mm body's tip rests on
# the floor 14 mm down.
GOAL_HEIGHT = -0.004
# Where the plug stops when it is not pushed hard enough: its tab on the latch, this far above the seat.
STALL_HEIGHT = 0.006


@dataclasses.dataclass(frozen=True)
class RJ45InsertionConfig(InsertionConfig):
    """Everything a run may change about the task; defaults differ from the peg's where listed."""

    part_depth: ClassVar[float] = 0.01  # the plug body's half-length (the tab ends above its tip)

    estimate_xy_error: float = 0.0015  # m, radius: the prior alone latches the plug in about 30% of episodes
    press_depth: float = 0.010  # m: the prior's goal below the estimated seat (~6.4 N at the latch)
    success_tolerance: float = 0.002  # kappa, m: only a latched plug is this close


def default_config() -> RJ45InsertionConfig:
    return RJ45InsertionConfig()


class RJ45Insertion(InsertionEnv):
    """MJX RJ-45 insertion. `step` takes an absolute target pose for the impedance controller."""

    xml = "rj45_insertion.xml"
    part = "plug"
    goal_height = GOAL_HEIGHT
    yaw_symmetry = 1  # the latch tab fits its slot one way round only
    clearance_geom = "plug"  # the 12 x 8 mm body in the 12.6 x 8.6 mm opening (the tab's slot keeps its fit)
    clearance = 0.0003  # m per side

    def __init__(self, config: RJ45InsertionConfig | None = None):
        super().__init__(config or default_config())


@dataclasses.dataclass(frozen=True)
class RJ45InsertionExpert(WaypointExpert):
    """Above the socket (plug tip 20 mm over the face), then down and pushed 10 mm below the seat,
    the same push the prior is given; the descent leaves time to pass the latch."""

    lift_height: float = 0.034  # m above the seated pose
    approach_time: tuple[float, float] = (0.8, 1.0)  # s
    descent_time: tuple[float, float] = (0.6, 0.8)  # s
    wobble: float = 0.004  # m, peak lateral deviation on the approach
    press_depth: float = 0.010  # m below the seated pose: the push past the latch
