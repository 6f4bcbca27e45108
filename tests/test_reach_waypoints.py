"""The goal-conditioned reach through two waypoints: its reward is the goal indicator in its goal space,
reaching waypoint 2 without passing waypoint 1 earns nothing, a fault is caught, and its demonstrations end
at the goal. The rows come from tests/goal_helpers.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from goal_helpers import NAME, ROWS, batch

import envs

pytestmark = pytest.mark.xdist_group(NAME)  # with test_envs.py's checks of the task: one worker builds its batch


@pytest.fixture(scope="module")
def env():
    return envs.make(NAME)


def test_every_reward_is_the_goal_indicator_of_the_step_reached(env):
    """r = 1[‖ψ(s') − ψ(g)‖ < ε], ψ(g) the observation's last four entries: what relabelling recomputes."""
    b = batch()
    goal = b["obs"][..., -env.goal_size :]
    expected = np.asarray(env.goal_reward(jnp.asarray(b["achieved"]), jnp.asarray(goal)))
    np.testing.assert_array_equal(b["reward"], expected)
    np.testing.assert_array_equal(b["metrics"]["success"], b["reward"])
    # The goal is waypoint 2 with waypoint 1 visited, the same all episode long.
    w2 = b["first"].info["waypoints"][:, 1]
    np.testing.assert_allclose(goal[:, 0, :3], w2, atol=0)
    np.testing.assert_allclose(goal[:, :, 3], env.config.progress_scale)
    assert np.all(goal == goal[:, :1])


def test_waypoint_2_without_waypoint_1_earns_nothing():
    b = batch()
    row = ROWS["direct"]
    w2 = b["first"].info["waypoints"][row, 1]
    assert np.linalg.norm(b["last"].data.qpos[row] - w2) < 0.005  # it is at waypoint 2 ...
    assert b["metrics"]["visited"][row, -1] == 0  # ... never passed waypoint 1 (the straight line misses it)
    assert b["reward"][row].sum() == 0
    expert = ROWS["expert"]
    assert np.all(b["metrics"]["visited"][expert, -1] == 1) and np.all(b["reward"][expert, -1] == 1)


def test_a_physics_fault_ends_the_episode_and_keeps_the_last_good_state():
    b = batch()
    row = ROWS["fault"]
    assert b["done"][row, 0] == 1 and b["metrics"]["nan_resets"][row, 0] == 1
    assert np.all(np.isfinite(b["obs"][row, 0]))


def test_the_demonstrations_are_expert_episodes_that_reach_the_goal(env):
    """What DPGfD replays and HinDRL draws its goals from: each step's observation, action, reward and ψ(s')
    of the task's own expert, ending at the goal with waypoint 1 visited."""
    demos = jax.device_get(env.demonstrations(jax.random.PRNGKey(2), 3))
    assert demos["observation"].shape == (3, env.horizon, env.observation_size) and demos["action"].shape == (3, 80, 3)
    goals = demos["achieved_goal"]
    assert np.all(goals[:, 0, 3] == 0) and np.all(goals[:, -1, 3] == env.config.progress_scale)
    np.testing.assert_array_equal(demos["observation"][:, 1:], demos["next_observation"][:, :-1])
    np.testing.assert_array_equal(demos["reward"], env.goal_reward(goals, demos["observation"][..., -env.goal_size :]))
    assert np.all(demos["reward"][:, -1] == 1) and np.all(demos["done"] == 0)
    np.testing.assert_array_equal(env.demonstration_goals(jax.random.PRNGKey(2), 3), goals.reshape(-1, 4))
