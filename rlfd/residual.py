"""The residual env: a task whose action is a learnt correction on a frozen base policy.

`ResidualEnv(task, base, composer)` is one env for every task that has a base. The base
(rlfd.priors.bases.BasePolicy) acts on each observed state; the composer says how the policy's action
in [-1, 1]^k meets the base's action and what the policy observes besides the task's observation
(docs/methods.md §2, §3):

- `PoseComposer` (target-pose tasks): `p_f = p_b + Δp`, `Q_f = Q_Δ ∘ Q_b`, `Q_Δ = SO3.exp(ρ)`, with Δp and
  ρ scaled by the bounds and expressed in the estimated hole frame; `corrections="translation"` drops ρ.
  The policy sees the base's last target in that frame and the base's phase.
- `VelocityComposer` (velocity tasks), a strategy of seed 002: additive `a = a_b(s) + π(s)`; combined
  `a = a_b(s) + π([s, a_b(s)])` (the policy also sees the base's next action); refined `a = π(s)` (the
  policy starts as the behaviour-cloned MLP). The residual is scaled by `residual_scale` times the task's
  action limits; the task clips the sum. The policy sees a clock (the base's phase, or the episode's time
  left).

With the residual's mean initialised to zero, every stack but refined starts as the base itself.

A step has two phases (envs.wrappers.TwoPhaseEnv): `step_unobserved` applies the base's pending action
plus the residual, `observe` lets the base act on the state that is kept. Under an auto-reset the
base then acts once per step, on the next episode's start or the continuing state, never on both.
`info` carries `base` (the base's state at the observed step), `base_next` and `base_action` (its state
and action after acting on it), `applied_base_action` (the base's part of the last action taken) and
`base_steps`.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
from typing import Any, Literal, Protocol, get_args

import jax
import jax.numpy as jnp
import jaxlie

from envs.base import State

Corrections = Literal["translation", "full_pose"]
Corrections = Literal["translation", "full_pose"]
CORRECTIONS: tuple[str, ...] = get_args(Corrections)
Strategy = Literal["additive", "combined", "refined"]
Strategy = Literal["additive", "combined", "refined"]
STRATEGIES: tuple[str, ...] = get_args(Strategy)


class Composer(Protocol):
    action_size: int

    def initial_base_action(self, info: dict) -> jax.Array: ...

    def compose(self, base_action: jax.Array, action: jax.Array, info: dict) -> jax.Array: ...

    def features(self, info: dict, clock: jax.Array) -> list[jax.Array]: ...


def compose_pose(
    base_pos: jax.Array,
    base_quat: jax.Array,
    action: jax.Array,
    corrections: Corrections,
    max_translation: float,
    max_rotation: float,
    frame_quat: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """The final target pose from the base pose and a residual action in [-1, 1]^k (clipped)."""
    frame = jaxlie.SO3(frame_quat)
    a = jnp.clip(action, -1.0, 1.0)
    pos = base_pos + frame.apply(max_translation * a[:3])
    if corrections == "translation":
        return pos, base_quat
    rho = frame.apply(max_rotation * a[3:6])
    return pos, (jaxlie.SO3.exp(rho) @ jaxlie.SO3(base_quat)).wxyz


@dataclasses.dataclass(frozen=True)
class PoseComposer:
    """Pose corrections on a target-pose base (rLfD)."""

    corrections: Corrections = "full_pose"
    max_translation: float = 0.006  # m
    max_rotation: float = 0.1  # rad

    def __post_init__(self):
        if self.corrections not in CORRECTIONS:
            raise ValueError(f"corrections {self.corrections!r}; valid: {', '.join(CORRECTIONS)}")

    @property
    def action_size(self) -> int:
        return 3 if self.corrections == "translation" else 6

    def initial_base_action(self, info: dict) -> jax.Array:
        return jnp.concatenate([info["start_pos"], info["start_quat"]])

    def compose(self, base_action: jax.Array, action: jax.Array, info: dict) -> jax.Array:
        pos, quat = compose_pose(
            base_action[:3],
            base_action[3:7],
            action,
            self.corrections,
            self.max_translation,
            self.max_rotation,
            info["frame_quat"],
        )
        return jnp.concatenate([pos, quat])

    def features(self, info: dict, clock: jax.Array) -> list[jax.Array]:
        frame = jaxlie.SO3(info["frame_quat"]).inverse()
        return [frame.apply(info["applied_base_action"][:3] - info["goal_estimate_pos"]), clock[None]]


@dataclasses.dataclass(frozen=True)
class VelocityComposer:
    """A velocity strategy on a velocity base (seed 002)."""

    limit: jax.Array  # (6,) the task's per-axis action limits
    strategy: Strategy = "additive"
    residual_scale: float = 1.0

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy {self.strategy!r}; valid: {', '.join(STRATEGIES)}")

    @property
    def action_size(self) -> int:
        return 6

    def initial_base_action(self, info: dict) -> jax.Array:
        return jnp.zeros(6)

    def compose(self, base_action: jax.Array, action: jax.Array, info: dict) -> jax.Array:
        a = jnp.clip(action, -1.0, 1.0) * self.limit
        if self.strategy == "refined":
            return a
        return base_action + self.residual_scale * a

    def features(self, info: dict, clock: jax.Array) -> list[jax.Array]:
        if self.strategy == "combined":
            return [clock[None], info["base_action"] / self.limit]
        return [clock[None]]


_TRACING_ONCE = contextvars.ContextVar("tracing_once", default=False)


@contextlib.contextmanager
def tracing_once():
    """Within it, `traced_once` calls go through one jit per task object (rlfd.training.compile_programs
    lowers a run's programs in it). Outside it they are the plain methods, so eager and vmapped calls run
    as they always did."""
    token = _TRACING_ONCE.set(True)
    try:
        yield
    finally:
        _TRACING_ONCE.reset(token)


def traced_once(env: Any, name: str, *args: Any) -> Any:
    """`env.<name>(*args)` (the task's reset or step). Inside `tracing_once` it goes through a jit made
    once per env object, whose tracing cache holds the task's jaxpr: a run's three programs and the
    auto-reset inside them trace the task's physics once per input shape instead of at every call."""
    if not _TRACING_ONCE.get() or not hasattr(env, "__dict__"):
        return getattr(env, name)(*args)
    owner, cache = env.__dict__.get("_traced_once", (None, None))
    if owner is not env:  # absent, or copied along with the __dict__ of another env
        cache = {}
        env.__dict__["_traced_once"] = (env, cache)
    if name not in cache:
        cache[name] = jax.jit(getattr(env, name))
    return cache[name](*args)


@dataclasses.dataclass(frozen=True)
class ResidualEnv:
    """`env` acted on by `base` + the policy's residual, composed by `composer`. `horizon` (control steps)
    scales the clock of a base without a phase."""

    env: Any
    base: Any  # rlfd.priors.bases.BasePolicy
    composer: Any  # PoseComposer or VelocityComposer
    horizon: int = 200

    @property
    def unwrapped(self) -> Any:
        return self.env.unwrapped

    @property
    def dt(self) -> float:
        return self.env.dt

    @property
    def action_size(self) -> int:
        return self.composer.action_size

    @property
    def observation_size(self) -> int:
        return int(jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs.shape[-1])

    def reset(self, rng: jax.Array) -> State:
        return self.observe(self.reset_unobserved(rng))

    def step(self, state: State, action: jax.Array) -> State:
        return self.observe(self.step_unobserved(state, action))

    def reset_unobserved(self, rng: jax.Array) -> State:
        """The task's fresh state with the base's initial state; `observe` makes it the policy's."""
        state = traced_once(self.env, "reset", rng)
        base_state = self.base.init(state.obs, state.info)
        info = {
            **state.info,
            "base": base_state,
            "base_next": base_state,
            "base_action": jnp.zeros(self.env.action_size),
            "applied_base_action": self.composer.initial_base_action(state.info),
            "base_steps": jnp.zeros(()),
        }
        return state.replace(info=info)

    def step_unobserved(self, state: State, action: jax.Array) -> State:
        """The task's next state under the base's pending action and the residual (its own observation)."""
        info = state.info
        nstate = traced_once(self.env, "step", state, self.composer.compose(info["base_action"], action, info))
        info = {
            **nstate.info,
            "base": info["base_next"],
            "base_next": info["base_next"],
            "base_action": info["base_action"],
            "applied_base_action": info["base_action"],
            "base_steps": info["base_steps"] + 1,
        }
        return nstate.replace(info=info)

    def observe(self, state: State) -> State:
        """The base acts on the task's observation; the policy's observation gains the composer's features."""
        info = state.info
        base_next, base_action = self.base.act(info["base"], state.obs, info)
        info = {**info, "base_next": base_next, "base_action": base_action}
        phase = self.base.phase(info["base"])
        if phase is None:
            phase = 1.0 - jnp.clip(info["base_steps"] / self.horizon, 0.0, 1.0)
        clock = jnp.asarray(phase, jnp.float32)
        return state.replace(obs=jnp.concatenate([state.obs, *self.composer.features(info, clock)]), info=info)
