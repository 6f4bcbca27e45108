"""Policy search on the DMP prior (rlfd/policy_search.py): the three update rules on arrays against their
closed forms, and one tiny PoWER search on peg (C physics, a DMP fit to a synthetic straight descent so
no expert rollout compiles) whose episodes are the zero-residual ResidualEnv's."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.base import min_jerk
from rlfd import policy_search as ps
from rlfd.priors import bases
from rlfd.residual import PoseComposer, ResidualEnv


def test_power_update_is_the_return_weighted_mean_of_the_explored_parameters():
    rng = np.random.default_rng(0)
    theta = rng.normal(size=5).astype(np.float32)
    params = rng.normal(size=(7, 5)).astype(np.float32)
    returns = rng.uniform(size=7).astype(np.float32)
    expected = (returns[:, None] * params).sum(0) / returns.sum()  # theta + sum w (theta_k - theta) / sum w
    np.testing.assert_allclose(ps.power_update(theta, params, returns), expected, rtol=1e-5, atol=1e-6)
    # No rollout with positive weight: no step.
    np.testing.assert_array_equal(ps.power_update(theta, params, np.zeros(7, np.float32)), theta)
    kept, best = ps.power_select(params, returns, 3)
    order = np.argsort(-returns)[:3]
    np.testing.assert_array_equal(best, returns[order])
    np.testing.assert_array_equal(kept, params[order])


def test_fdg_regression_recovers_a_linear_returns_gradient():
    rng = np.random.default_rng(1)
    gradient = rng.normal(size=6)
    eps = rng.normal(size=(10, 6))
    eps = np.concatenate([eps, -eps])  # the antithetic pairs the search runs
    returns = 0.3 + eps @ gradient
    np.testing.assert_allclose(ps.regression_gradient(jnp.asarray(eps), jnp.asarray(returns)), gradient, atol=1e-4)


def test_enac_regression_recovers_the_natural_gradient_of_a_linear_gaussian_policy():
    # u ~ N(theta, s^2 I), J(u) = -|u - u*|^2: grad E[J] = -2 (theta - u*), Fisher I / s^2, so the
    # natural gradient is -2 s^2 (theta - u*); the score is psi = (u - theta) / s^2.
    theta, target, s = jnp.array([0.5, -1.0, 2.0]), jnp.array([1.0, 0.0, 0.0]), 0.3
    u = theta + s * jax.random.normal(jax.random.PRNGKey(0), (20000, 3))
    returns = -jnp.sum((u - target) ** 2, axis=1)
    natural = ps.regression_gradient((u - theta) / s**2, returns)
    np.testing.assert_allclose(natural, -2 * s**2 * (theta - target), rtol=0.05, atol=2e-3)
    # The vanilla gradient would differ by the factor s^2; the natural one is what the regression gives.
    assert float(jnp.abs(natural).max()) < 0.5 * float(jnp.abs(-2 * (theta - target)).max())


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="method 'cem'"):
        ps.SearchConfig(method="cem")
    with pytest.raises(ValueError, match="antithetic"):
        ps.SearchConfig(method="fdg", rollouts=5)
    with pytest.raises(ValueError, match="sigma"):
        ps.SearchConfig(sigma=0.0)


@pytest.fixture(scope="module")
def peg():
    task = envs.make("peg_insertion", physics="c")
    # A straight descent from 9 cm above the seat, in 2.2 s: the DMP's shape; start and goal are the episode's.
    times = np.linspace(0.0, 2.2, 45)
    s = np.asarray(min_jerk(times / times[-1]))
    positions = np.stack([np.zeros_like(s), np.zeros_like(s), 0.095 - 0.09 * s], axis=1)
    quaternions = np.tile([1.0, 0.0, 0.0, 0.0], (len(times), 1))
    prior = bases.DMPPrior(bases.fit_dmp({"times": times, "positions": positions, "quaternions": quaternions}), task.dt)
    return task, prior


HORIZON = 12


def test_an_episode_is_the_zero_residual_prior(peg):
    task, prior = peg
    residual_env = ResidualEnv(task, prior, PoseComposer("translation"), HORIZON)
    episode = ps.make_episode(task, prior, HORIZON)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)

    def both(key):
        s = residual_env.reset(key)
        s, _ = jax.lax.scan(lambda s, _: (residual_env.step(s, jnp.zeros(3)), None), s, None, HORIZON)
        out = episode(prior.dmp.weights_pos, jnp.zeros_like(prior.dmp.weights_pos), 0.0, key)
        return out["l2"], jnp.linalg.norm(s.data.qpos[:3] - s.info["goal_pos"])

    ours, residual = jax.jit(jax.vmap(both))(keys)
    np.testing.assert_allclose(ours, residual, rtol=1e-5, atol=1e-6)


def test_a_tiny_power_search_on_peg_runs_and_moves_the_forcing_weights(peg):
    task, prior = peg
    config = ps.SearchConfig(method="power", rollouts=4, iterations=2, n_best=3, sigma=5.0, eval_episodes=4)
    params, curves, final = jax.device_get(ps.run_search(task, prior, HORIZON, config, seeds=2))
    assert curves["return"].shape == (2, 2) and curves["success"].shape == (2, 2)
    np.testing.assert_array_equal(curves["episodes"][0], [4, 8])
    assert np.all((curves["return"] > 0) & (curves["return"] <= 1))
    assert np.all((final["success"] >= 0) & (final["success"] <= 1))
    # The return is exp(-L1 / 1 cm) per episode: its mean is at least exp of the mean L1 (Jensen).
    assert np.all(final["return"] >= np.exp(-final["l1"] / 0.01) * (1 - 1e-5))
    # PoWER averaged explored parameters: the weights moved, by about the exploration's size, not more.
    step = np.abs(params["weights_pos"] - np.asarray(prior.dmp.weights_pos)[None])
    assert np.all(step.max(axis=(1, 2)) > 0) and np.all(step.max(axis=(1, 2)) < 5 * 5.0)
    assert not np.any(params["coupling"])
