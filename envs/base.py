"""What every MJX task shares: the State pytree, the env interface, substeps and the fault guard."""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import io
import math
import numbers
import pathlib
from collections.abc import Callable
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


def _free_body_pose(data) -> tuple[jax.Array, jax.Array]:
    return data.qpos[:3], data.qpos[3:7]


def part_pose_of(env) -> Callable:
    """`data -> (position (3,), quaternion wxyz (4,))` of a pose task's part, world frame: the task's own
    `part_pose` where it has one (an arm's held frame, InsertionEnv), else a free body's qpos (a user's
    pose task). `env` may be wrapped."""
    return getattr(getattr(env, "unwrapped", env), "part_pose", _free_body_pose)


def rotation_log(goal: jax.Array, current: jax.Array) -> jax.Array:
    """omega_err = Log(R_goal R_cur^-1) of two rotation matrices (jaxlie SO3.log)."""
    return jaxlie.SO3.from_matrix(goal @ current.T).log()


def scan_rows(body: Callable, carry: Any, xs: Any = None, length: int | None = None) -> tuple[Any, Any]:
    """Each row's `jax.lax.scan(body, carry_row, xs_row, length)`, for a batch of rows (every leaf of `carry`
    and `xs` has a leading row axis), computed as one scan of the vmapped body: (the final carries [rows, ...],
    the per-step outputs [rows, steps, ...]), as `jax.vmap` of each row's scan gives them.

    Why not that vmap: its batching rule re-batches the scan's body (a whole physics step, with the scans
    inside it) until the carry's batching settles, which traces and compiles slower (docs/performance.md
    §3.7). A per-row value the body reads goes in the carry or `xs`: the body sees one row."""
    swap = lambda tree: jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), tree)  # noqa: E731
    final, per_step = jax.lax.scan(jax.vmap(body), carry, None if xs is None else swap(xs), length=length)
    return final, swap(per_step)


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


def load_spec(path: pathlib.Path) -> mujoco.MjSpec:
    """Parses an MJCF file into an MjSpec (to edit before compiling), naming the file in any error."""
    if not path.exists():
        raise AssetError(f"XML asset not found: {path}")
    try:
        return mujoco.MjSpec.from_file(str(path))
    except ValueError as e:
        raise AssetError(f"malformed XML asset {path}: {e}") from None


class MjxEnv(abc.ABC):
    """Base class: a task owns an MjModel, its MJX copy and a control period of `n_substeps` physics steps."""

    # What `step` takes: "target_pose" ([pos, quat wxyz] for an impedance controller: DMP priors and
    # pose residuals compose onto it) or "cartesian_velocity" ([v, w]: linear / MSVF base policies).
    action_kind: str = "target_pose"
    # The task's training presets: the TrainConfig fields rlfd.config.resolve fills in where the user gave
    # none (base, episode_length, reward_scaling, entropy_cost, num_demos). A task states its own tuning.
    train_defaults: ClassVar[dict[str, Any]] = {}
    # The content key of the host engine that `step` calls back into (envs/c_physics.py), or None where it
    # calls no host code: a program with host callbacks is reused within a process only under this key.
    host_callback_key: str | None = None
    # The video's camera (train.py eval --video): its distance (m) and the point it looks at (world frame), or
    # None to follow the hole (the first mocap body), so that the part and its clearance fill the frame.
    render_distance: ClassVar[float] = 0.28
    render_lookat: ClassVar[tuple[float, float, float] | None] = None
    # XLA options for the programs that run this task on a CPU (Lowered.compile's compiler_options; empty:
    # XLA's defaults): a task whose physics one of XLA's CPU code paths handles badly names the other one.
    cpu_compiler_options: ClassVar[dict[str, Any]] = {}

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


def finished_state(data, obs, terms: dict, fault, metrics: dict, info: dict, reward=None) -> State:
    """The State a step (or reset) ends in: the reward is the sum of the named `terms` (0 on a fault) unless
    `reward` is given, the terms are also the metrics `reward_<name>`, and done is the fault."""
    reward = jnp.where(fault, 0.0, sum(terms.values())) if reward is None else reward
    metrics = {**metrics, **{f"reward_{k}": v for k, v in terms.items()}}
    done = fault.astype(jnp.float32)
    return State(data, obs.astype(jnp.float32), jnp.asarray(reward, jnp.float32), done, metrics, info)


def replace_config(config: Any, overrides: dict[str, Any]) -> Any:
    """dataclasses.replace that names an unknown field and lists the valid ones."""
    valid = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise ValueError(f"unknown config field(s) {unknown} for {type(config).__name__}; valid: {sorted(valid)}")
    return dataclasses.replace(config, **overrides)


# -------------------------------------------------------------------- config validation
class TaskConfig:
    """Base of the task configs (frozen dataclasses): `validate` refuses a config the task cannot run."""

    def validate(self) -> None:
        """Raises ValueError naming the first bad field, its value and what is valid; returns None for a
        config the task can run. This base checks every field against its default's type; a family's base
        config adds the rules its tasks share, a task its own, each calling its parent's first."""
        check_types(self)


def validate_config(config: Any) -> None:
    """Raises ValueError for a config its task cannot run: its own `validate` (TaskConfig) where it has
    one, else the type checks alone. Callable on any task's config, overridden or not."""
    if isinstance(config, TaskConfig):
        config.validate()
    else:
        check_types(config)


def _show(value: Any) -> str:
    """A value as a message shows it: floats to 6 significant digits, tuples as (a, b), strings quoted."""
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, tuple):
        return "(" + ", ".join(_show(v) for v in value) + ")"
    return repr(value)


def _default(config: Any, name: str) -> Any:
    field = next(f for f in dataclasses.fields(config) if f.name == name)
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return dataclasses.MISSING


def require(config: Any, name: str, ok: bool, why: str) -> None:
    """Raises ValueError "NAME VALUE: WHY (default D)" unless `ok`: one rule of a config in one line."""
    if not ok:
        default = _default(config, name)
        shown = "" if default is dataclasses.MISSING else f" (default {_show(default)})"
        raise ValueError(f"{name} {_show(getattr(config, name))}: {why}{shown}")


def _numbers(value: Any) -> tuple:
    return value if isinstance(value, tuple) else (value,)


def positive(config: Any, *names: str) -> None:
    """Each named field (a number, or every item of a tuple) is > 0."""
    for name in names:
        require(config, name, all(v > 0 for v in _numbers(getattr(config, name))), "must be > 0")


def non_negative(config: Any, *names: str) -> None:
    """Each named field (a number, or every item of a tuple) is >= 0."""
    for name in names:
        require(config, name, all(v >= 0 for v in _numbers(getattr(config, name))), "must be >= 0")


def within(config: Any, name: str, low: float, high: float, why: str = "") -> None:
    """The named field (a number, or every item of a tuple) lies in [low, high]; `why` says why."""
    ok = all(low <= v <= high for v in _numbers(getattr(config, name)))
    require(config, name, ok, f"must be in [{_show(float(low))}, {_show(float(high))}]" + (f": {why}" if why else ""))


def ordered(config: Any, name: str, low: float = -math.inf, high: float = math.inf, why: str = "") -> None:
    """The named (low, high) range has low <= high, both ends in [low, high]; `why` says why those bounds."""
    a, b = getattr(config, name)
    require(config, name, a <= b, "the low end must not be above the high end")
    if low > -math.inf and high < math.inf:
        bounds, ok = f"both ends must be in [{_show(float(low))}, {_show(float(high))}]", low <= a and b <= high
    elif low > -math.inf:
        bounds, ok = f"the low end must be at least {_show(float(low))}", low <= a
    else:
        bounds, ok = f"the high end must be at most {_show(float(high))}", b <= high
    require(config, name, ok, bounds + (f": {why}" if why else ""))


def choice(config: Any, name: str, choices: tuple[str, ...]) -> None:
    """The named field is one of `choices`."""
    require(config, name, getattr(config, name) in choices, f"must be one of {', '.join(map(repr, choices))}")


def _type_error(value: Any, like: Any) -> str | None:
    """Why `value` cannot stand where the default `like` does (None: it can)."""
    if isinstance(like, bool):
        return None if isinstance(value, bool) else "must be True or False"
    if isinstance(like, int):
        ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        return None if ok else "must be an integer"
    if isinstance(like, float):
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return "must be a number"
        return None if math.isfinite(value) else "must be finite"
    if isinstance(like, str):
        return None if isinstance(value, str) else "must be a string"
    if isinstance(like, tuple):
        kind = "integers" if like and all(isinstance(v, int) for v in like) else "numbers"
        form = f"must be a tuple of {len(like)} {kind}"
        if not isinstance(value, tuple) or len(value) != len(like):
            return form
        why = next((e for v, d in zip(value, like) if (e := _type_error(v, d))), None)
        return None if why is None else f"{form} (each item {why.removeprefix('must be ')})"
    return None  # a field of another kind (None default, nested config): its task checks it


def check_types(config: Any) -> None:
    """Each field of the dataclass `config` has its default's type: bool, int, a finite float (an int
    passes), str, or a tuple of as many items, each of its default's type. Raises ValueError naming it."""
    for field in dataclasses.fields(config):
        like = _default(config, field.name)
        if like is not dataclasses.MISSING:
            why = _type_error(getattr(config, field.name), like)
            require(config, field.name, why is None, why or "")
