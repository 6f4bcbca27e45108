"""Shared by the pose-insertion task tests (peg, gear, RJ-45) and tests/test_envs.py: one compiled batch of
scripted episodes per task.

MJX compiles slowly on a CPU, so each task runs a single jitted, vmapped batch in which every episode is
the task's expert with its own perturbation (a yaw offset, a lateral offset, a limited press), or random
targets, or the first expert episode again (its key repeated); the tests then check different episodes
of the same batch. `batch(name)` is cached per process: the modules that read a task's batch share its
xdist group, so one worker compiles it once.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from xla_options import batch_options

import envs
from envs.base import scan_rows
from rlfd import compile_cache


@dataclasses.dataclass(frozen=True)
class Case:
    """One episode of the batch: the expert, perturbed, or random targets."""

    random: bool = False  # random target poses instead of the expert's
    yaw_offset: float = 0.0  # rad, turns the expert's target orientation about z
    xy_offset: tuple[float, float] = (0.0, 0.0)  # m, shifts the expert's targets, in the true hole frame
    press: float | None = None  # m: the target never goes further than this below the seat (None: expert's)
    # On the arm: every joint starts at 10 rad/s, which moves the part faster than a solve that has not
    # diverged does (a fault at once); elsewhere the expert's episode as it is.
    kicked: bool = False


def run_cases(
    env, expert, cases: list[Case], n_steps: int, keys: jax.Array, options: dict | None = None
) -> dict[str, np.ndarray]:
    """Runs the cases as one jitted vmapped batch (with the XLA `options`), each from its key; per-step
    arrays have shape (len(cases), n_steps), the metrics flattened in; "first" and "last" are the episodes'
    states."""
    is_random = jnp.array([c.random for c in cases])
    yaw = jnp.array([c.yaw_offset for c in cases], jnp.float32)
    xy = jnp.array([c.xy_offset for c in cases], jnp.float32)
    press = jnp.array([expert.press_depth if c.press is None else c.press for c in cases], jnp.float32)
    on_arm = hasattr(env, "arm_joints")
    kick = jnp.array([10.0 if c.kicked and on_arm else 0.0 for c in cases], jnp.float32)

    def height(s):  # the part's origin: its free joint's z, or on the arm its frame's (qpos are joint angles)
        return env.part_pose(s.data)[0][2] if on_arm else s.data.qpos[2]

    def start(key, kick):
        k_env, k_expert, k_random = jax.random.split(key, 3)
        s0 = env.reset(k_env)
        s0 = s0.replace(data=s0.data.replace(qvel=s0.data.qvel + kick))
        return s0, expert.init(k_expert), k_random

    def body(carry, t):
        (s, es), case = carry
        k_random, hole_quat, is_random, yaw, xy, press = case
        hole_rot = jaxlie.SO3(hole_quat)
        es, a = expert.act(es, s)
        pos = a[:3] + hole_rot.apply(jnp.concatenate([xy, jnp.zeros(1)]))
        pos = pos.at[2].set(jnp.maximum(pos[2], s.info["goal_pos"][2] - press))
        quat = (jaxlie.SO3.from_z_radians(yaw) @ jaxlie.SO3(a[3:7])).wxyz
        ka, kb = jax.random.split(jax.random.fold_in(k_random, t))
        random_pos = s.info["goal_estimate_pos"] + jax.random.uniform(ka, (3,), minval=-0.03, maxval=0.05)
        random_quat = jaxlie.SO3.exp(jax.random.normal(kb, (3,)) * 0.3).wxyz
        action = jnp.where(is_random, jnp.concatenate([random_pos, random_quat]), jnp.concatenate([pos, quat]))
        s = env.step(s, action)
        out = {
            **s.metrics,
            "metrics": s.metrics,
            "obs": s.obs,
            "reward": s.reward,
            "done": s.done,
            "dz": height(s) - s.info["goal_pos"][2],
            "qpos": s.data.qpos,
        }
        return ((s, es), case), out

    def episodes(keys, is_random, yaw, xy, press, kick):
        s0, expert_state, k_random = jax.vmap(start)(keys, kick)
        steps = jnp.broadcast_to(jnp.arange(n_steps), (len(keys), n_steps))
        case = (k_random, s0.data.mocap_quat[:, 0], is_random, yaw, xy, press)
        ((s, _), _), out = scan_rows(body, ((s0, expert_state), case), steps)
        first = {f"info0_{k}": v for k, v in s0.info.items() if k != "rng"}
        first.update(obs0=s0.obs, obs_final=s.obs, mocap_quat=s0.data.mocap_quat[:, 0], first=s0, last=s)
        return {**out, **first}

    # The task's own XLA options on a CPU (the arm's, envs/insertion_arm.py), as train.py compiles it, and
    # `options` beside them (tests/xla_options.py).
    run = compile_cache.jit_for(env, episodes, options=options)
    return jax.device_get(run(keys, is_random, yaw, xy, press, kick))


TASKS = (
    "peg_insertion",
    "gear_insertion",
    "rj45_insertion",
    "peg_insertion_arm",
    "gear_insertion_arm",
    "rj45_insertion_arm",
)
N_STEPS = 50  # 2.5 s, the training episode length
# The arm's batches carry a joint-load cost, so their rewards check that term (check_arm_reward).
ARM_JOINT_LOAD_COST = 0.1
BATCH_OVERRIDES = {name: {"joint_load_cost": ARM_JOINT_LOAD_COST} for name in TASKS if name.endswith("_arm")}
# Every task's batch: the same perturbations of its expert, in groups of episodes.
CASES = {
    "expert": [Case()] * 6,
    "no_press": [Case(press=0.0)] * 2,  # the target never goes below the seat
    "yaw_90": [Case(yaw_offset=math.pi / 2)],  # turned a quarter
    "yaw_6": [Case(yaw_offset=math.radians(6.0))],  # beyond what the wrist's compliance turns into the play
    "yaw_10": [Case(yaw_offset=math.radians(-10.0))],
    "yaw_180": [Case(yaw_offset=math.pi)],  # turned half
    "off_axis": [Case(xy_offset=(0.0015, 0.0))],  # 1.5 mm off the receptacle's axis
    "off_axis_3mm": [Case(xy_offset=(0.003, 0.0))],
    "random": [Case(random=True)] * 4,
    "kicked": [Case(kicked=True)],
    "repeat": [Case()],  # the first expert episode again: its key
}


def task_fixtures(name: str):
    """A task module's module-scoped `env` and `batch` fixtures: bind them to those names."""
    return (
        pytest.fixture(scope="module", name="env")(lambda: envs.make(name)),
        pytest.fixture(scope="module", name="batch")(lambda: batch(name)),
    )


@functools.cache
def batch(name: str) -> dict:
    """{group: per-episode arrays (and "first"/"last" states)} of the task's CASES, from one jitted,
    vmapped run; "keys" holds each group's keys."""
    env = envs.make(name, **BATCH_OVERRIDES.get(name, {}))
    expert = envs.make_expert(name, env)
    cases = [c for group in CASES.values() for c in group]
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(0), len(cases))).copy()
    keys[-1] = keys[0]  # the repeat is the first expert episode
    out = run_cases(env, expert, cases, N_STEPS, jnp.asarray(keys), batch_options(name))
    groups, start = {}, 0
    for group_name, group in CASES.items():
        rows = slice(start, start + len(group))
        groups[group_name] = {**jax.tree.map(lambda v: v[rows], out), "keys": keys[rows]}
        start += len(group)
    return groups


def yaw_of(quat: np.ndarray) -> np.ndarray:
    """Yaw of wxyz quaternions that turn about z only."""
    return 2 * np.arctan2(quat[..., 3], quat[..., 0])


def wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


# ------------------------------------------------------------- checks that gear and RJ-45 share
def goal_info(batch: dict) -> dict:
    """Every episode's reset info (info0_*), over the groups."""
    return {k: np.concatenate([g[k] for g in batch.values()]) for k in batch["expert"] if k.startswith("info0_")}


def check_hidden_goal(env, batch: dict, goal_height: float) -> None:
    """The receptacle is seen through an estimate that is off (within its bound, never exact), and the goal a
    prior is given lies press_depth below the estimated seat: a target at the seat would not push."""
    c = env.config
    info = goal_info(batch)
    goal, est = info["info0_goal_pos"], info["info0_goal_estimate_pos"]
    error = np.linalg.norm(est[:, :2] - goal[:, :2], axis=-1)
    assert error.max() <= c.estimate_xy_error + 1e-6 and error.min() > 0
    np.testing.assert_allclose(goal[:, 2], goal_height, atol=1e-7)
    np.testing.assert_allclose(est[:, 2] - goal[:, 2], -c.press_depth, atol=1e-6)


def check_expert_seats(batch: dict) -> None:
    """The expert's part ends on its seat, pressed onto the receptacle."""
    b = batch["expert"]
    assert np.abs(b["dz"][:, -1]).max() < 5e-4
    assert b["contact_force"][:, -1].min() > 2.0


def check_stall_without_press(env, batch: dict, stall_height: float) -> None:
    """Driven to the seated pose but not below it, the part stops `stall_height` short of the seat."""
    b = batch["no_press"]
    assert b["success"].sum() == 0
    np.testing.assert_allclose(b["dz"][:, -1], stall_height, atol=1e-3)
    assert np.all(b["dz"][:, -1] > env.config.success_tolerance)


def check_blocked_off_axis(batch: dict) -> None:
    """Pushed down (about 10 N) 1.5 mm off the receptacle's axis, the part rests on its end or rim."""
    b = batch["off_axis"]
    assert b["success"].sum() == 0
    assert b["dz"].min() > 0.012, f"the part sank to {b['dz'].min() * 1e3:.2f} mm above the seat"
    assert b["contact_force"][:, -1].min() > 5.0


def check_reward_terms(env, name: str, batch: dict) -> None:
    """Success is the distance within tolerance; the sparse reward is its indicator alone, the dense one
    adds the scaled distance."""
    c = env.config
    for b in batch.values():
        np.testing.assert_array_equal(b["success"], (b["distance"] <= c.success_tolerance).astype(np.float32))
        np.testing.assert_array_equal(b["reward"], b["success"])
    dense = envs.make(name, dense_reward=True)
    terms = dense.reward_terms(jnp.array(0.02), jnp.array(0.0))
    assert set(terms) == {"success", "distance"}
    np.testing.assert_allclose(float(terms["distance"]), -c.distance_reward_scale * 2.0, rtol=1e-6)
    assert set(env.reward_terms(jnp.array(0.0), jnp.array(1.0))) == {"success"}


# ------------------------------------------------------------- checks that the tasks on the arm share
def check_arm_task_is_the_floating_one(env, batch: dict, floating: str, goal_height: float, fields) -> None:
    """The receptacle and its estimate are the floating task's (its config `fields` too), on MJX with the
    arm's CPU compile options."""
    check_hidden_goal(env, batch, goal_height)
    reference = envs.default_config(floating)
    for field in fields:
        assert getattr(env.config, field) == getattr(reference, field), field
    assert env.config.physics == "mjx"
    assert compile_cache.env_compiler_options(env, "cpu") == {"xla_cpu_use_fusion_emitters": False}


def check_arm_expert_seats(batch: dict, min_force: float, force_rtol: float) -> None:
    """The expert seats the part through the arm, pressed with at least `min_force` N, which the commanded
    force matches within `force_rtol`; the shoulder carries the arm and no motor goes beyond its limit."""
    b = batch["expert"]
    assert b["success"][:, -1].min() == 1.0
    assert np.abs(b["dz"][:, -1]).max() < 5e-4
    assert b["contact_force"][:, -1].min() > min_force
    np.testing.assert_allclose(b["commanded_force"][:, -1], b["contact_force"][:, -1], rtol=force_rtol)
    assert b["joint_torque_peak"].max() > 10.0
    assert b["torque_saturation"].max() <= 1.0 + 1e-5
    assert np.all(b["joint_torque_mean"] <= b["joint_torque_peak"] + 1e-6)
    # The contacts load the joints only once the part touches: nothing in free space (the first steps), a
    # torque while it is pressed home (the last step).
    external = b["joint_external_torque_peak"]
    assert external[:, :5].max() < 1e-3 and external[:, -1].min() > 0.05
    assert np.all(b["joint_external_torque_mean"] <= external + 1e-6)


def check_arm_reward(name: str, batch: dict) -> None:
    """The arm's reward is the success indicator minus joint_load_cost times the step's external joint torque
    (a faulty step's is 0); at the default cost of 0 the sparse indicator alone, and a negative cost is
    refused by name."""
    for group, b in batch.items():
        expected = b["success"] - ARM_JOINT_LOAD_COST * b["joint_external_torque_mean"]
        np.testing.assert_allclose(b["reward"], np.where(b["nan_resets"] > 0, 0.0, expected), atol=1e-6, err_msg=group)
    assert batch["expert"]["joint_external_torque_mean"][:, -1].min() > 0  # the term is not zero throughout
    load = {"joint_external_torque_mean": jnp.array(1.5)}
    costly = envs.make(name, joint_load_cost=0.2).reward_terms(jnp.array(0.0), jnp.array(1.0), load)
    assert set(costly) == {"success", "joint_load"}
    np.testing.assert_allclose(float(costly["joint_load"]), -0.3, rtol=1e-6)
    assert set(envs.make(name).reward_terms(jnp.array(0.0), jnp.array(1.0), load)) == {"success"}
    with pytest.raises(ValueError, match="joint_load_cost"):
        envs.make(name, joint_load_cost=-0.1)


def check_arm_diverged_solve_is_a_fault(batch: dict) -> None:
    """The part beyond `max_part_speed` is a fault the step catches: the kicked episode's every step ends its
    episode, keeps the start state and counts in nan_resets, with zero reward and a finite observation;
    no other episode of the batch faults, the turns by 90 and 180 degrees and the random targets
    included."""
    b = batch["kicked"]
    assert b["done"].min() == 1.0 and b["nan_resets"].min() == 1.0 and b["reward"].max() == 0.0
    np.testing.assert_array_equal(b["last"].data.qpos, b["first"].data.qpos)
    assert np.isfinite(b["obs"]).all()
    for group in [g for g in CASES if g != "kicked"]:
        assert batch[group]["nan_resets"].sum() == 0, group


def check_arm_blocked(batch: dict, group: str, min_height: float, min_force: float) -> None:
    """The group's misaligned part never seats: it rests at least `min_height` above the seat, pushed down
    by the spring with at least `min_force` N."""
    b = batch[group]
    assert b["success"].sum() == 0, group
    assert b["dz"].min() > min_height, f"{group}: the part sank to {b['dz'].min() * 1e3:.2f} mm above the seat"
    assert b["contact_force"][:, -1].min() > min_force, group
