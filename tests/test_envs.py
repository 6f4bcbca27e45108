"""What every registered task must do, checked on each one: reset and step shapes (Playground's protocol),
jit, determinism, finite values, the registry, and a scripted expert that solves it.

MJX compiles slowly on a CPU, so these checks read the episodes of the one compiled batch per task that the
task's own tests read too (tests/insertion_helpers.py, velocity_helpers.py, finger_helpers.py): its expert
episodes, its random-action episodes and its first expert episode run again from the same key. Each task's
tests here join that task's xdist group, so one worker compiles its batch once.
"""

from __future__ import annotations

import dataclasses
import functools

import bimanual_helpers
import bring_helpers
import finger_helpers
import goal_helpers
import insertion_helpers
import jax
import jax.numpy as jnp
import numpy as np
import placing_helpers
import pytest
import velocity_helpers

import envs
from rlfd import compile_cache

# The success rate the batch's handful of expert episodes must reach at their last step. In the comments:
# the expert measured over 64 other episodes of the batch's length, and the latest step any of them first
# succeeded at.
EXPERT_SUCCESS = {
    "peg_insertion": 1.0,  # 64 of 64 by step 50 (latest first success: 35)
    "gear_insertion": 1.0,  # 64 of 64 by step 50 (35)
    "rj45_insertion": 1.0,  # 64 of 64 by step 50 (36)
    "peg_insertion_arm": 1.0,  # 64 of 64 by step 50 (36)
    "gear_insertion_arm": 1.0,  # 64 of 64 by step 50 (37)
    "rj45_insertion_arm": 1.0,  # 64 of 64 by step 50 (40)
    "box_insertion_2d": 1.0,  # 64 of 64 by step 160 (107)
    "cube_insertion_3d": 1.0,  # 64 of 64 by step 200 (121)
    "lrot": 1.0,  # 64 of 64 by step 230 (215)
    "friction_finger": 5 / 6,  # 63 of 64 by step 100 (53): one in six may miss
    "reach_waypoints": 1.0,  # 64 of 64 by step 80 (53)
    "bring_near": 1.0,  # 64 of 64 by step 80 (54)
    "bring_near_orient": 1.0,  # 64 of 64 by step 80 (59)
    "bimanual_insertion": 1.0,  # 256 of 256 by step 100 (47); the batch runs 60 steps
    "placing": 1.0,  # 64 of 64 by step 30 (21)
}
# What the tasks' actions are, and what the code built on them reads of every state's info.
ACTION_SIZES = {"target_pose": 7, "cartesian_velocity": 6}
PRIOR_INFO = (
    "start_pos",
    "start_quat",
    "goal_estimate_pos",
    "goal_estimate_quat",
    "frame_quat",
)  # rlfd/priors/bases.py


def _take(tree, rows):
    return jax.tree.map(lambda v: np.asarray(v)[rows], tree)


@functools.cache
def episodes(name: str) -> dict:
    """The task's expert, random and repeated episodes, in that order: "first" and "last" states, per-step
    "obs", "reward", "done" and "metrics" ([episodes, steps, ...]), the key each reset drew from
    ("reset_keys"), and the rows of "expert", "random" and the "repeat" of expert episode 0."""
    if name in insertion_helpers.TASKS:
        b = insertion_helpers.batch(name)
        groups = [b["expert"], b["random"], b["repeat"]]
        out = jax.tree.map(
            lambda *v: np.concatenate(v),
            *[{k: g[k] for k in ("first", "last", "obs", "reward", "done", "metrics", "keys")} for g in groups],
        )
        n_expert, n_random = len(b["expert"]["keys"]), len(b["random"]["keys"])
        # run_cases' episodes reset from the first of their key's three splits.
        out["reset_keys"] = np.asarray(jax.vmap(lambda k: jax.random.split(k, 3)[0])(out.pop("keys")))
    elif name in velocity_helpers.TASKS:
        b = velocity_helpers.batch(name)
        rows = b["rows"]
        take = np.concatenate([rows["expert"], rows["random"], [rows["repeat"]]])
        out = {k: _take(b[k], take) for k in ("first", "last", "obs", "reward", "done", "metrics")}
        out["reset_keys"] = b["keys"][take]
        n_expert, n_random = len(rows["expert"]), len(rows["random"])
    elif name == finger_helpers.NAME:
        b = finger_helpers.batch()
        modes = np.array([r[0] for r in finger_helpers.ROWS])
        expert = np.flatnonzero(modes == finger_helpers.EXPERT)[:-1]  # the last is the repeat
        take = np.concatenate([expert, np.flatnonzero(modes == finger_helpers.RANDOM), [finger_helpers.REPEAT_ROW]])
        _, obs, reward, done, metrics = b["trace"]
        out = {
            "first": _take(b["first"], take),
            "last": _take(b["last"], take),
            "obs": obs[take],
            "reward": reward[take],
            "done": done[take],
            "metrics": _take(metrics, take),
            "reset_keys": b["keys"][take],
        }
        n_expert, n_random = len(expert), len(take) - len(expert) - 1
    elif name == goal_helpers.NAME:
        b = goal_helpers.batch()
        rows = goal_helpers.ROWS
        take = np.concatenate([rows["expert"], rows["random"], [rows["repeat"]]])
        out = {k: _take(b[k], take) for k in ("first", "last", "obs", "reward", "done", "metrics")}
        out["reset_keys"] = b["keys"][take]
        n_expert, n_random = len(rows["expert"]), len(rows["random"])
    elif name in bring_helpers.TASKS:
        b = bring_helpers.batch(name)
        rows = bring_helpers.ROWS
        take = np.concatenate([rows["expert"], rows["random"], [rows["repeat"]]])
        out = {k: _take(b[k], take) for k in ("first", "last", "obs", "reward", "done", "metrics")}
        out["reset_keys"] = b["keys"][take]
        n_expert, n_random = len(rows["expert"]), len(rows["random"])
    elif name in (bimanual_helpers.NAME, placing_helpers.NAME):
        helpers = bimanual_helpers if name == bimanual_helpers.NAME else placing_helpers
        b = helpers.batch()
        rows = helpers.ROWS
        take = np.concatenate([rows["expert"], rows["random"], [rows["repeat"]]])
        out = {k: _take(b[k], take) for k in ("first", "last", "obs", "reward", "done", "metrics")}
        out["reset_keys"] = b["keys"][take]
        n_expert, n_random = len(rows["expert"]), len(rows["random"])
    else:
        raise AssertionError(f"{name} is registered but has no batch of episodes in the tests' helpers")
    out.update(expert=np.arange(n_expert), random=n_expert + np.arange(n_random), repeat=n_expert + n_random)
    return out


# Each task's tests run in the xdist group of the task's own test module: the batch is compiled once.
TASKS = [pytest.param(name, marks=pytest.mark.xdist_group(name), id=name) for name in envs.names()]


@pytest.fixture(scope="module", params=TASKS)
def name(request):
    return request.param


@pytest.fixture(scope="module")
def env(name):
    return envs.make(name)


@pytest.fixture(scope="module")
def batch(name):
    return episodes(name)


def test_every_registered_task_is_checked():
    assert set(EXPERT_SUCCESS) == set(envs.names())


def test_registry_applies_overrides_and_names_what_is_valid(name, env):
    config = envs.default_config(name)
    assert dataclasses.is_dataclass(config) and env.config == config
    assert envs.action_kind(name) == env.action_kind
    fields = [f.name for f in dataclasses.fields(config)]
    # An override reaches the env, and the next default is untouched by it.
    faster = envs.make(name, n_substeps=config.n_substeps + 1)
    assert faster.config == dataclasses.replace(config, n_substeps=config.n_substeps + 1)
    assert faster.n_substeps == config.n_substeps + 1 and faster.dt > env.dt
    assert envs.default_config(name) == config
    with pytest.raises(ValueError, match="unknown config field") as e:
        envs.make(name, no_such_field=1.0)
    assert "'no_such_field'" in str(e.value) and all(repr(f) in str(e.value) for f in fields)


def test_an_unknown_task_names_the_registered_ones():
    with pytest.raises(ValueError, match="unknown env 'peg'") as e:
        envs.make("peg")
    assert all(n in str(e.value) for n in envs.names())
    with pytest.raises(ValueError, match="unknown env 'peg'"):
        envs.default_config("peg")


def test_reset_and_step_shapes(name, env, batch):
    first, last = batch["first"], batch["last"]
    n, steps = batch["reward"].shape
    obs_size = env.observation_size
    assert first.obs.shape == last.obs.shape == (n, obs_size) and first.obs.dtype == np.float32
    assert batch["obs"].shape == (n, steps, obs_size)
    # Reward and done: one float per env and step; done is 0 or 1.
    assert first.reward.shape == first.done.shape == (n,) and batch["done"].shape == (n, steps)
    assert batch["reward"].dtype == batch["done"].dtype == np.float32
    assert set(np.unique(batch["done"])) <= {0.0, 1.0}
    # Every metric is there at reset and after each step (Playground's convention), one float per env.
    assert set(first.metrics) == set(last.metrics) == set(batch["metrics"]) and "success" in first.metrics
    for k, v in batch["metrics"].items():
        assert first.metrics[k].shape == (n,) and v.shape == (n, steps) and v.dtype == np.float32, k
    assert set(np.unique(batch["metrics"]["success"])) <= {0.0, 1.0}
    # The state after a step is the same pytree as at reset (a scan carries it), every leaf alike.
    assert jax.tree.structure(first) == jax.tree.structure(last)
    for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(last)):
        assert a.shape == b.shape and a.dtype == b.dtype
    # The auto-reset wrapper draws the next episode from info["rng"].
    assert first.info["rng"].shape == (n, 2) and first.info["rng"].dtype == np.uint32
    # The expert's action is what step takes; pose and velocity tasks have the sizes their bases compose onto.
    expert = envs.make_expert(name, env)
    one = jax.tree.map(lambda v: v[0], first)
    _, action = jax.eval_shape(expert.act, jax.eval_shape(expert.init, jax.random.PRNGKey(0)), one)
    assert action.shape == (env.action_size,)
    if env.action_kind in ACTION_SIZES:
        assert env.action_size == ACTION_SIZES[env.action_kind]
    if env.action_kind == "target_pose":
        assert set(PRIOR_INFO) <= set(first.info)


def test_jitted_reset_is_deterministic_and_matches_the_batch(env, batch):
    reset = compile_cache.jit_for(env, env.reset)  # with the task's CPU options, as train.py compiles it
    key = jnp.asarray(batch["reset_keys"][0])
    a, b = reset(key), reset(key)
    jax.tree.map(np.testing.assert_array_equal, a, b)
    # The same state as the batch's (vmapped, in another program) from that key ...
    jax.tree.map(
        lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6),
        a,
        jax.tree.map(lambda v: v[0], batch["first"]),
    )
    # ... and another key gives another episode.
    other = reset(jnp.asarray(batch["reset_keys"][1]))
    assert np.abs(np.asarray(other.obs) - np.asarray(a.obs)).max() > 1e-4


def test_same_key_same_episode(batch):
    """The repeat of expert episode 0, elsewhere in the batch, is bitwise the same episode."""
    i, j = batch["expert"][0], batch["repeat"]
    for field in ("obs", "reward", "done", "metrics", "last"):
        jax.tree.map(lambda v: np.testing.assert_array_equal(v[i], v[j]), batch[field])
    # Distinct keys: distinct episodes.
    starts = batch["first"].obs[batch["expert"]]
    assert len(np.unique(starts.round(6), axis=0)) == len(starts)


def test_expert_and_random_episodes_stay_finite(batch):
    rows = np.concatenate([batch["expert"], batch["random"]])
    for field in ("obs", "reward", "metrics"):
        assert all(np.isfinite(v[rows]).all() for v in jax.tree.leaves(batch[field])), field
    last = _take(batch["last"], rows)
    assert np.isfinite(last.data.qpos).all() and np.isfinite(last.data.qvel).all()
    if "nan_resets" in batch["metrics"]:
        assert batch["metrics"]["nan_resets"][rows].sum() == 0  # no physics fault had to be caught
    # Random actions do move the state (the checks above are not on a state at rest) ...
    obs = batch["obs"][batch["random"]]
    assert np.abs(obs - obs[:, :1]).max() > 1e-3
    # ... and do not solve the task but by rare chance.
    assert batch["metrics"]["success"][batch["random"], -1].sum() <= 1


def test_expert_solves_the_task(name, batch):
    success = batch["metrics"]["success"][batch["expert"], -1]
    assert len(success) >= 5 and success.mean() >= EXPERT_SUCCESS[name], success


def test_scan_rows_is_each_rows_scan():
    """envs.base.scan_rows gives what jax.vmap of each row's lax.scan gives: final carries and per-step
    outputs [rows, steps, ...], with or without per-row xs."""
    from envs.base import scan_rows

    def body(carry, x):
        total, count = carry
        step = jnp.sin(total) + (0.0 if x is None else x)
        return (total + step, count + 1), {"step": step, "pair": (total, count)}

    carry = (jnp.linspace(-1.0, 2.0, 5), jnp.arange(5))
    xs = jax.random.normal(jax.random.PRNGKey(0), (5, 7))
    for x, length in ((xs, None), (None, 7)):
        expected = jax.vmap(lambda c, x_row: jax.lax.scan(body, c, x_row, length=length))(carry, x)
        got = scan_rows(body, carry, x, length=length)
        assert jax.tree.structure(got) == jax.tree.structure(expected)
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6), got, expected)
        assert got[1]["step"].shape == (5, 7)
