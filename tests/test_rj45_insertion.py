"""The RJ-45 task: the hidden socket, the seated expert, the one-way fit, the latch, the reward. The tests
read the task's batch of scripted episodes (tests/insertion_helpers.py); its conformance is test_envs.py's.
"""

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

from envs.rj45_insertion import GOAL_HEIGHT, STALL_HEIGHT

NAME = "rj45_insertion"
env, batch = task_fixtures(NAME)
pytestmark = pytest.mark.xdist_group(NAME)  # with test_envs.py's checks of the task: one worker builds its batch


def test_expert_latches_the_plug_pushed_onto_the_sockets_floor(batch):
    check_expert_seats(batch)


def test_latch_needs_a_firm_push(env, batch):
    """Driven to the seated pose but not below it, the plug stops with its tab on the latch."""
    check_stall_without_press(env, batch, STALL_HEIGHT)


def test_plug_fits_one_way_round_only(batch):
    # Turned 180 degrees the body goes in but the tab lands on the far wall, 10 mm short of the floor.
    b = batch["yaw_180"]
    assert b["success"].sum() == 0
    np.testing.assert_allclose(b["dz"][:, -1], 0.010, atol=1e-3)
    # 10 degrees off, the plug does not go in at all (its tip on the rim: dz = 14 mm); 6 degrees off, it
    # goes in but jams askew on the latch.
    assert batch["yaw_10"]["success"].sum() == 0
    assert batch["yaw_10"]["dz"][:, -1].min() > 0.012
    assert batch["yaw_6"]["success"].sum() == 0


def test_hidden_socket_and_the_goal_a_prior_is_given(env, batch):
    check_hidden_goal(env, batch, GOAL_HEIGHT)
    # No symmetry: the goal yaw is the socket's own.
    socket_yaw = yaw_of(np.concatenate([g["mocap_quat"] for g in batch.values()]))
    np.testing.assert_allclose(wrap(yaw_of(goal_info(batch)["info0_goal_quat"]) - socket_yaw), 0.0, atol=1e-5)


def test_contacts_are_stiff_enough_to_block_a_misaligned_plug(batch):
    """Pushed down 1.5 mm off the socket's axis, the plug rests on the rim."""
    check_blocked_off_axis(batch)


def test_reward_terms_match_their_formulas(env, batch):
    check_reward_terms(env, NAME, batch)
