"""The 3-D cube insertion task: the 24-fold symmetric goal, the reward's formulas, the randomised starts,
stiff contacts, faults. The physics tests read the task's batch (tests/velocity_helpers.py); its shapes,
determinism and expert are tests/test_envs.py's.
"""

import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from velocity_helpers import check_absorbing_reward, check_fault_row, check_stiff_contacts, starts, task_fixtures

import envs
from envs.cube_insertion_3d import GOAL_HEIGHT

NAME = "cube_insertion_3d"
env, results = task_fixtures(NAME)
pytestmark = pytest.mark.xdist_group(NAME)  # with test_envs.py's checks of the task: one worker builds its batch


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


def test_config_and_sizes_are_seed_002s(env):
    c = envs.default_config(NAME)
    assert (c.horizon, c.beta_pos, c.beta_rot, c.beta_joint, c.absorbing_reward) == (300, 5.0, 10.0, 5.0, 3.0)
    assert env.action_size == 6 and env.observation_size == 18


def test_start_and_hole_are_randomised_within_their_ranges(env):
    c = env.config
    s = starts(NAME)[1]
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
    rots = np.asarray(
        jax.vmap(lambda k: jaxlie.SO3.sample_uniform(k).as_matrix())(jax.random.split(jax.random.PRNGKey(2), 64))
    )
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


def test_reward_is_absorbing_at_the_goal_and_the_sum_of_its_terms_elsewhere(results):
    check_absorbing_reward(results)


def test_contacts_are_stiff(results):
    check_stiff_contacts(results, GOAL_HEIGHT)


def test_physics_fault_keeps_the_state_and_ends_the_episode(results):
    check_fault_row(results)


def test_symmetry_set_is_the_cube_group():
    from envs.velocity_task import cube_symmetries

    ours = {tuple(m.round().astype(int).ravel()) for m in cube_symmetries()}
    theirs = {tuple(m.round().astype(int).ravel()) for m in _cube_group()}
    assert ours == theirs and len(ours) == 24
    assert all(np.allclose(m @ m.T, np.eye(3)) for m in cube_symmetries())
