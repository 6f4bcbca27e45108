"""Episodic policy search on the DMP prior itself (rLfD's Table 4.1, docs/methods.md §14): PoWER and
finite-difference gradients (FDG) on the forcing-term weights, episodic natural actor-critic (eNAC) on a
phase-modulated coupling term.

An episode is a pose task (the insertion family) driven by the DMP prior alone, no residual: the same
loop as `ResidualEnv(task, prior, PoseComposer)` under a zero residual (the prior acts on the observed
state, the task steps to its target). Its return is `exp(-L1 / length_scale)`, L1 the L1 norm (m) of
the part's final position error to the *true* inserted pose, `length_scale` 1 cm by default; the
success indicator `1[L2 <= kappa]` of the final step is reported beside it, never optimised.

Every iteration runs K episodes at once (vmap); the whole search is one `lax.scan` over iterations,
vmapped over seeds: one compiled program per (method, task, budget). The update rules are pure functions
of arrays (`power_update`, `regression_gradient`), tested on their own.

This module lives beside the learners' package rather than in it: it learns no residual and shares none
of the learners' machinery (networks, replay, rollouts of a ResidualEnv), only the prior and the task.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal, get_args

import jax
import jax.numpy as jnp

from envs.base import part_pose_of
from rlfd.priors.bases import DMPPrior
from rlfd.priors.dmp import phase as dmp_phase

Method = Literal["none", "power", "fdg", "enac"]
METHODS: tuple[str, ...] = get_args(Method)


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """One policy search. Episodes per seed = rollouts x iterations."""

    method: Method = "power"
    rollouts: int = 64  # K episodes per iteration
    iterations: int = 128
    # Exploration: std of the parameter noise (PoWER, FDG; forcing-weight units, tau^2 m/s^2), or of the
    # per-step coupling acceleration (eNAC, same units).
    sigma: float = 2.0
    step_size: float = 1.0  # FDG, eNAC: length of the normalised step in parameter space
    n_best: int = 16  # PoWER: rollouts the update averages over
    # PoWER: pick them from the current and all past rollouts (Kober & Peters' importance sampling), or
    # from the current batch alone. Past rollouts whose episodes were lucky stay in the pool for good.
    power_memory: bool = True
    length_scale: float = 0.01  # m: the return is exp(-L1 / length_scale)
    eval_episodes: int = 256  # noise-free episodes of the final parameters

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r}; valid: {', '.join(METHODS)}")
        if not self.power_memory and self.n_best > self.rollouts:
            raise ValueError(
                f"n_best {self.n_best} > rollouts {self.rollouts}: without power_memory PoWER keeps the best of a batch"
            )
        for name in ("rollouts", "iterations", "n_best", "eval_episodes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} {getattr(self, name)} must be a positive integer")
        for name in ("sigma", "step_size", "length_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} {getattr(self, name)} must be positive")
        if self.method == "fdg" and self.rollouts % 2:
            raise ValueError(f"rollouts {self.rollouts}: FDG runs antithetic pairs, give an even number")


# -------------------------------------------------------------------- update rules (pure)
def power_update(theta: jax.Array, params: jax.Array, returns: jax.Array) -> jax.Array:
    """PoWER's step (Kober & Peters 2009) with returns as weights: theta + sum_k w_k (theta_k - theta) / sum_k w_k.

    Args:
        theta: (d,) current parameters.
        params: (N, d) the explored parameters theta_k = theta_old + eps_k of the rollouts kept.
        returns: (N,) their returns w_k >= 0.
    Returns:
        (d,) the new parameters (theta itself where every weight is zero).
    """
    total = jnp.sum(returns)
    step = jnp.sum(returns[:, None] * (params - theta), axis=0) / jnp.where(total > 0, total, 1.0)
    return theta + jnp.where(total > 0, step, 0.0)


def power_select(params: jax.Array, returns: jax.Array, n_best: int) -> tuple[jax.Array, jax.Array]:
    """The `n_best` rollouts of highest return among `params` (M, d) / `returns` (M,): PoWER's importance
    sampling of the best of current and past rollouts."""
    best, index = jax.lax.top_k(returns, n_best)
    return params[index], best


def regression_gradient(features: jax.Array, returns: jax.Array, ridge: float = 1e-8) -> jax.Array:
    """Least squares of returns on [features, 1]: the slope, without the intercept (the baseline).

    FDG: features are the parameter perturbations eps_k (K, d); the slope is the return's gradient.
    eNAC: features are the episodes' summed log-likelihood gradients psi_k (K, d); the slope is the
    natural gradient (Peters & Schaal 2008), the intercept the baseline.
    """
    x = jnp.concatenate([features, jnp.ones_like(features[:, :1])], axis=1)
    gram = x.T @ x + ridge * jnp.eye(x.shape[1], dtype=x.dtype)
    coef = jnp.linalg.solve(gram, x.T @ returns)
    return coef[:-1]


def normalised_step(theta: jax.Array, gradient: jax.Array, step_size: float) -> jax.Array:
    """theta + step_size * g / |g| (theta where g = 0)."""
    norm = jnp.linalg.norm(gradient)
    return theta + step_size * gradient / jnp.where(norm > 0, norm, 1.0)


# -------------------------------------------------------------------- episodes
def phase_features(prior: DMPPrior, time: jax.Array) -> jax.Array:
    """The coupling term's features at DMP time t: the forcing term's normalised RBFs of the phase times
    the phase, z psi_i(z) / sum_j psi_j(z), shape (n_basis,)."""
    dmp = prior.dmp
    z = dmp_phase(dmp, time)
    return z * jax.nn.softmax(-dmp.widths * (z - dmp.centers) ** 2)


def make_episode(task: Any, prior: DMPPrior, horizon: int, length_scale: float = 0.01):
    """`episode(weights_pos, coupling, noise_std, rng) -> dict` of one episode of `task` under the DMP
    prior with forcing weights `weights_pos` (n, 3) and the coupling acceleration
    `u_t = coupling^T phi(t) + noise_std eps_t` (eps_t ~ N(0, I_3) per control step, phi the
    `phase_features`), added to the DMP's acceleration over each control period.

    Returns: `return` exp(-L1 / length_scale), `success` 1[L2 <= kappa] at the last step, `l1`, `l2` (m),
    and `score` (n, 3), the summed log-likelihood gradient of the coupling weights, sum_t phi_t eps_t^T / noise_std.
    """
    dt = task.dt
    part_pose = part_pose_of(task)
    tau = prior.dmp.tau

    def episode(weights_pos, coupling, noise_std, rng):
        base = dataclasses.replace(prior, dmp=prior.dmp.replace(weights_pos=weights_pos))
        # The task's episode is the one `task.reset(rng)` draws, as a ResidualEnv's on the same key.
        state = task.reset(rng)
        k_noise = jax.random.fold_in(rng, 1)
        base_state = base.init(state.obs, state.info)
        noise = jax.random.normal(k_noise, (horizon, 3))

        def body(carry, eps):
            state, bs = carry
            phi = phase_features(base, bs.dmp.time)
            u = phi @ coupling + noise_std * eps
            # The coupling acceleration, in the forcing term's units (tau^2 m/s^2), held over the period.
            bs = bs.replace(dmp=bs.dmp.replace(velocity=bs.dmp.velocity + dt * u / tau**2))
            bs, action = base.act(bs, state.obs, state.info)
            return (task.step(state, action), bs), phi

        (state, _), phis = jax.lax.scan(body, (state, base_state), noise)
        error = part_pose(state.data)[0] - state.info["goal_pos"]
        l1 = jnp.sum(jnp.abs(error))
        return {
            "return": jnp.exp(-l1 / length_scale),
            "success": state.metrics["success"],
            "l1": l1,
            "l2": jnp.linalg.norm(error),
            "score": phis.T @ noise / jnp.where(noise_std > 0, noise_std, 1.0),
        }

    return episode


# -------------------------------------------------------------------- the search
def make_search(task: Any, prior: DMPPrior, horizon: int, config: SearchConfig):
    """`search(rng) -> (final_params, curves, final_eval)` of one seed; jit and vmap it over seeds.

    final_params: {"weights_pos": (n, 3), "coupling": (n, 3)}. curves: per iteration, the mean `return`
    and `success` of its K exploring episodes, and `episodes` (cumulative count). final_eval: mean
    `return`, `success`, `l1`, `l2` of `eval_episodes` noise-free episodes of the final parameters.
    """
    c = config
    episode = jax.vmap(make_episode(task, prior, horizon, c.length_scale), in_axes=(0, None, None, 0))
    episode_shared = jax.vmap(make_episode(task, prior, horizon, c.length_scale), in_axes=(None, None, None, 0))
    w0 = prior.dmp.weights_pos
    shape, d = w0.shape, w0.size
    zeros = jnp.zeros_like(w0)
    k = c.rollouts
    sigma = jnp.float32(c.sigma)

    def iteration(carry, rng):
        k_eps, k_env = jax.random.split(rng)
        if c.method == "power":
            theta, kept_params, kept_returns = carry
            params = theta + sigma * jax.random.normal(k_eps, (k, d))
            out = episode(params.reshape(k, *shape), zeros, 0.0, jax.random.split(k_env, k))
            pool_params, pool_returns = params, out["return"]
            if c.power_memory:
                pool_params = jnp.concatenate([kept_params, pool_params])
                pool_returns = jnp.concatenate([kept_returns, pool_returns])
            kept_params, kept_returns = power_select(pool_params, pool_returns, c.n_best)
            carry = (power_update(theta, kept_params, kept_returns), kept_params, kept_returns)
        elif c.method == "fdg":
            (theta,) = carry
            # Antithetic pairs theta +- eps on the same episode (common random numbers): the task's own
            # randomness cancels from each pair's difference.
            eps = sigma * jax.random.normal(k_eps, (k // 2, d))
            eps = jnp.concatenate([eps, -eps])
            keys = jax.random.split(k_env, k // 2)
            out = episode((theta + eps).reshape(k, *shape), zeros, 0.0, jnp.concatenate([keys, keys]))
            carry = (normalised_step(theta, regression_gradient(eps, out["return"]), c.step_size),)
        elif c.method == "enac":
            (coupling,) = carry
            out = episode_shared(w0, coupling.reshape(shape), sigma, jax.random.split(k_env, k))
            gradient = regression_gradient(out["score"].reshape(k, d), out["return"])
            carry = (normalised_step(coupling, gradient, c.step_size),)
        else:  # none: the prior alone, for the curve
            out = episode_shared(w0, zeros, 0.0, jax.random.split(k_env, k))
        return carry, {"return": out["return"].mean(), "success": out["success"].mean()}

    def search(rng):
        k_search, k_eval = jax.random.split(rng)
        theta0 = w0.reshape(d)
        if c.method == "power":
            n = c.n_best
            carry = (theta0, jnp.broadcast_to(theta0, (n, d)), jnp.zeros(n))  # zero weight: no influence
        elif c.method == "enac":
            carry = (jnp.zeros(d),)
        else:
            carry = (theta0,)
        carry, curves = jax.lax.scan(iteration, carry, jax.random.split(k_search, c.iterations))
        weights, coupling = w0, zeros
        if c.method in ("power", "fdg"):
            weights = carry[0].reshape(shape)
        elif c.method == "enac":
            coupling = carry[0].reshape(shape)
        final = episode_shared(weights, coupling, 0.0, jax.random.split(k_eval, c.eval_episodes))
        final_eval = {key: final[key].mean() for key in ("return", "success", "l1", "l2")}
        curves["episodes"] = k * (jnp.arange(c.iterations) + 1)
        return {"weights_pos": weights, "coupling": coupling}, curves, final_eval

    return search


def run_search(task: Any, prior: DMPPrior, horizon: int, config: SearchConfig, seeds: int, seed: int = 0):
    """`seeds` searches at once (one vmap), seeds seed .. seed + seeds - 1: (final params, curves,
    final_eval), each leaf with a leading seed axis."""
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(seed, seed + seeds))
    return jax.jit(jax.vmap(make_search(task, prior, horizon, config)))(keys)


def episodes_per_seed(config: SearchConfig) -> int:
    return config.rollouts * config.iterations


def iterations_for(episodes: int, rollouts: int) -> int:
    """Iterations that spend about `episodes` episodes in batches of `rollouts` (at least one)."""
    return max(1, math.ceil(episodes / rollouts))
