"""Bring near and bring near + orient: the scripted expert picks the object up and holds it at the target
(turned to the target's yaw), the grasp holds while carried, the object rests still when nothing touches
it, every reward is the goal indicator in the task's goal space and a relabelled goal gets the task's own
reward, a fault is caught, and bad config values are refused. The rows come from tests/bring_helpers.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from bring_helpers import ROWS, TASKS, batch

import envs
from envs.bring_near import BringNearConfig

# Each variant's tests join its xdist group (with test_envs.py's checks of it): one worker compiles its batch.
NAMES = [pytest.param(n, marks=pytest.mark.xdist_group(n), id=n) for n in TASKS]


@pytest.fixture(scope="module", params=NAMES)
def name(request):
    return request.param


@pytest.fixture(scope="module")
def env(name):
    return envs.make(name)


def _rows(tree, rows):
    return jax.tree.map(lambda v: np.asarray(v)[rows], tree)


def test_the_expert_picks_the_object_up_and_holds_it_at_the_target(name, env):
    b = batch(name)
    rows = ROWS["expert"]
    success = b["metrics"]["success"][rows]
    assert success[:, -1].mean() >= 0.9, success[:, -1]
    # Held at the end, and held at the goal for the episode's last 10 steps, not only passing through it.
    assert np.all(b["metrics"]["held"][rows, -1] == 1)
    assert success[:, -10:].mean() >= 0.9
    target = b["first"].info["target"][rows]
    assert np.all(np.linalg.norm(b["object"][rows, -1] - target, axis=-1) < env.goal_epsilon)
    if env.config.orient:  # the bar's yaw matches the target's, modulo the bar's half turn
        yaw = b["last"].info["object_yaw"][rows] - b["first"].info["target_yaw"][rows]
        assert np.all(np.abs(np.mod(yaw + np.pi / 2, np.pi) - np.pi / 2) < 0.1)
        assert np.ptp(b["first"].info["target_yaw"][rows]) > 0.5  # the target's yaw is drawn, not fixed


def test_the_grasp_holds_the_object_while_it_is_carried(name):
    """While held, the object moves with the pads: in the hand's frame, its offset from the point midway
    between the pads changes by under 1 mm along the pads' faces (no slip down or sideways over the lift,
    the carry and the hold) and by under 4 mm across them (the soft contacts give as the carry speeds up)."""
    b = batch(name)
    for row in ROWS["expert"]:
        held = b["metrics"]["held"][row] > 0
        assert held.sum() >= 30
        q_left, q_right = b["fingers"][row, :, 0], b["fingers"][row, :, 1]
        c, s = np.cos(b["yaw"][row]), np.sin(b["yaw"][row])
        d = b["object"][row] - b["hand"][row]
        local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], -1)
        local[:, 1] -= (q_right - q_left) / 2  # from the pads' midpoint (the fingers close independently)
        change = np.ptp(local[held], axis=0)
        assert change[0] < 1e-3 and change[2] < 1e-3 and change[1] < 4e-3, change


def test_the_object_rests_still_on_the_table_untouched(name):
    b = batch(name)
    row = ROWS["still"]
    start, path = b["first"].info["object"][row], b["object"][row]
    assert np.abs(path - start).max() < 5e-4  # no drift, no bounce
    assert np.abs(b["last"].data.qvel[row]).max() < 0.05
    assert b["metrics"]["held"][row].sum() == 0 and b["reward"][row].sum() == 0
    assert b["done"][row].sum() == 0
    # The open hand holds its height: the controller cancels its weight.
    assert np.abs(b["hand"][row] - b["first"].info["hand"][row]).max() < 0.005


def test_every_reward_is_the_goal_indicator_of_the_step_reached(name, env):
    """r = 1[‖ψ(s') − ψ(g)‖ < ε], ψ(g) the observation's last goal_size entries: what relabelling recomputes."""
    b = batch(name)
    goal = b["obs"][..., -env.goal_size :]
    expected = np.asarray(env.goal_reward(jnp.asarray(b["achieved"]), jnp.asarray(goal)))
    np.testing.assert_array_equal(b["reward"], expected)
    np.testing.assert_array_equal(b["metrics"]["success"], b["reward"])
    # The goal is the target, held (at the target's yaw), the same all episode long.
    assert np.all(goal == goal[:, :1])
    np.testing.assert_allclose(goal[:, 0, :3], b["first"].info["target"], atol=1e-6)
    np.testing.assert_allclose(goal[:, :, 3], env.config.progress_scale)
    assert b["reward"][ROWS["expert"]].sum() > 0 and b["reward"][ROWS["random"]].sum() == 0


def test_a_relabelled_goal_gets_the_reward_the_task_gives_it(name, env):
    """A goal taken from the episode's own states (HER's future goals, HinDRL's held states): the task
    given that goal (its target moved there) computes the reward the relabeller does,
    goal_reward(ψ(s'), g'), and the observation differs only in its goal entries."""
    b = batch(name)
    rows = ROWS["expert"]
    last = _rows(b["last"], rows)
    held_steps = [np.flatnonzero(b["metrics"]["held"][r] > 0) for r in rows]
    # Per episode: its first held state (far from where it ends: reward 0) and its last (reward 1).
    goals = np.stack([b["achieved"][r, steps[[0, -1]]] for r, steps in zip(rows, held_steps)])  # [rows, 2, g]
    targets = goals[..., :3]
    yaws = np.arctan2(goals[..., 5], goals[..., 4]) / 2 if env.config.orient else np.zeros(goals.shape[:2])

    retarget = jax.jit(jax.vmap(jax.vmap(env.retarget, in_axes=(None, 0, 0))))
    moved = jax.device_get(retarget(last, jnp.asarray(targets), jnp.asarray(yaws)))
    np.testing.assert_allclose(moved.obs[..., -env.goal_size :], goals, atol=1e-6)
    achieved = b["achieved"][rows, -1][:, None]
    np.testing.assert_array_equal(moved.reward, env.goal_reward(jnp.asarray(achieved), jnp.asarray(goals)))
    np.testing.assert_array_equal(moved.reward, np.broadcast_to([0.0, 1.0], moved.reward.shape))
    # Nothing else in the observation depends on the goal: no trace of the old one is left.
    g = env.goal_size
    state_part = moved.obs[..., :-g]
    np.testing.assert_array_equal(state_part, np.broadcast_to(last.obs[:, None, :-g], state_part.shape))


def test_an_object_at_the_target_but_not_held_earns_nothing(name, env):
    """The goal needs the object held: resting exactly at the target position is progress_scale away."""
    b = batch(name)
    row = ROWS["still"]
    state = _rows(b["last"], row)
    obj = state.info["object"]
    moved = jax.jit(env.retarget)(state, jnp.asarray(obj), state.info["object_yaw"])
    assert moved.reward == 0
    assert abs(float(moved.metrics["goal_distance"]) - env.config.progress_scale) < 1e-5


def test_the_bar_and_its_half_turn_are_the_same_goal():
    env = envs.make("bring_near_orient")
    position, held = jnp.array([0.1, 0.0, 0.1]), jnp.ones(())
    a, b = env.encode(position, held, jnp.asarray(0.3)), env.encode(position, held, jnp.asarray(0.3 + np.pi))
    np.testing.assert_allclose(a, b, atol=1e-6)
    off = env.encode(position, held, jnp.asarray(0.3 + 0.2))
    assert not env.goal_reward(a, off)  # 0.2 rad off: outside the goal


def test_a_physics_fault_ends_the_episode_and_keeps_the_observation_finite(name):
    b = batch(name)
    row = ROWS["fault"]
    assert b["done"][row, 0] == 1 and b["metrics"]["nan_resets"][row, 0] == 1
    assert np.all(np.isfinite(b["obs"][row, 0]))


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("horizon", 0, "horizon 0: must be > 0"),
        ("grip_force", -1.0, "grip_force -1: must be > 0"),
        ("object_half_size", (0.02, 0.05, 0.02), "object_half_size (0.02, 0.05, 0.02): the half width"),
        ("target_height", (0.2, 0.1), "target_height (0.2, 0.1): the low end must not be above"),
        ("target_height", (0.01, 0.1), "target_height (0.01, 0.1): both ends must be in [0.05, 0.3]"),
        ("object_range", 0.5, "object_range 0.5: must be in [0, 0.2]"),
        ("progress_scale", 0.01, "progress_scale 0.01: must be above goal_epsilon"),
        ("orient", 1, "orient 1: must be True or False"),
    ],
)
def test_bad_config_values_are_refused_by_name(field, value, message):
    with pytest.raises(ValueError) as e:
        envs.make("bring_near", **{field: value})
    assert message in str(e.value)


def test_the_variants_actions_and_goals():
    """bring_near: [v, grip] (4) and a 4-entry goal; bring_near_orient: [v, ω_z, grip] (5), a 6-entry goal."""
    assert envs.default_config("bring_near") == BringNearConfig()
    assert envs.default_config("bring_near_orient").orient
    plain, orient = envs.make("bring_near"), envs.make("bring_near_orient")
    assert (plain.action_size, plain.goal_size, orient.action_size, orient.goal_size) == (4, 4, 5, 6)
    assert plain.mj_model.nq == 12 and orient.mj_model.nq == 13  # the yaw hinge only where it matters
