"""The RJ-45 plug on the 7-DoF arm as a registered task: the floating plug's socket, estimate and reward,
the expert latching the plug through the arm's joints, the latch, the one-way fit and contacts that block a
misaligned plug, the joint-torque metrics within the motors' limits.

Shapes, jit, determinism, finiteness and the expert's success rate are tests/test_envs.py's, on the batch
of scripted episodes (tests/insertion_helpers.py, compiled with the task's CPU options) read here too.
"""

import pytest
from insertion_helpers import (
    check_arm_blocked,
    check_arm_diverged_solve_is_a_fault,
    check_arm_expert_seats,
    check_arm_reward,
    check_arm_task_is_the_floating_one,
    check_stall_without_press,
    task_fixtures,
)

from envs.rj45_insertion import GOAL_HEIGHT, STALL_HEIGHT

NAME = "rj45_insertion_arm"
env, batch = task_fixtures(NAME)
pytestmark = pytest.mark.xdist_group(NAME)


def test_the_socket_and_its_estimate_are_the_floating_plugs(env, batch):
    check_arm_task_is_the_floating_one(
        env,
        batch,
        "rj45_insertion",
        GOAL_HEIGHT,
        ("estimate_xy_error", "hole_yaw_range", "press_depth", "success_tolerance", "max_force"),
    )
    assert env.config.stiffness_pos == 3000.0


def test_the_expert_latches_the_plug_through_the_arm(batch):
    # Seated and pushed: K x press_depth (3000 N/m x 10 mm) clipped to max_force, what the floor pushes back.
    check_arm_expert_seats(batch, min_force=25.0, force_rtol=0.1)


def test_the_latch_stops_a_plug_driven_only_to_the_seat(env, batch):
    check_stall_without_press(env, batch, STALL_HEIGHT)


def test_the_plug_fits_one_way_round_only(env, batch):
    # 90, 10 or 6 degrees off, the plug's tip rests on the socket's face (dz = 14 mm).
    for group in ["yaw_90", "yaw_10", "yaw_6"]:
        assert batch[group]["success"].sum() == 0, group
        assert batch[group]["dz"][:, -1].min() > 0.012, group
    # Turned 180 degrees, the tab lands on the far wall: the plug never seats.
    assert batch["yaw_180"]["success"].sum() == 0
    assert batch["yaw_180"]["dz"][:, -1].min() > 0.01


@pytest.mark.parametrize("group", ["off_axis", "off_axis_3mm"])
def test_contacts_block_a_plug_off_the_sockets_axis(batch, group):
    """Aimed 1.5 or 3 mm off the socket's axis, the plug rests on the socket's face, pushed by the spring."""
    check_arm_blocked(batch, group, min_height=0.012, min_force=20.0)


def test_random_targets_do_not_seat_the_plug(batch):
    assert batch["random"]["success"][:, -1].sum() == 0


def test_a_diverged_solve_is_a_fault(batch):
    check_arm_diverged_solve_is_a_fault(batch)


def test_the_reward_is_success_less_the_joint_load(batch):
    check_arm_reward("rj45_insertion_arm", batch)
