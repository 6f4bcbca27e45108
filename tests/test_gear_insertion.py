"""The gear task: the hidden shaft, the seated expert, the keyed fit, the press fit, the reward.

Every test reads the task's one compiled batch of scripted episodes (tests/insertion_helpers.py), which
tests/test_envs.py checks for shapes, jit, determinism, finiteness and the expert's success.
"""

import math

import numpy as np
import pytest
from insertion_helpers import (
    check_blocked_off_axis,
    check_expert_seats,
    check_hidden_goal,
    check_reward_terms,
    check_stall_without_press,
    goal_info,
    task_fixtures,
    wrap,
    yaw_of,
)

from envs.gear_insertion import GOAL_HEIGHT, STALL_HEIGHT

NAME = "gear_insertion"
env, batch = task_fixtures(NAME)
pytestmark = pytest.mark.xdist_group(NAME)  # with test_envs.py's checks of the task: one worker builds its batch


def test_hidden_shaft_and_the_goal_a_prior_is_given(env, batch):
    check_hidden_goal(env, batch, GOAL_HEIGHT)
    # Two admissible yaws: the goal is the one nearest the start, and it is the shaft's up to 180 degrees.
    info = goal_info(batch)
    shaft_yaw = yaw_of(np.concatenate([g["mocap_quat"] for g in batch.values()]))
    goal_yaw, start_yaw = yaw_of(info["info0_goal_quat"]), yaw_of(info["info0_start_quat"])
    assert np.all(np.abs(wrap(goal_yaw - start_yaw)) <= math.pi / 2 + 1e-5)
    np.testing.assert_allclose(np.abs(np.sin(goal_yaw - shaft_yaw)), 0.0, atol=1e-5)


def test_expert_seats_the_gear_pressed_home_onto_the_shafts_end(batch):
    check_expert_seats(batch)


def test_press_fit_needs_a_firm_push(env, batch):
    """Driven to the seated pose but not below it, the gear stops on the press-fit bumps."""
    check_stall_without_press(env, batch, STALL_HEIGHT)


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
    """Pushed down 1.5 mm off the shaft's axis, the gear rests on the shaft's end."""
    check_blocked_off_axis(batch)


def test_reward_terms_match_their_formulas(env, batch):
    check_reward_terms(env, NAME, batch)
