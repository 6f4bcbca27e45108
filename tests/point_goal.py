"""PointGoal: a goal-conditioned task with real dynamics and nothing to simulate, for the relabelling tests:
steer a 2-D point to a goal it observes, rewarded only within 0.1 of it (a sparse reward)."""

import dataclasses

import jax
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


MOVES = jnp.array([[0.0, 0.0], [0.1, 0.0], [-0.1, 0.0], [0.0, 0.1], [0.0, -0.1]])


@dataclasses.dataclass(frozen=True)
class PointGoalDiscrete(PointGoal):
    """PointGoal with friction_finger's kind of actions and reward: one of 5 one-hot moves (stay, ±0.1 along
    x or y), 0 within 0.1 of the goal and −1 elsewhere, and leaving the box |x|, |y| <= `bound` ends the
    episode with `failure_reward`, a reward that does not depend on the goal (its goal weight is 0)."""

    action_size: int = 5
    discrete: bool = True  # what DQN checks (a task's config field elsewhere)
    bound: float = 0.8
    failure_reward: float = -5.0

    def step(self, state, action):
        pos = state.data["pos"] + MOVES[jnp.argmax(action)]
        failed = jnp.any(jnp.abs(pos) > self.bound)
        reward = jnp.where(failed, self.failure_reward, self.goal_reward(pos, state.data["goal"]))
        new = self._state(pos, state.data["goal"], state.info["rng"], reward)
        return new.replace(done=failed.astype(jnp.float32), info=state.info)

    def goal_reward(self, achieved, goal):
        return jnp.where(jnp.linalg.norm(achieved - goal, axis=-1) < self.goal_epsilon, 0.0, -1.0)

    def goal_reward_weight(self, state):
        return 1.0 - state.done

    def _state(self, pos, goal, rng, reward):
        s = super()._state(pos, goal, rng, reward)
        success = (jnp.linalg.norm(pos - goal) < self.goal_epsilon).astype(jnp.float32)
        return s.replace(metrics={**s.metrics, "success": success})

    def demonstrator(self):
        return GreedyMoves()


class GreedyMoves:
    """PointGoalDiscrete's expert: the move along the larger error, staying once within half a step."""

    def init(self, rng):
        return {}

    def act(self, expert_state, state):
        error = state.data["goal"] - state.data["pos"]
        axis = jnp.argmax(jnp.abs(error))
        move = 1 + 2 * axis + (error[axis] < 0)
        move = jnp.where(jnp.max(jnp.abs(error)) < 0.05, 0, move)
        return expert_state, jax.nn.one_hot(move, 5)


def dqn_config(updates: int = 20, **overrides):
    """A resolved DQN config for PointGoalDiscrete: 64 envs, `updates` updates of one 20-step episode each
    (a ring that keeps them all), HER's future goals, small networks, ε from 1 to 0.1 over half the run."""
    from rlfd.config import TrainConfig, resolve

    fields = dict(
        algo="dqn",
        num_envs=64,
        unroll_length=20,
        num_timesteps=64 * 20 * updates,
        num_evals=1,
        episode_length=20,
        eval_episodes=64,
        learning_rate=1e-3,
        policy_hidden=(64, 64),
        discounting=0.9,
        batch_size=256,
        grad_updates_per_step=2,
        replay_size=64 * 20 * updates,
        relabel="future",
        tau=0.05,
        epsilon_decay_steps=64 * 20 * updates // 2,
    )
    return resolve(TrainConfig(**{**fields, **overrides}))
