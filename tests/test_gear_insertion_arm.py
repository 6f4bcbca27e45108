"""The gear on the 7-DoF arm as a registered task: the floating gear's shaft, estimate and reward, the expert
pressing the gear home through the arm's joints, the press fit, the keyed fit and contacts that block a
misaligned gear, the joint-torque metrics within the motors' limits.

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

from envs.gear_insertion import GOAL_HEIGHT, STALL_HEIGHT

NAME = "gear_insertion_arm"
env, batch = task_fixtures(NAME)
pytestmark = pytest.mark.xdist_group(NAME)


def test_the_shaft_and_its_estimate_are_the_floating_gears(env, batch):
    check_arm_task_is_the_floating_one(
        env,
        batch,
        "gear_insertion",
        GOAL_HEIGHT,
        ("estimate_xy_error", "hole_yaw_range", "press_depth", "success_tolerance", "max_force"),
    )
    assert env.config.stiffness_pos == 3000.0


def test_the_expert_presses_the_gear_home_through_the_arm(batch):
    # Seated and pressed: K x press_depth (3000 N/m x 12 mm) clipped to max_force, what the shaft pushes back.
    check_arm_expert_seats(batch, min_force=25.0, force_rtol=0.1)


def test_the_press_fit_stops_a_gear_driven_only_to_the_seat(env, batch):
    check_stall_without_press(env, batch, STALL_HEIGHT)


def test_only_admissible_yaws_fit(batch):
    # Turned 90, 10 or 6 degrees off, the gear sits on the shaft's end (its lower face on it: dz = 13 mm).
    for group in ["yaw_90", "yaw_10", "yaw_6"]:
        assert batch[group]["success"].sum() == 0, group
        assert batch[group]["dz"][:, -1].min() > 0.012, group
    # Turned 180 degrees, it fits as the expert's does.
    assert batch["yaw_180"]["success"][:, -1].min() == 1.0


@pytest.mark.parametrize("group", ["off_axis", "off_axis_3mm"])
def test_contacts_block_a_gear_off_the_shafts_axis(batch, group):
    """Aimed 1.5 or 3 mm off the shaft's axis, the gear rests on the shaft's end, pushed down by the spring."""
    check_arm_blocked(batch, group, min_height=0.012, min_force=20.0)


def test_random_targets_do_not_seat_the_gear(batch):
    assert batch["random"]["success"][:, -1].sum() == 0


def test_a_diverged_solve_is_a_fault(batch):
    check_arm_diverged_solve_is_a_fault(batch)


def test_the_reward_is_success_less_the_joint_load(batch):
    check_arm_reward("gear_insertion_arm", batch)
