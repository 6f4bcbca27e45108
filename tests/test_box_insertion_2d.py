"""The 2-D box insertion task: protocol, the y-lock, the reward's formulas, the expert, stiff contacts, faults.

One jitted batched rollout per module (MJX compiles slowly on CPU): its rows are expert episodes, random
policies, hand-built constant-action cases and a faulty env, and every physics test reads its rows.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.box_insertion_2d import GOAL_HEIGHT

NAME = "box_insertion_2d"
N_STEPS = 160
EXPERT, RANDOM, CONSTANT, FAULT = 0, 1, 2, 3
# Rows of the shared rollout.
ROWS = [EXPERT] * 6 + [RANDOM] * 6 + [FAULT, CONSTANT, CONSTANT, CONSTANT]
FAULT_ROW, TABLE, WALL, FLOOR = 12, 13, 14, 15


# The module's fixtures are built once: all its tests run on one xdist worker.
pytestmark = pytest.mark.xdist_group("box_insertion_2d")


@pytest.fixture(scope="module")
def env():
    return envs.make(NAME)


@pytest.fixture(scope="module")
def expert(env):
    return envs.make_expert(NAME, env)


def _rollout(env, expert, keys, qpos, use_qpos, mode, action):
    """Batched episodes; each row: its own mode, optional start joint positions and constant action."""
    limit = env.action_limit

    def episode(key, q, use, md, const):
        k_exp, k_act = jax.random.split(jax.random.fold_in(key, 1))
        s = env.reset(key)
        s = jax.tree.map(lambda a, b: jnp.where(use, a, b), env.with_qpos(s, q), s)
        s = s.replace(data=s.data.replace(qvel=jnp.where(md == FAULT, jnp.nan, s.data.qvel)))
        first = s

        def body(carry, t):
            s, es = carry
            es, a_expert = expert.act(es, s)
            a_random = jax.random.uniform(jax.random.fold_in(k_act, t), (6,), minval=-1.5, maxval=1.5) * limit
            a = jnp.where(md == EXPERT, a_expert, jnp.where(md == RANDOM, a_random, const))
            s = env.step(s, a)
            return (s, es), (s.obs, s.reward, s.done, s.metrics)

        _, trace = jax.lax.scan(body, (s, expert.init(k_exp)), jnp.arange(N_STEPS))
        return first, trace

    return jax.vmap(episode)(keys, qpos, use_qpos, mode, action)


@pytest.fixture(scope="module")
def starts(env):
    """256 fresh episodes; the rollout's rows are the first of them."""
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    return keys, jax.jit(jax.vmap(env.reset))(keys)


@pytest.fixture(scope="module")
def results(env, expert, starts):
    n = len(ROWS)
    keys, starts = starts[0][:n], jax.tree.map(lambda v: v[:n], starts[1])
    hole_x = np.asarray(starts.info["hole_pos"][:, 0])
    qpos = np.zeros((n, 3), np.float32)
    action = np.zeros((n, 6), np.float32)
    use = np.zeros(n, bool)
    # Over the table next to the hole, pushed down at full speed.
    qpos[TABLE] = [hole_x[TABLE] + 0.06, 0.03, 0.0]
    action[TABLE] = [0, 0, -0.1, 0, 0, 0]
    # Seated, pushed sideways at full speed into the hole's wall.
    qpos[WALL] = [hole_x[WALL], GOAL_HEIGHT, 0.0]
    action[WALL] = [0.1, 0, 0, 0, 0, 0]
    # Seated, pushed down at full speed into the hole's bottom.
    qpos[FLOOR] = [hole_x[FLOOR], GOAL_HEIGHT, 0.0]
    action[FLOOR] = [0, 0, -0.1, 0, 0, 0]
    use[[TABLE, WALL, FLOOR]] = True
    run = jax.jit(lambda *a: _rollout(env, expert, *a))
    first, trace = run(keys, jnp.asarray(qpos), jnp.asarray(use), jnp.asarray(ROWS), jnp.asarray(action))
    return {"first": first, "obs": np.asarray(trace[0]), "reward": np.asarray(trace[1]),
            "done": np.asarray(trace[2]), "metrics": {k: np.asarray(v) for k, v in trace[3].items()},
            "hole_x": hole_x}


def _rows(kind):
    return np.array([i for i, m in enumerate(ROWS) if m == kind])


def test_registered_with_config_and_expert(env):
    assert NAME in envs.names()
    c = envs.default_config(NAME)
    assert (c.horizon, c.beta_pos, c.beta_rot, c.beta_joint, c.absorbing_reward) == (200, 5.0, 10.0, 5.0, 3.0)
    with pytest.raises(ValueError, match="unknown config field"):
        envs.make(NAME, beta_position=1.0)
    assert env.action_size == 6 and env.observation_size == 18


def test_reset_and_step_shapes_under_jit(env, results):
    n = len(ROWS)
    first = results["first"]
    assert first.obs.shape == (n, 18) and first.obs.dtype == jnp.float32
    assert results["obs"].shape == (n, N_STEPS, 18)
    assert results["reward"].shape == results["done"].shape == (n, N_STEPS)
    for k in ["success", "distance", "rotation_error", "contact_force", "nan_resets",
              "reward_pos", "reward_rot", "reward_joint"]:
        assert k in first.metrics and results["metrics"][k].shape == (n, N_STEPS)


def test_start_and_hole_are_randomised_within_their_ranges(env, starts):
    c = env.config
    s = starts[1]
    hole_x = np.asarray(s.info["hole_pos"][:, 0])
    q = np.asarray(s.data.qpos)
    assert np.abs(hole_x).max() <= c.hole_x_range and hole_x.std() > 0.2 * c.hole_x_range
    assert np.abs(q[:, 0] - hole_x).max() <= c.start_x_range and np.std(q[:, 0]) > 0.03
    assert q[:, 1].min() >= c.start_height[0] and q[:, 1].max() <= c.start_height[1]
    assert np.abs(q[:, 2]).max() <= c.start_angle_range and np.std(q[:, 2]) > 0.2
    # Obs: the goal-relative position in the hole frame, then the flattened rotation about y.
    obs = np.asarray(s.obs)
    np.testing.assert_allclose(obs[:, 0], q[:, 0] - hole_x, atol=1e-6)
    np.testing.assert_allclose(obs[:, 2], q[:, 1] - GOAL_HEIGHT, atol=1e-6)
    np.testing.assert_allclose(obs[:, 3], np.cos(q[:, 2]), atol=1e-6)
    np.testing.assert_allclose(obs[:, 5], np.sin(q[:, 2]), atol=1e-6)


def test_random_actions_stay_finite(results):
    rows = _rows(RANDOM)
    assert np.isfinite(results["obs"][rows]).all() and np.isfinite(results["reward"][rows]).all()
    assert results["metrics"]["nan_resets"][rows].sum() == 0


def test_y_is_locked(results):
    """Random actions command y, x- and z-rotation velocities too; the box never leaves the x-z plane."""
    rows = np.concatenate([_rows(RANDOM), _rows(EXPERT)])
    obs = results["obs"][rows]
    assert np.abs(obs[..., 0]).max() > 0.01  # it does move in x ...
    np.testing.assert_array_equal(obs[..., 1], 0.0)  # ... never in y
    rot = obs[..., 3:12].reshape(*obs.shape[:2], 3, 3)
    np.testing.assert_allclose(rot[..., 1, :], np.broadcast_to([0, 1, 0], rot[..., 1, :].shape), atol=1e-6)
    np.testing.assert_allclose(rot[..., :, 1], np.broadcast_to([0, 1, 0], rot[..., :, 1].shape), atol=1e-6)
    np.testing.assert_array_equal(obs[..., [13, 15, 17]], 0.0)  # v_y, omega_x, omega_z


def test_expert_solves_the_task(results):
    rows = _rows(EXPERT)
    success = results["metrics"]["success"][rows]
    assert success.max(axis=1).min() == 1.0  # every episode reaches the goal ...
    assert (success[:, -1] == 1.0).all()  # ... and stays there
    first = np.argmax(success > 0, axis=1)
    assert first.max() < 0.8 * envs.default_config(NAME).horizon  # well within the horizon


def test_reward_is_absorbing_at_the_goal_and_the_sum_of_its_terms_elsewhere(results):
    rows = np.concatenate([_rows(EXPERT), _rows(RANDOM)])
    m = {k: v[rows] for k, v in results["metrics"].items()}
    reward = results["reward"][rows]
    at_goal = m["success"] == 1
    assert at_goal.any() and (~at_goal).any()
    np.testing.assert_allclose(reward[at_goal], 3.0)
    total = m["reward_pos"] + m["reward_rot"] + m["reward_joint"]
    np.testing.assert_allclose(reward[~at_goal], total[~at_goal], rtol=1e-5, atol=1e-5)
    assert (reward[~at_goal] <= 0).all()
    np.testing.assert_array_equal(results["done"][rows], m["success"])  # absorbing: the episode ends there


def _funnel(e, u=10.0, v=1.0, alpha=1e-4):
    return u * e**2 + v * math.log(e**2 + alpha) - v * math.log(alpha)


@pytest.mark.parametrize("angle, nearest", [(0.3, 0.0), (math.radians(80), math.pi / 2),
                                            (math.radians(-50), -math.pi / 2), (math.radians(-170), -math.pi)])
def test_reward_terms_match_their_formulas(env, angle, nearest):
    p = np.array([0.03, 0.0, 0.04], np.float32)
    qvel = np.array([0.1, -0.05, 0.8], np.float32)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float32)
    terms, err = jax.jit(env.reward_terms)(jnp.asarray(p), jnp.asarray(rot), jnp.asarray(qvel))
    # r_pos = -5 f(|e|), r_rot = -10 mean(omega^2) with omega to the nearest quarter turn, r_joint = -5 mean(qdot^2).
    np.testing.assert_allclose(terms["pos"], -5 * _funnel(0.05), rtol=1e-5)
    np.testing.assert_allclose(terms["rot"], -10 * (angle - nearest) ** 2 / 3, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(terms["joint"], -5 * np.mean(qvel**2), rtol=1e-5)
    np.testing.assert_allclose(err["rotation_error"], abs(angle - nearest), atol=1e-5)


def test_contacts_are_stiff(results):
    obs, m = results["obs"], results["metrics"]
    # Pushed down onto the table at full speed (5 N): it rests on the surface (box bottom at z = 0).
    box_bottom = obs[TABLE, :, 2] + GOAL_HEIGHT - 0.02
    assert box_bottom.min() > -0.001, f"box sank {box_bottom.min() * 1e3:.2f} mm into the table"
    assert abs(obs[TABLE, -1, 0] - 0.06) < 0.002 and m["contact_force"][TABLE, -1] > 1.0
    # Seated and pushed into the wall (2 mm clearance) or the bottom at full speed: both hold.
    assert obs[WALL, :, 0].max() < 0.002 + 0.001
    assert obs[FLOOR, :, 2].min() > -0.001
    assert m["contact_force"][WALL, -1] > 1.0 and m["contact_force"][FLOOR, -1] > 1.0


def test_physics_fault_keeps_the_state_and_ends_the_episode(results):
    m = results["metrics"]
    assert m["nan_resets"][FAULT_ROW, 0] == 1 and results["done"][FAULT_ROW, 0] == 1
    assert np.isfinite(results["obs"][FAULT_ROW]).all() and results["reward"][FAULT_ROW, 0] == 0
    assert all(np.isfinite(v[FAULT_ROW]).all() for v in m.values())
    # The healthy rows of the same batch are untouched by it.
    others = [i for i in range(len(ROWS)) if i != FAULT_ROW]
    assert m["nan_resets"][others].sum() == 0
