"""The gear task: protocol, the hidden shaft, the expert, the keyed fit, the press fit, the reward.

One compiled batch of scripted episodes (tests/insertion_helpers.py) serves every test here.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from insertion_helpers import Case, run_cases, wrap, yaw_of

import envs
from envs.gear_insertion import GOAL_HEIGHT, STALL_HEIGHT

NAME = "gear_insertion"
N_STEPS = 50  # 2.5 s, the training episode length
CASES = {
    "expert": [Case()] * 6,
    "no_press": [Case(press=0.0)] * 2,  # the target never goes below the seat
    "yaw_90": [Case(yaw_offset=math.pi / 2)],  # the flats the wrong way round
    "yaw_6": [Case(yaw_offset=math.radians(6.0))],  # beyond what the wrist's compliance turns into the play
    "yaw_10": [Case(yaw_offset=math.radians(-10.0))],
    "yaw_180": [Case(yaw_offset=math.pi)],  # the shaft looks the same: fits
    "off_axis": [Case(xy_offset=(0.0015, 0.0))],  # 1.5 mm off the shaft's axis
    "random": [Case(random=True)] * 4,
}


# The module's fixtures are built once: all its tests run on one xdist worker.
pytestmark = pytest.mark.xdist_group("gear_insertion")


@pytest.fixture(scope="module")
def env():
    return envs.make(NAME)


@pytest.fixture(scope="module")
def batch(env):
    """{group: per-episode arrays} from one jitted, vmapped run of every case."""
    expert = envs.make_expert(NAME, env)
    cases = [c for group in CASES.values() for c in group]
    out = run_cases(env, expert, cases, N_STEPS)
    groups, start = {}, 0
    for name, group in CASES.items():
        groups[name] = {k: v[start:start + len(group)] for k, v in out.items()}
        start += len(group)
    return groups


def test_registered_with_the_peg_conventions(env, batch):
    assert NAME in envs.names()
    peg = envs.make("peg_insertion")
    assert env.action_size == peg.action_size == 7
    assert env.observation_size == peg.observation_size
    b = batch["expert"]
    assert b["obs0"].shape == b["obs_final"].shape == (6, env.observation_size)
    assert b["obs0"].dtype == np.float32
    for key in ["start_pos", "start_quat", "goal_pos", "goal_quat", "goal_estimate_pos", "goal_estimate_quat",
                "frame_quat", "wrench"]:
        assert f"info0_{key}" in b
    for key in ["success", "distance", "contact_force", "nan_resets"]:
        assert b[key].shape == (6, N_STEPS)


def test_hidden_shaft_and_the_goal_a_prior_is_given(env, batch):
    c = env.config
    info = {k: np.concatenate([g[k] for g in batch.values()]) for k in batch["expert"] if k.startswith("info0_")}
    goal, est = info["info0_goal_pos"], info["info0_goal_estimate_pos"]
    error = np.linalg.norm(est[:, :2] - goal[:, :2], axis=-1)
    assert error.max() <= c.estimate_xy_error + 1e-6 and error.min() > 0
    np.testing.assert_allclose(goal[:, 2], GOAL_HEIGHT, atol=1e-7)
    # The prior aims press_depth below the estimated seat: a target at the seat would not push.
    np.testing.assert_allclose(est[:, 2] - goal[:, 2], -c.press_depth, atol=1e-6)
    # Two admissible yaws: the goal is the one nearest the start, and it is the shaft's up to 180 degrees.
    shaft_yaw = yaw_of(np.concatenate([g["mocap_quat"] for g in batch.values()]))
    goal_yaw, start_yaw = yaw_of(info["info0_goal_quat"]), yaw_of(info["info0_start_quat"])
    assert np.all(np.abs(wrap(goal_yaw - start_yaw)) <= math.pi / 2 + 1e-5)
    np.testing.assert_allclose(np.abs(np.sin(goal_yaw - shaft_yaw)), 0.0, atol=1e-5)


def test_random_actions_stay_finite(batch):
    b = batch["random"]
    assert b["obs_finite"].all()
    assert b["nan_resets"].sum() == 0 and b["done"].sum() == 0
    assert np.isfinite(b["qpos"]).all()
    assert b["success"].sum() == 0


def test_expert_seats_the_gear(batch):
    b = batch["expert"]
    assert b["success"][:, -1].min() == 1.0
    assert np.abs(b["dz"][:, -1]).max() < 5e-4
    assert b["contact_force"][:, -1].min() > 2.0  # pressed home onto the shaft's end


def test_press_fit_needs_a_firm_push(env, batch):
    """Driven to the seated pose but not below it, the gear stops on the press-fit bumps."""
    b = batch["no_press"]
    assert b["success"].sum() == 0
    np.testing.assert_allclose(b["dz"][:, -1], STALL_HEIGHT, atol=1e-3)
    assert np.all(b["dz"][:, -1] > env.config.success_tolerance)


def test_only_admissible_yaws_fit(batch):
    # Turned 90 or 10 degrees off, the gear sits on the shaft's end (its lower face on it: dz = 13 mm);
    # 6 degrees off, it does not seat either (it stays on the end, or jams on the way down).
    for group in ["yaw_90", "yaw_10", "yaw_6"]:
        assert batch[group]["success"].sum() == 0, group
    for group in ["yaw_90", "yaw_10"]:
        assert batch[group]["dz"][:, -1].min() > 0.012, group
    # Turned 180 degrees, it fits as well as the expert's.
    assert batch["yaw_180"]["success"][:, -1].min() == 1.0


def test_contacts_are_stiff_enough_to_block_a_misaligned_gear(batch):
    """Pushed down (about 10 N) 1.5 mm off the shaft's axis, the gear rests on the shaft's end."""
    b = batch["off_axis"]
    assert b["success"].sum() == 0
    assert b["dz"].min() > 0.012, f"gear sank to {b['dz'].min() * 1e3:.2f} mm above the seat"
    assert b["contact_force"][:, -1].min() > 5.0


def test_reward_terms_match_their_formulas(env, batch):
    c = env.config
    for b in batch.values():
        np.testing.assert_array_equal(b["success"], (b["distance"] <= c.success_tolerance).astype(np.float32))
        np.testing.assert_array_equal(b["reward"], b["success"])  # sparse: the indicator alone
    dense = envs.make(NAME, dense_reward=True)
    terms = dense.reward_terms(jnp.array(0.02), jnp.array(0.0))
    assert set(terms) == {"success", "distance"}
    np.testing.assert_allclose(float(terms["distance"]), -c.distance_reward_scale * 2.0, rtol=1e-6)
    assert set(env.reward_terms(jnp.array(0.0), jnp.array(1.0))) == {"success"}
