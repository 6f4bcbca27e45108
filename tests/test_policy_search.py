"""Policy search on the DMP prior (rlfd/policy_search.py): the three update rules on arrays against their
closed forms, and one tiny PoWER search on peg (C physics, a DMP fit to a synthetic straight descent so
no expert rollout compiles) whose episodes are the zero-residual ResidualEnv's."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from straight_descent import straight_descent_prior

import envs
from rlfd import policy_search as ps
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
    prior = straight_descent_prior(task.dt)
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


def test_table_4_1_runs_a_tiny_power_search_on_peg(peg, tmp_path, monkeypatch):
    """benchmarks/rlfd_tables.py --table 4.1 end to end at a tiny size (PoWER on the easy variant, two
    seeds in one vmap), on the synthetic DMP so that no expert demonstration compiles."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import rlfd_tables

    task, prior = peg
    monkeypatch.setattr(rlfd_tables, "prior_for_table", lambda: (prior, HORIZON))
    monkeypatch.setitem(rlfd_tables.DEFAULTS, "power", {"sigma": 5.0, "n_best": 3})
    args = rlfd_tables.Args(
        methods=("power", "residual"),
        variants=("easy",),
        episodes=8,
        rollouts=4,
        seeds=2,
        eval_episodes=4,
        out=str(tmp_path),
    )
    (row,) = rlfd_tables.main(args)  # the residual row, without a budget, is only its command
    assert row["method"] == "power" and row["episodes_per_seed"] == 8 and len(row["success_per_seed"]) == 2
    assert row["curve"]["episodes"] == [4, 8] and np.asarray(row["curve"]["return"]).shape == (2, 2)
    assert np.all((np.asarray(row["curve"]["return"]) > 0) & (np.asarray(row["curve"]["return"]) <= 1))
    # exp(-L1 / 1 cm) per episode: its mean is at least exp of the mean L1 (Jensen), and L2 <= L1.
    assert row["final_return_mean"] >= np.exp(-row["final_l1_mean_m"] / 0.01) * (1 - 1e-5)
    assert 0 < row["final_l2_mean_m"] <= row["final_l1_mean_m"]
    # PoWER averaged explored parameters: the weights moved, by about the exploration's size, not more.
    assert all(0 < change < 5 * 5.0 for change in row["weights_change_max"]) and row["coupling_max"] == [0, 0]
    table = (tmp_path / "table.md").read_text()
    assert "| PoWER, forcing-term weights | easy |" in table and "--corrections translation" in table
    assert json.loads((tmp_path / "table.json").read_text())["rows"][0]["method"] == "power"
    assert (tmp_path / "curves.png").stat().st_size > 0
