"""Registers tests/point_reach.py's PointReach as the task "point_reach", for train.py runs that check the
training loop's plumbing (processes, sharding, checkpoints) without compiling physics: `train.py --import
point_reach_task --env point_reach` with tests/ on the path."""

import dataclasses

from point_reach import PointReach

import envs


@dataclasses.dataclass(frozen=True)
class PointReachConfig:
    pass


class PointReachTask(PointReach):
    action_kind = "point_velocity"  # no base policy: the policy acts alone
    train_defaults = {}
    n_substeps = 1  # one update of the point per step

    def __init__(self, config: PointReachConfig | None = None):
        super().__init__()

    @property
    def unwrapped(self):
        return self


envs.register("point_reach", PointReachTask, PointReachConfig, None)
