"""The peg on the 7-DoF arm as a registered task: the floating peg's hole, estimate and reward, the expert
seating the peg through the arm's joints, contacts that block a misaligned peg, the joint-torque metrics
within the motors' limits, and the CPU compile options that make its vmapped step usable.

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
    task_fixtures,
)

import envs
from envs.peg_insertion import GOAL_HEIGHT
from rlfd import compile_cache, config, training
from rlfd.agents.ppo import PPO
from rlfd.agents.sac import SAC

env, batch = task_fixtures("peg_insertion_arm")
pytestmark = pytest.mark.xdist_group("peg_insertion_arm")


def test_the_hole_and_its_estimate_are_the_floating_pegs(env, batch):
    fields = ("estimate_xy_error", "press_depth", "success_tolerance", "max_force", "n_substeps")
    check_arm_task_is_the_floating_one(env, batch, "peg_insertion", GOAL_HEIGHT, fields)


def test_the_expert_seats_the_peg_through_the_arm(batch):
    # Seated and pressed: K x press_depth (3000 N/m x 2 mm), what the hole pushes back with.
    check_arm_expert_seats(batch, min_force=1.5, force_rtol=1e-2)


def test_contacts_block_a_peg_off_the_holes_axis(batch):
    """Aimed 1.5 or 3 mm off the hole's axis, or turned 6 or 10 degrees, the peg rests on the rim, pushed
    down by the spring; turned a quarter it seats (the square peg's symmetry)."""
    for group in ("off_axis", "off_axis_3mm", "yaw_6", "yaw_10"):
        check_arm_blocked(batch, group, min_height=0.02, min_force=10.0)
    assert batch["yaw_90"]["success"][:, -1].min() == 1.0


def test_random_targets_rarely_seat_the_peg(batch):
    assert batch["random"]["success"][:, -1].sum() == 0


def test_the_arm_compiles_with_its_cpu_options_and_runs_on_mjx():
    arm = envs.make("peg_insertion_arm")
    assert compile_cache.env_compiler_options(arm, "cpu") == {"xla_cpu_use_fusion_emitters": False}
    assert compile_cache.env_compiler_options(arm, "gpu") == {}
    assert compile_cache.env_compiler_options(envs.make("peg_insertion"), "cpu") == {}
    # The CPU default backend (MuJoCo C) is the floating tasks'; the arm's controller runs in MJX's step.
    chosen = config.with_default_physics(config.TrainConfig(env="peg_insertion_arm"), "cpu", 1)
    assert "physics=mjx" in chosen.env_config
    assert "physics=c" in config.with_default_physics(config.TrainConfig(env="peg_insertion"), "cpu", 1).env_config
    with pytest.raises(ValueError, match="physics"):
        envs.make("peg_insertion_arm", physics="c")
    # train.py's three programs all take the task's options, beside a GPU's own per program.
    off = {"xla_cpu_use_fusion_emitters": False}
    assert training.program_compiler_options("cpu", False, off) == {name: off for name in training.PROGRAMS}
    assert training.program_compiler_options("cpu", False, {}) == {}
    gpu = training.program_compiler_options("gpu", False, off)
    assert gpu["train_updates"] == off and gpu["evaluate"] == {**training.GPU_COMPILER_OPTIONS["evaluate"], **off}
    # PPO compiles with them; the off-policy learners' own option wins over the task's (their miscompile,
    # performance.md §3.6).
    assert PPO.cpu_compiler_options == {}
    assert {**off, **SAC.cpu_compiler_options} == {"xla_cpu_use_fusion_emitters": True}


def test_a_diverged_solve_is_a_fault(batch):
    check_arm_diverged_solve_is_a_fault(batch)


def test_the_reward_is_success_less_the_joint_load(batch):
    check_arm_reward("peg_insertion_arm", batch)
