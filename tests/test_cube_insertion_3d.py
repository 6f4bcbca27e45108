"""The 3-D cube insertion task: protocol, the 24-fold symmetric goal, the reward's formulas, the expert,
stiff contacts, faults.

One jitted batched rollout per module (MJX compiles slowly on CPU): its rows are expert episodes, random
policies, hand-built constant-action cases and a faulty env, and every physics test reads its rows.
"""

import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

import envs
from envs.cube_insertion_3d import GOAL_HEIGHT

NAME = "cube_insertion_3d"
N_STEPS = 200
EXPERT, RANDOM, CONSTANT, FAULT = 0, 1, 2, 3
ROWS = [EXPERT] * 6 + [RANDOM] * 6 + [FAULT, CONSTANT, CONSTANT, CONSTANT]
FAULT_ROW, TABLE, WALL, FLOOR = 12, 13, 14, 15


# The module's fixtures are built once: all its tests run on one xdist worker.
pytestmark = pytest.mark.xdist_group("cube_insertion_3d")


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
    hole_pos, hole_quat = np.asarray(starts.info["hole_pos"]), np.asarray(starts.info["hole_quat"])
    qpos = np.zeros((n, 7), np.float32)
    qpos[:, 3] = 1.0
    action = np.zeros((n, 6), np.float32)
    use = np.zeros(n, bool)

    def at(row, p_hole):  # aligned with the hole, at a hole-frame position
        qpos[row, :3] = hole_pos[row] + np.asarray(jaxlie.SO3(hole_quat[row]).apply(jnp.asarray(p_hole)))
        qpos[row, 3:] = hole_quat[row]
        use[row] = True

    at(TABLE, [0.06, 0.04, 0.03])  # over the plate, pushed down at full speed
    action[TABLE] = [0, 0, -0.1, 0, 0, 0]
    at(WALL, [0, 0, GOAL_HEIGHT])  # seated, pushed into the wall (2 mm clearance) at full speed
    action[WALL] = [0.1, 0, 0, 0, 0, 0]
    at(FLOOR, [0, 0, GOAL_HEIGHT])  # seated, pushed into the bottom at full speed
    action[FLOOR] = [0, 0, -0.1, 0, 0, 0]
    run = jax.jit(lambda *a: _rollout(env, expert, *a))
    first, trace = run(keys, jnp.asarray(qpos), jnp.asarray(use), jnp.asarray(ROWS), jnp.asarray(action))
    return {"first": first, "obs": np.asarray(trace[0]), "reward": np.asarray(trace[1]),
            "done": np.asarray(trace[2]), "metrics": {k: np.asarray(v) for k, v in trace[3].items()}}


def _rows(kind):
    return np.array([i for i, m in enumerate(ROWS) if m == kind])


def _cube_group():
    """The 24 cube rotations, built independently of the env: products of quarter turns about x, y, z."""
    def quarter(axis):
        m = np.eye(3)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        m[i, i], m[i, j], m[j, i], m[j, j] = 0, -1, 1, 0
        return m

    group = {tuple(np.eye(3).round().astype(int).ravel())}
    frontier = [np.eye(3)]
    while frontier:
        g = frontier.pop()
        for axis in range(3):
            h = (quarter(axis) @ g).round()
            key = tuple(h.astype(int).ravel())
            if key not in group:
                group.add(key)
                frontier.append(h)
    return np.array([np.array(k, float).reshape(3, 3) for k in group])


def _angle(r):
    return math.acos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))


def test_registered_with_config_and_expert(env):
    assert NAME in envs.names()
    c = envs.default_config(NAME)
    assert (c.horizon, c.beta_pos, c.beta_rot, c.beta_joint, c.absorbing_reward) == (300, 5.0, 10.0, 5.0, 3.0)
    assert env.action_size == 6 and env.observation_size == 18


def test_reset_and_step_shapes_under_jit(results):
    n = len(ROWS)
    assert results["first"].obs.shape == (n, 18) and results["first"].obs.dtype == jnp.float32
    assert results["obs"].shape == (n, N_STEPS, 18)
    assert results["reward"].shape == results["done"].shape == (n, N_STEPS)
    for k in ["success", "distance", "rotation_error", "contact_force", "nan_resets",
              "reward_pos", "reward_rot", "reward_joint"]:
        assert k in results["first"].metrics and results["metrics"][k].shape == (n, N_STEPS)


def test_start_and_hole_are_randomised_within_their_ranges(env, starts):
    c = env.config
    s = starts[1]
    hole = np.asarray(s.info["hole_pos"])
    assert np.abs(hole[:, :2]).max() <= c.hole_xy_range and hole[:, :2].std() > 0.2 * c.hole_xy_range
    obs = np.asarray(s.obs)
    p = obs[:, :3] + [0, 0, GOAL_HEIGHT]  # relative to the hole's rim centre, hole frame
    assert np.abs(p[:, :2]).max() <= c.start_xy_range + 1e-6 and p[:, :2].std() > 0.03
    assert p[:, 2].min() >= c.start_height[0] - 1e-6 and p[:, 2].max() <= c.start_height[1] + 1e-6
    # Start rotations cover SO(3): the rotation's z axis points every way, so any face may end up down.
    z_axis = obs[:, 3:12].reshape(-1, 3, 3)[:, :, 2]
    assert np.abs(z_axis.mean(axis=0)).max() < 0.15 and (z_axis[:, 2] < -0.9).any()


def test_nearest_symmetry_is_the_closest_of_24(env):
    group = _cube_group()
    assert len(group) == 24
    rots = np.asarray(jax.vmap(lambda k: jaxlie.SO3.sample_uniform(k).as_matrix())(
        jax.random.split(jax.random.PRNGKey(2), 64)))
    terms = jax.jit(jax.vmap(env.reward_terms))
    zeros = jnp.zeros((len(rots), 3))
    _, err = terms(zeros, jnp.asarray(rots), jnp.zeros((len(rots), 6)))
    expected = [min(_angle(g.T @ r) for g in group) for r in rots]
    np.testing.assert_allclose(err["rotation_error"], expected, atol=2e-4)
    assert max(expected) > math.radians(45)  # errors beyond one axis's 45 degrees occur and are handled
    # A small turn away from each of the 24 symmetries is that small an error, whichever symmetry.
    small = np.asarray(jaxlie.SO3.exp(jnp.array([0.05, -0.03, 0.04])).as_matrix())
    rots = np.stack([g @ small for g in group]).astype(np.float32)
    _, err = terms(jnp.zeros((24, 3)), jnp.asarray(rots), jnp.zeros((24, 6)))
    np.testing.assert_allclose(err["rotation_error"], np.linalg.norm([0.05, -0.03, 0.04]), atol=1e-5)


def _funnel(e, u=10.0, v=1.0, alpha=1e-4):
    return u * e**2 + v * math.log(e**2 + alpha) - v * math.log(alpha)


def test_reward_terms_match_their_formulas(env):
    p = np.array([0.02, -0.01, 0.05], np.float32)
    qvel = np.array([0.1, -0.05, 0.02, 0.8, 0.0, -0.3], np.float32)
    omega = np.array([0.2, -0.1, 0.3])
    # Turned by omega from the symmetry that maps x -> y, y -> z, z -> x.
    sym = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], np.float32)
    rot = (np.asarray(jaxlie.SO3.exp(jnp.asarray(omega)).as_matrix()).T @ sym).astype(np.float32)
    terms, err = jax.jit(env.reward_terms)(jnp.asarray(p), jnp.asarray(rot), jnp.asarray(qvel))
    np.testing.assert_allclose(err["goal_rot"], sym, atol=1e-6)
    np.testing.assert_allclose(terms["pos"], -5 * _funnel(np.linalg.norm(p)), rtol=1e-5)
    # omega_err = Log(R_goal R_cur^-1) = omega here; r_rot = -10 mean(omega^2).
    np.testing.assert_allclose(terms["rot"], -10 * np.mean(omega**2), rtol=1e-4)
    np.testing.assert_allclose(terms["joint"], -5 * np.mean(qvel**2), rtol=1e-5)


def test_random_actions_stay_finite(results):
    rows = _rows(RANDOM)
    assert np.isfinite(results["obs"][rows]).all() and np.isfinite(results["reward"][rows]).all()
    assert results["metrics"]["nan_resets"][rows].sum() == 0
    assert np.abs(results["obs"][rows, :, 12:15]).max() > 0.05  # they did move it


def test_expert_solves_the_task(results):
    rows = _rows(EXPERT)
    success = results["metrics"]["success"][rows]
    assert success.max(axis=1).min() == 1.0 and (success[:, -1] == 1.0).all()
    first = np.argmax(success > 0, axis=1)
    assert first.max() < 0.8 * envs.default_config(NAME).horizon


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
    np.testing.assert_array_equal(results["done"][rows], m["success"])


def test_contacts_are_stiff(results):
    obs, m = results["obs"], results["metrics"]
    cube_bottom = obs[TABLE, :, 2] + GOAL_HEIGHT - 0.02  # cube aligned: its bottom face
    assert cube_bottom.min() > -0.001, f"cube sank {cube_bottom.min() * 1e3:.2f} mm into the plate"
    assert m["contact_force"][TABLE, -1] > 1.0
    assert obs[WALL, :, 0].max() < 0.002 + 0.001  # 2 mm clearance, then the wall
    assert obs[FLOOR, :, 2].min() > -0.001
    assert m["contact_force"][WALL, -1] > 1.0 and m["contact_force"][FLOOR, -1] > 1.0


def test_physics_fault_keeps_the_state_and_ends_the_episode(results):
    m = results["metrics"]
    assert m["nan_resets"][FAULT_ROW, 0] == 1 and results["done"][FAULT_ROW, 0] == 1
    assert np.isfinite(results["obs"][FAULT_ROW]).all() and results["reward"][FAULT_ROW, 0] == 0
    assert all(np.isfinite(v[FAULT_ROW]).all() for v in m.values())
    others = [i for i in range(len(ROWS)) if i != FAULT_ROW]
    assert m["nan_resets"][others].sum() == 0


def test_symmetry_set_is_the_cube_group():
    from envs.velocity_task import cube_symmetries

    ours = {tuple(m.round().astype(int).ravel()) for m in cube_symmetries()}
    theirs = {tuple(m.round().astype(int).ravel()) for m in _cube_group()}
    assert ours == theirs and len(ours) == 24
    assert all(np.allclose(m @ m.T, np.eye(3)) for m in cube_symmetries())
