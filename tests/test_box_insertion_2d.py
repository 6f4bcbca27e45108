"""The 2-D box insertion task: the y-lock, the reward's formulas, the randomised starts, stiff contacts, faults.

Every physics test reads the task's batch of episodes (tests/velocity_helpers.py), which tests/test_envs.py
checks for shapes, determinism, finiteness and the expert's success.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from velocity_helpers import check_absorbing_reward, check_fault_row, check_stiff_contacts, starts, task_fixtures

import envs
from envs.box_insertion_2d import GOAL_HEIGHT

NAME = "box_insertion_2d"
env, results = task_fixtures(NAME)
pytestmark = pytest.mark.xdist_group(NAME)  # with test_envs.py's checks of the task: one worker builds its batch


def test_start_and_hole_are_randomised_within_their_ranges(env):
    c = env.config
    s = starts(NAME)[1]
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


def test_y_is_locked(results):
    """Random actions command y, x- and z-rotation velocities too; the box never leaves the x-z plane."""
    rows = np.concatenate([results["rows"]["random"], results["rows"]["expert"]])
    obs = results["obs"][rows]
    assert np.abs(obs[..., 0]).max() > 0.01  # it does move in x ...
    np.testing.assert_array_equal(obs[..., 1], 0.0)  # ... never in y
    rot = obs[..., 3:12].reshape(*obs.shape[:2], 3, 3)
    np.testing.assert_allclose(rot[..., 1, :], np.broadcast_to([0, 1, 0], rot[..., 1, :].shape), atol=1e-6)
    np.testing.assert_allclose(rot[..., :, 1], np.broadcast_to([0, 1, 0], rot[..., :, 1].shape), atol=1e-6)
    np.testing.assert_array_equal(obs[..., [13, 15, 17]], 0.0)  # v_y, omega_x, omega_z


def test_reward_is_absorbing_at_the_goal_and_the_sum_of_its_terms_elsewhere(results):
    check_absorbing_reward(results)


def _funnel(e, u=10.0, v=1.0, alpha=1e-4):
    return u * e**2 + v * math.log(e**2 + alpha) - v * math.log(alpha)


@pytest.mark.parametrize(
    "angle, nearest",
    [(0.3, 0.0), (math.radians(80), math.pi / 2), (math.radians(-50), -math.pi / 2), (math.radians(-170), -math.pi)],
)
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
    check_stiff_contacts(results, GOAL_HEIGHT)
    # Pushed down onto the table beside the hole, it stays where it was put.
    assert abs(results["obs"][results["rows"]["table"], -1, 0] - 0.06) < 0.002


def test_physics_fault_keeps_the_state_and_ends_the_episode(results):
    check_fault_row(results)


def test_config_and_sizes_are_seed_002s(env):
    c = envs.default_config(NAME)
    assert (c.horizon, c.beta_pos, c.beta_rot, c.beta_joint, c.absorbing_reward) == (200, 5.0, 10.0, 5.0, 3.0)
    assert env.action_size == 6 and env.observation_size == 18
