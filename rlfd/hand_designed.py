"""Hand-designed pose corrections on a prior: rLfD's Table 4.5 baselines beside the learnt residual.

A `HandDesigned` policy acts as a learnt one does (rlfd.evaluation.ActFn): a function of the residual env's
observation alone, returning the residual action in [-1, 1]^k that the env's PoseComposer scales by its
bounds (δ_t, δ_r) and applies in the estimated hole frame (k = 3 for translation corrections, 6 for full
pose). Each half of the correction is one of three laws (docs/methods.md §15):

- none: no correction;
- linear (force feedback, after Kumar et al. 2016): proportional to the contact wrench the part feels, so
  that it yields to it: `Δp_xy = k_f F_xy` (the lateral force, m per N; the press along z stays the
  prior's) and `ρ = k_τ τ` (rad per N m). A rim or wall the part presses on pushes it toward the opening,
  so yielding moves it there. The wrench is the observation's: its mean over the last control period, in
  the estimated hole frame;
- random (random search, after Pottle 1963): a smooth random wiggle within a fraction of the bounds,
  `Δp_xy = A_t δ_t w_xy(t)`, `ρ = A_r δ_r w_ρ(t)`, each axis of `w` a sum of `WIGGLE_COMPONENTS` sinusoids
  of random frequency in [f/4, f], phase and weight (weights summing to 1, so |w| <= 1), acting only while
  the observed contact force is at least `wiggle_contact` N (0: always). Its draw is keyed by the policy's
  seed and the bits of the episode's hole estimate (constant over an episode, random across episodes): the
  same reset key gives the same wiggle, another key another one, with no state beside the observation. Its
  time is the prior's clock read back in seconds.

A law is off when its gains are zero, so every row of the table is one `HandDesigned` value and a batch of
them (rows x evaluation seeds) runs as one vmapped program (`evaluate`). `DEFAULT_GAINS` holds each task's
gains, chosen by `python benchmarks/rlfd_tables.py --table 4.5 --sweep` (C physics) on 256 training
episodes whose keys the evaluation never uses: per row, the point of its grid (`SWEEP`) of highest success,
ties to the lower mean contact force.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from typing import Any, Literal, get_args

import flax.struct
import jax
import jax.numpy as jnp

from envs.insertion import obs_slice
from rlfd import evaluation
from rlfd.priors import bases
from rlfd.residual import PoseComposer

Law = Literal["none", "linear", "random"]
LAWS: tuple[str, ...] = get_args(Law)
WIGGLE_COMPONENTS = 3  # sinusoids per axis of the random wiggle
LATERAL = (1.0, 1.0, 0.0)  # translation laws move the part in the hole frame's plane only


@flax.struct.dataclass
class HandDesigned:
    """Gains of the hand-designed laws (a pytree: rows and seeds batch as arrays). Zero turns a law off."""

    force_gain: Any = 0.0  # k_f, m per N of lateral contact force (linear translation)
    torque_gain: Any = 0.0  # k_τ, rad per N m of contact torque (linear orientation)
    wiggle_translation: Any = 0.0  # A_t, the lateral wiggle's amplitude, a fraction of δ_t (random translation)
    wiggle_rotation: Any = 0.0  # A_r, the rotation wiggle's amplitude, a fraction of δ_r (random orientation)
    wiggle_frequency: Any = 1.0  # f, Hz: the wiggle's fastest component; the slowest is f / 4
    # The wiggle acts only while the observed contact force exceeds this (N): a search where the part is
    # stuck, not a perturbation of the approach; 0: always.
    wiggle_contact: Any = 0.0
    seed: Any = 0  # keys the wiggle's draw, with the episode's hole estimate


def policy(translation: Law, orientation: Law, gains: HandDesigned, seed: int = 0) -> HandDesigned:
    """The row `translation / orientation`: `gains` with the laws not named switched off.

    Raises:
      ValueError: a law is not one of LAWS, or a named law's gain is not positive.
    """
    for part, law in (("translation", translation), ("orientation", orientation)):
        if law not in LAWS:
            raise ValueError(f"{part} law {law!r}; valid: {', '.join(LAWS)}")
    chosen = {
        "force_gain": translation == "linear",
        "wiggle_translation": translation == "random",
        "torque_gain": orientation == "linear",
        "wiggle_rotation": orientation == "random",
    }
    for name, used in chosen.items():
        if used and not float(getattr(gains, name)) > 0:
            raise ValueError(f"{name} {getattr(gains, name)!r} must be positive for {translation} / {orientation}")
    if any(chosen[n] for n in ("wiggle_translation", "wiggle_rotation")) and not float(gains.wiggle_frequency) > 0:
        raise ValueError(f"wiggle_frequency {gains.wiggle_frequency!r} must be positive (Hz)")
    return gains.replace(**{n: getattr(gains, n) if used else 0.0 for n, used in chosen.items()}, seed=seed)


def stack(policies: list[HandDesigned]) -> HandDesigned:
    """Policies as one batched HandDesigned (leading axis: the list's): float32 gains, int32 seeds, so that
    batches of one size share one compiled program."""
    fields = {f.name: [getattr(p, f.name) for p in policies] for f in dataclasses.fields(HandDesigned)}
    return HandDesigned(**{k: jnp.asarray(v, jnp.int32 if k == "seed" else jnp.float32) for k, v in fields.items()})


def clock_seconds(env: Any) -> Callable[[jax.Array], jax.Array]:
    """The residual env's clock (its observation's last entry, rlfd.residual.ResidualEnv.observe) as seconds
    since the episode started: a DMP's phase z = exp(-α_z t / τ) read back, a linear clock 1 - t / T."""
    base = env.base
    if isinstance(base, bases.DMPPrior):
        tau, alpha_z = base.dmp.tau, base.dmp.alpha_z
        return lambda z: -jnp.log(jnp.maximum(z, 1e-30)) * tau / alpha_z
    if isinstance(base, bases.HoldPrior):
        return lambda z: (1.0 - z) * base.horizon
    return lambda z: (1.0 - z) * env.horizon * env.dt


def make_act(env: Any, hand: HandDesigned) -> Callable[[jax.Array], jax.Array]:
    """The act function of `hand` on residual env `env` (a ResidualEnv of an insertion task under a
    PoseComposer): obs -> residual action, 3 entries for translation corrections, 6 for full pose.

    Raises:
      TypeError: `env` does not compose pose corrections.
    """
    composer = env.composer
    if not isinstance(composer, PoseComposer):
        raise TypeError(f"hand-designed corrections need a PoseComposer; the env has {type(composer).__name__}")
    task = env.unwrapped
    force_scale = task.config.force_scale
    torque_scale = task.config.force_scale * task.torque_lever
    seconds = clock_seconds(env)
    force_at, torque_at, estimate_at = obs_slice("force"), obs_slice("torque"), obs_slice("estimate")
    lateral = jnp.asarray(LATERAL)

    def act(obs: jax.Array) -> jax.Array:
        force = obs[force_at] * force_scale  # N, estimated hole frame
        torque = obs[torque_at] * torque_scale  # N m
        w = wiggle(episode_key(hand.seed, obs[estimate_at]), seconds(obs[-1]), hand.wiggle_frequency)
        w = jnp.where(jnp.linalg.norm(force) >= hand.wiggle_contact, w, 0.0)
        translation = lateral * (hand.force_gain * force / composer.max_translation + hand.wiggle_translation * w[:3])
        rotation = hand.torque_gain * torque / composer.max_rotation + hand.wiggle_rotation * w[3:]
        action = jnp.clip(jnp.concatenate([translation, rotation]), -1.0, 1.0)
        return action[: composer.action_size]

    return act


def episode_key(seed: jax.Array, estimate: jax.Array) -> jax.Array:
    """A PRNG key of the seed and the episode's hole estimate (its float32 bits): one per episode."""
    key = jax.random.PRNGKey(seed)
    for bits in jax.lax.bitcast_convert_type(estimate.astype(jnp.float32), jnp.uint32):
        key = jax.random.fold_in(key, bits)
    return key


def wiggle(key: jax.Array, t: jax.Array, frequency: jax.Array) -> jax.Array:
    """Six smooth random signals in [-1, 1] at time `t` (s): per axis, `WIGGLE_COMPONENTS` sinusoids of
    frequency uniform in [f/4, f] Hz, uniform phase and weights summing to one, all drawn from `key`."""
    k_f, k_p, k_w = jax.random.split(key, 3)
    shape = (6, WIGGLE_COMPONENTS)
    hz = frequency * jax.random.uniform(k_f, shape, minval=0.25, maxval=1.0)
    phase = jax.random.uniform(k_p, shape, maxval=2 * math.pi)
    weight = jax.random.uniform(k_w, shape, minval=0.1, maxval=1.0)
    weight = weight / weight.sum(axis=1, keepdims=True)
    return jnp.sum(weight * jnp.sin(2 * math.pi * hz * t + phase), axis=1)


def evaluate(env: Any, policies: HandDesigned, keys: jax.Array, episode_length: int) -> dict[str, jax.Array]:
    """rlfd.evaluation.evaluate of each policy of a batch ([P] gains) on its own episodes (keys [P, E]):
    per policy, the means over its episodes (success, return, metric means and episode peaks)."""

    def one(hand, keys):
        return evaluation.evaluate(env, make_act(env, hand), keys, episode_length)

    return jax.vmap(one)(policies, keys)


# Each row of the table: (translation law, orientation law), in the table's order.
ROWS: dict[str, tuple[Law, Law]] = {
    "none_none": ("none", "none"),
    "linear_none": ("linear", "none"),
    "linear_random": ("linear", "random"),
    "random_random": ("random", "random"),
    "linear_linear": ("linear", "linear"),
}


@dataclasses.dataclass(frozen=True)
class Grid:
    """A row's sweep: the values tried for each gain (every combination of them)."""

    force_gain: tuple[float, ...] = (0.0,)
    torque_gain: tuple[float, ...] = (0.0,)
    wiggle_translation: tuple[float, ...] = (0.0,)
    wiggle_rotation: tuple[float, ...] = (0.0,)
    wiggle_frequency: tuple[float, ...] = (1.0,)
    wiggle_contact: tuple[float, ...] = (0.0,)

    def points(self) -> list[HandDesigned]:
        names = [f.name for f in dataclasses.fields(self)]
        return [HandDesigned(**dict(zip(names, v))) for v in itertools.product(*(getattr(self, n) for n in names))]


# The sweep of each row, the same on every task. Contact forces seen under the prior alone on peg: lateral
# 0.46 N at the 90th percentile of steps, torques 0.015 N m, so k_f of 2-64 mm/N and k_τ of 2-32 rad/(N m)
# span corrections from a fraction of the bounds (6 mm, 0.1 rad) to all of them at that contact.
SWEEP: dict[str, Grid] = {
    "none_none": Grid(),
    "linear_none": Grid(force_gain=(2e-3, 4e-3, 8e-3, 16e-3, 32e-3, 64e-3)),
    "linear_random": Grid(
        force_gain=(4e-3, 16e-3), wiggle_rotation=(0.5, 1.0), wiggle_frequency=(3.0, 6.0), wiggle_contact=(0.0, 3.0)
    ),
    "random_random": Grid(
        wiggle_translation=(0.5, 1.0),
        wiggle_rotation=(0.5, 1.0),
        wiggle_frequency=(3.0, 6.0),
        wiggle_contact=(0.0, 3.0),
    ),
    "linear_linear": Grid(force_gain=(4e-3, 16e-3, 64e-3), torque_gain=(2.0, 8.0, 32.0)),
}

# Per task and row, the gains the sweep chose (`--table 4.5 --sweep`, C physics, 256 training episodes per
# point; benchmarks/results/cpu/table_4_5/sweep.json holds every point's success, table.md the choices').
# k_f = 64 mm/N and k_τ = 32 rad/(N m) saturate the bounds at 0.09 N and 0.003 N m, A_r = 1 is the bound
# and f = 6 Hz is 3.3 control steps a period: where the choices sit on the grid's edge, the laws end there.
DEFAULT_GAINS: dict[str, dict[str, HandDesigned]] = {
    "peg_insertion": {
        "none_none": HandDesigned(),
        "linear_none": HandDesigned(force_gain=0.016),
        "linear_random": HandDesigned(force_gain=0.004, wiggle_rotation=1.0, wiggle_frequency=6.0, wiggle_contact=3.0),
        "random_random": HandDesigned(
            wiggle_translation=1.0, wiggle_rotation=1.0, wiggle_frequency=3.0, wiggle_contact=3.0
        ),
        "linear_linear": HandDesigned(force_gain=0.064, torque_gain=32.0),
    },
    "gear_insertion": {
        "none_none": HandDesigned(),
        "linear_none": HandDesigned(force_gain=0.064),
        "linear_random": HandDesigned(force_gain=0.016, wiggle_rotation=1.0, wiggle_frequency=6.0, wiggle_contact=3.0),
        "random_random": HandDesigned(
            wiggle_translation=0.5, wiggle_rotation=1.0, wiggle_frequency=6.0, wiggle_contact=3.0
        ),
        "linear_linear": HandDesigned(force_gain=0.064, torque_gain=2.0),
    },
    "rj45_insertion": {
        "none_none": HandDesigned(),
        "linear_none": HandDesigned(force_gain=0.064),
        "linear_random": HandDesigned(force_gain=0.016, wiggle_rotation=1.0, wiggle_frequency=6.0, wiggle_contact=3.0),
        "random_random": HandDesigned(
            wiggle_translation=0.5, wiggle_rotation=1.0, wiggle_frequency=6.0, wiggle_contact=3.0
        ),
        "linear_linear": HandDesigned(force_gain=0.016, torque_gain=32.0),
    },
}


def default_gains(task: str, row: str) -> HandDesigned:
    """The gains of `row` on `task` (DEFAULT_GAINS).

    Raises:
      KeyError: no gains were chosen for that task and row (naming those there are).
    """
    if row not in DEFAULT_GAINS.get(task, {}):
        known = ", ".join(f"{t}: {' '.join(r)}" for t, r in DEFAULT_GAINS.items()) or "none"
        raise KeyError(f"no hand-designed gains for {task} {row}; chosen: {known} (run the sweep)")
    return DEFAULT_GAINS[task][row]
