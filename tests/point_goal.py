"""PointGoal: a goal-conditioned task with real dynamics and nothing to simulate, for the relabelling tests:
steer a 2-D point to a goal it observes, rewarded only within 0.1 of it (a sparse reward)."""

import dataclasses

import jax.numpy as jnp
from point_reach import PointReach

from envs.base import State
from envs.goal_task import GoalTask


@dataclasses.dataclass(frozen=True)
class PointGoal(PointReach, GoalTask):
    """PointReach's episodes (its reset) with a sparse goal reward: ψ(s) is the point's position, the
    observation [position, goal]; episodes never end on the goal (a relabelled transition keeps its
    discount)."""

    observation_size: int = 4
    action_size: int = 2
    goal_size: int = 2
    goal_epsilon: float = 0.1
    horizon: int = 20

    @property
    def unwrapped(self):
        return self

    def step(self, state, action):
        pos = state.data["pos"] + 0.1 * jnp.clip(action, -1, 1)
        reward = self.goal_reward(pos, state.data["goal"])
        return self._state(pos, state.data["goal"], state.info["rng"], reward).replace(info=state.info)

    def achieved_goal(self, state):
        return state.data["pos"]

    def demonstrator(self):
        return StraightToGoal()

    def _state(self, pos, goal, rng, reward):
        success = self.goal_reward(pos, goal)
        return State(
            data={"pos": pos, "goal": goal},
            obs=jnp.concatenate([pos, goal]),
            reward=reward,
            done=jnp.zeros(()),
            metrics={"success": success, "distance": jnp.linalg.norm(pos - goal)},
            info={"rng": rng},
        )


class StraightToGoal:
    """PointGoal's expert: full speed along the straight line to the goal, slowing within a step of it."""

    def init(self, rng):
        return {}

    def act(self, expert_state, state):
        return expert_state, jnp.clip(10 * (state.data["goal"] - state.data["pos"]), -1, 1)
