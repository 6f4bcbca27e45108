"""What every MJX task shares: the State pytree, the env interface, substeps and the fault guard."""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import io
import pathlib
from typing import Any, ClassVar

import flax.struct
import jax
import jax.numpy as jnp
import jaxlie
import mujoco

# mujoco.mjx prints a line when the optional Warp backend is absent (always, on CPU): keep it quiet.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

ASSETS = pathlib.Path(__file__).parent / "assets"
GRAVITY = 9.81  # m/s^2, what the controllers compensate


def min_jerk(u: jax.Array) -> jax.Array:
    """The minimum-jerk profile 10u^3 - 15u^4 + 6u^5 on u clipped to [0, 1]: the experts' segments."""
    u = jnp.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


def rotation_log(goal: jax.Array, current: jax.Array) -> jax.Array:
    """omega_err = Log(R_goal R_cur^-1) of two rotation matrices (jaxlie SO3.log)."""
    return jaxlie.SO3.from_matrix(goal @ current.T).log()


@flax.struct.dataclass
class State:
    """One env's state, the Brax/Playground protocol (`data` is Brax's `pipeline_state`)."""

    data: mjx.Data
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, Any]


class AssetError(ValueError):
    """A task's XML asset is missing or malformed."""


def load_model(path: pathlib.Path) -> mujoco.MjModel:
    """Loads an MJCF file, naming the file in any error."""
    if not path.exists():
        raise AssetError(f"XML asset not found: {path}")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:  # mujoco raises ValueError with the parser's message
        raise AssetError(f"malformed XML asset {path}: {e}") from None


class MjxEnv(abc.ABC):
    """Base class: a task owns an MjModel, its MJX copy and a control period of `n_substeps` physics steps."""

    # What `step` takes: "target_pose" ([pos, quat wxyz] for an impedance controller: DMP priors and
    # pose residuals compose onto it) or "cartesian_velocity" ([v, w]: linear / MSVF base policies).
    action_kind: str = "target_pose"
    # The task's training presets: the TrainConfig fields rlfd.config.resolve fills in where the user gave
    # none (base, episode_length, reward_scaling, entropy_cost, num_demos). A task states its own tuning.
    train_defaults: ClassVar[dict[str, Any]] = {}

    def __init__(self, mj_model: mujoco.MjModel, n_substeps: int):
        self.mj_model = mj_model
        # On a device of this process: MJX's default, jax.devices()[0], is process 0's in a multi-process run.
        # One process keeps MJX's default (uncommitted) placement, which pmap-based code (Brax's driver) needs.
        device = jax.local_devices()[0] if jax.process_count() > 1 else None
        self.mjx_model = mjx.put_model(mj_model, device=device)
        self.n_substeps = int(n_substeps)
        self._data0 = mjx.make_data(self.mjx_model, device=device)

    @property
    def unwrapped(self) -> MjxEnv:
        """The task itself (wrappers and residual envs return the task they wrap)."""
        return self

    @property
    def dt(self) -> float:
        """Control period in seconds."""
        return float(self.mj_model.opt.timestep) * self.n_substeps

    @property
    def observation_size(self) -> int:
        state = jax.eval_shape(self.reset, jax.random.PRNGKey(0))
        return int(state.obs.shape[-1])

    @property
    @abc.abstractmethod
    def action_size(self) -> int:
        """Size of the action vector that `step` takes."""

    @abc.abstractmethod
    def reset(self, rng: jax.Array) -> State:
        """A fresh, randomised episode."""

    @abc.abstractmethod
    def step(self, state: State, action: jax.Array) -> State:
        """One control period: `n_substeps` physics steps."""


def physics_fault(data: mjx.Data, max_speed: float = 1e3) -> jax.Array:
    """True where the state holds NaN/Inf or has exploded: such an env is reset, not trusted."""
    finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
    return ~finite | (jnp.max(jnp.abs(data.qvel)) > max_speed)


def replace_config(config: Any, overrides: dict[str, Any]) -> Any:
    """dataclasses.replace that names an unknown field and lists the valid ones."""
    valid = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise ValueError(f"unknown config field(s) {unknown} for {type(config).__name__}; valid: {sorted(valid)}")
    return dataclasses.replace(config, **overrides)
