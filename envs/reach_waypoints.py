"""Parameterised reach through two waypoints (seed 000, HinDRL's first task), goal-conditioned.

A 0.5 kg end effector in free space (three slide joints, envs/assets/reach_waypoints.xml) under a
Cartesian velocity controller must pass through waypoint 1, then reach waypoint 2; both are drawn anew
every episode and observed (the task's parameters). The goal is encoded with its progress, ψ(s) =
[position, progress_scale · visited] (visited: waypoint 1 passed within `waypoint_radius`), so being at
waypoint 2 without having passed waypoint 1 is `progress_scale` away from the goal ψ(g) = [w2,
progress_scale] in goal space. The reward is 1[‖ψ(s') − ψ(g)‖ < goal_epsilon] (envs.goal_task); episodes
end only at the horizon (or on a physics fault), so relabelled transitions keep their discount.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from envs.base import (
    ASSETS,
    MjxEnv,
    State,
    TaskConfig,
    finished_state,
    load_model,
    mjx,
    ordered,
    physics_fault,
    positive,
    require,
    validate_config,
)
from envs.goal_task import GoalTask


@dataclasses.dataclass(frozen=True)
class ReachWaypointsConfig(TaskConfig):
    horizon: int = 80  # control steps per episode (1.6 s at 50 Hz)
    n_substeps: int = 10  # 10 x 2 ms physics = 50 Hz control
    max_speed: float = 0.6  # m/s per axis at an action of +-1
    kv: float = 40.0  # 1/s: force = mass kv (v_command - v), a velocity time constant of 25 ms
    workspace: tuple[float, float] = (-0.2, 0.2)  # m per axis: where the start and both waypoints are drawn
    min_separation: float = 0.12  # m between the start and waypoint 1, and between the two waypoints
    waypoint_radius: float = 0.03  # m: passing this close to waypoint 1 visits it
    goal_epsilon: float = 0.02  # m in goal space: the reward's threshold
    progress_scale: float = 0.1  # m: how far "waypoint 1 not yet visited" lies from the goal in goal space

    def validate(self) -> None:
        super().validate()
        positive(self, "horizon", "n_substeps", "max_speed", "kv", "waypoint_radius", "goal_epsilon")
        ordered(self, "workspace", -0.35, 0.35, "inside the joints' +-0.4 m")
        require(
            self,
            "progress_scale",
            self.progress_scale > self.goal_epsilon,
            f"must be above goal_epsilon ({self.goal_epsilon}), or the goal would not need waypoint 1",
        )
        span = self.workspace[1] - self.workspace[0]
        require(self, "min_separation", 0 <= self.min_separation < span, f"must be in [0, {span}) (the workspace)")


def default_config() -> ReachWaypointsConfig:
    return ReachWaypointsConfig()


class ReachWaypoints(GoalTask, MjxEnv):
    """`step` takes a velocity command in [-1, 1]^3 (x max_speed). Observation: position, velocity,
    waypoint 1 and the offset to it, visited, then the goal ψ(g) (4: waypoint 2 and the visited flag)."""

    action_kind = "cartesian_translation"
    train_defaults: ClassVar[dict] = {"base": "none", "episode_length": 80}
    goal_size = 4

    def __init__(self, config: ReachWaypointsConfig | None = None):
        self.config = c = config or default_config()
        validate_config(c)
        super().__init__(load_model(ASSETS / "reach_waypoints.xml"), c.n_substeps)
        self._mass = float(self.mj_model.body("hand").mass[0])

    @property
    def action_size(self) -> int:
        return 3

    @property
    def horizon(self) -> int:
        return int(self.config.horizon)

    @property
    def goal_epsilon(self) -> float:
        return float(self.config.goal_epsilon)

    # ---------------------------------------------------------------- goals
    def encode(self, position: jax.Array, visited: jax.Array) -> jax.Array:
        """ψ: a position and the visited flag in goal space, [4]."""
        return jnp.concatenate([position, (self.config.progress_scale * visited)[None]])

    def achieved_goal(self, state: State) -> jax.Array:
        return self.encode(state.data.qpos, state.info["visited"])

    def goal(self, info: dict) -> jax.Array:
        """ψ(g): at waypoint 2, waypoint 1 visited."""
        return self.encode(info["waypoints"][1], jnp.ones(()))

    def demonstrator(self) -> ReachWaypointsExpert:
        return ReachWaypointsExpert(control_dt=self.dt, max_speed=self.config.max_speed)

    # ---------------------------------------------------------------- episodes
    def _sample_point(self, key: jax.Array, away_from: jax.Array) -> jax.Array:
        """A point of the workspace at least min_separation from `away_from` (of 16 candidates, the first)."""
        c = self.config
        points = jax.random.uniform(key, (16, 3), minval=c.workspace[0], maxval=c.workspace[1])
        far = jnp.linalg.norm(points - away_from, axis=-1) >= c.min_separation
        return points[jnp.argmax(far)]

    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, k_start, k_w1, k_w2 = jax.random.split(rng, 4)
        start = jax.random.uniform(k_start, (3,), minval=c.workspace[0], maxval=c.workspace[1])
        w1 = self._sample_point(k_w1, start)
        w2 = self._sample_point(k_w2, w1)
        data = self._data0.replace(qpos=start, mocap_pos=jnp.stack([w1, w2]))
        data = mjx.forward(self.mjx_model, data)
        info = {"rng": rng, "waypoints": jnp.stack([w1, w2]), "visited": jnp.zeros(())}
        return self._evaluate(data, info, jnp.zeros((), bool), jnp.zeros(()))

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        command = c.max_speed * jnp.clip(action, -1.0, 1.0)

        def substep(_, d):
            return mjx.step(self.mjx_model, d.replace(ctrl=self._mass * c.kv * (command - d.qvel)))

        data = jax.lax.fori_loop(0, c.n_substeps, substep, state.data)
        fault = physics_fault(data)
        data = jax.tree.map(lambda old, new: jnp.where(fault, old, new), state.data, data)
        near = jnp.linalg.norm(data.qpos - state.info["waypoints"][0]) < c.waypoint_radius
        info = {**state.info, "visited": jnp.maximum(state.info["visited"], near.astype(jnp.float32))}
        return self._evaluate(data, info, fault, None)

    def reward_terms(self, achieved: jax.Array, goal: jax.Array) -> dict[str, jax.Array]:
        """Named reward terms; the reward is their sum: the goal indicator alone (a sparse reward)."""
        return {"at_goal": self.goal_reward(achieved, goal)}

    def _evaluate(self, data, info: dict, fault: jax.Array, reward: jax.Array | None) -> State:
        position = data.qpos
        achieved, goal = self.encode(position, info["visited"]), self.goal(info)
        terms = self.reward_terms(achieved, goal)
        w1 = info["waypoints"][0]
        # Waypoint 2 enters only through ψ(g): everything else is the state's, so a relabelled goal leaves
        # nothing in the observation that still points at the old one.
        obs = jnp.concatenate([position, data.qvel, w1, w1 - position, info["visited"][None], goal])
        obs = jnp.nan_to_num(obs)  # a faulty state (kept, ended) must not poison a batch
        metrics = {
            "success": terms["at_goal"],
            "goal_distance": jnp.linalg.norm(achieved - goal),
            "visited": info["visited"],
            "nan_resets": fault.astype(jnp.float32),
        }
        return finished_state(data, obs, terms, fault, metrics, info, reward)


@dataclasses.dataclass(frozen=True)
class ReachWaypointsExpert:
    """Knows both waypoints: heads for waypoint 1 until it is visited, then for waypoint 2, at a speed
    proportional to the remaining distance (`gain`), saturated at the task's max_speed."""

    control_dt: float
    gain: float = 12.0  # 1/s
    max_speed: float = 0.6  # m/s: the task's action scale

    def init(self, rng: jax.Array) -> dict:
        return {}

    def act(self, expert_state: dict, state: State) -> tuple[dict, jax.Array]:
        w1, w2 = state.info["waypoints"]
        target = jnp.where(state.info["visited"] > 0, w2, w1)
        velocity = self.gain * (target - state.data.qpos)
        return expert_state, jnp.clip(velocity / self.max_speed, -1.0, 1.0)
