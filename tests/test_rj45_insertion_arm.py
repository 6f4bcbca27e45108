"""The RJ-45 plug on the 7-DoF arm as a registered task: the floating plug's socket, estimate and reward,
the expert latching the plug through the arm's joints, the latch, the one-way fit and contacts that block a
misaligned plug, the joint-torque metrics within the motors' limits.

Shapes, jit, determinism, finiteness and the expert's success rate are tests/test_envs.py's, on the batch
of scripted episodes (tests/insertion_helpers.py, compiled with the task's CPU options) read here too.
"""

import numpy as np
import pytest
from insertion_helpers import check_hidden_goal, check_stall_without_press, task_fixtures

import envs
from envs.rj45_insertion import GOAL_HEIGHT, STALL_HEIGHT
from rlfd import compile_cache

NAME = "rj45_insertion_arm"
env, batch = task_fixtures(NAME)
pytestmark = pytest.mark.xdist_group(NAME)


def test_the_socket_and_its_estimate_are_the_floating_plugs(env, batch):
    check_hidden_goal(env, batch, GOAL_HEIGHT)
    floating = envs.default_config("rj45_insertion")
    for field in ("estimate_xy_error", "hole_yaw_range", "press_depth", "success_tolerance", "max_force"):
        assert getattr(env.config, field) == getattr(floating, field), field
    assert env.config.stiffness_pos == 3000.0 and env.config.physics == "mjx"
    assert compile_cache.env_compiler_options(env, "cpu") == {"xla_cpu_use_fusion_emitters": False}


def test_the_expert_latches_the_plug_through_the_arm(batch):
    b = batch["expert"]
    assert b["success"][:, -1].min() == 1.0
    assert np.abs(b["dz"][:, -1]).max() < 5e-4
    # Seated and pushed: K x press_depth (3000 N/m x 10 mm) clipped to max_force, what the floor pushes back.
    assert b["contact_force"][:, -1].min() > 25.0
    np.testing.assert_allclose(b["commanded_force"][:, -1], b["contact_force"][:, -1], rtol=0.1)
    # The seated plug is held by the joints: the shoulder carries the arm, no motor beyond its limit.
    assert b["joint_torque_peak"].max() > 10.0
    assert b["torque_saturation"].max() <= 1.0 + 1e-5
    assert np.all(b["joint_torque_mean"] <= b["joint_torque_peak"] + 1e-6)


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
    b = batch[group]
    assert b["success"].sum() == 0
    assert b["dz"].min() > 0.012, f"the plug sank to {b['dz'].min() * 1e3:.2f} mm above the seat"
    assert b["contact_force"][:, -1].min() > 20.0


def test_random_targets_do_not_seat_the_plug(batch):
    assert batch["random"]["success"][:, -1].sum() == 0
