"""Shared by the velocity-controlled insertion tests (box, cube, LRot) and tests/test_envs.py: one compiled
batch of episodes per task.

MJX compiles slowly on a CPU, so each task runs a single jitted, vmapped rollout whose rows are expert
episodes, random policies, a faulty env, hand-built constant-action probes (the task's `_probes`) and the
first expert episode again (its key repeated); the task's physics tests and the conformance checks read
its rows. `batch(name)` is cached per process: the modules that read a task's batch share its xdist
group, so one worker compiles it once.
"""

from __future__ import annotations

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
from envs.box_insertion_2d import GOAL_HEIGHT as BOX_GOAL_HEIGHT
from envs.cube_insertion_3d import GOAL_HEIGHT as CUBE_GOAL_HEIGHT
from envs.lrot import PUSH_DISTANCE, SEATED_HEIGHT
from rlfd import compile_cache

EXPERT, RANDOM, CONSTANT, FAULT = 0, 1, 2, 3
TASKS = ("box_insertion_2d", "cube_insertion_3d", "lrot")
N_STEPS = {"box_insertion_2d": 160, "cube_insertion_3d": 200, "lrot": 230}
# The hand-built probes of each task, after its expert, random and fault rows (built in `_probes`).
PROBES = {
    "box_insertion_2d": ("table", "wall", "floor"),
    "cube_insertion_3d": ("table", "wall", "floor"),
    "lrot": ("twist_at_opening", "lift_locked", "push", "on_roof"),
}
N_EXPERT = {"box_insertion_2d": 6, "cube_insertion_3d": 6, "lrot": 5}
N_RANDOM = {"box_insertion_2d": 6, "cube_insertion_3d": 6, "lrot": 4}


def layout(name: str) -> tuple[list[int], dict]:
    """(mode of each row, {row name: index, or indices for "expert" and "random"}) of the task's batch."""
    modes = [EXPERT] * N_EXPERT[name] + [RANDOM] * N_RANDOM[name] + [FAULT] + [CONSTANT] * len(PROBES[name])
    rows = {
        "expert": np.arange(N_EXPERT[name]),
        "random": N_EXPERT[name] + np.arange(N_RANDOM[name]),
        "fault": N_EXPERT[name] + N_RANDOM[name],
    }
    rows.update({p: rows["fault"] + 1 + i for i, p in enumerate(PROBES[name])})
    rows["repeat"] = len(modes)  # the first expert episode again: the same key
    return modes + [EXPERT], rows


def rollout(env, expert, keys, qpos, use_qpos, mode, action, n_steps):
    """Batched episodes; each row: its own mode, optional start joint positions and constant action.
    Returns the start and final states and per-step (obs, reward, done, metrics, info["phase"] or 0)."""
    limit = env.action_limit

    def start(key, q, use, md):
        k_exp, k_act = jax.random.split(jax.random.fold_in(key, 1))
        s = env.reset(key)
        s = jax.tree.map(lambda a, b: jnp.where(use, a, b), env.with_qpos(s, q), s)
        s = s.replace(data=s.data.replace(qvel=jnp.where(md == FAULT, jnp.nan, s.data.qvel)))
        return s, expert.init(k_exp), k_act

    def body(carry, t):
        (s, es), (k_act, md, const) = carry
        es, a_expert = expert.act(es, s)
        a_random = jax.random.uniform(jax.random.fold_in(k_act, t), (6,), minval=-1.5, maxval=1.5) * limit
        a = jnp.where(md == EXPERT, a_expert, jnp.where(md == RANDOM, a_random, const))
        s = env.step(s, a)
        out = (s.obs, s.reward, s.done, s.metrics, s.info.get("phase", jnp.zeros((), jnp.int32)))
        return ((s, es), (k_act, md, const)), out

    first, expert_state, k_act = jax.vmap(start)(keys, qpos, use_qpos, mode)
    steps = jnp.broadcast_to(jnp.arange(n_steps), (len(keys), n_steps))
    ((last, _), _), trace = scan_rows(body, ((first, expert_state), (k_act, mode, action)), steps)
    return first, last, trace


@functools.cache
def env(name: str):
    return envs.make(name)


@functools.cache
def starts(name: str):
    """256 fresh episodes (keys, states); each batch row but the repeat is one of the first of them."""
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    return keys, jax.device_get(jax.jit(jax.vmap(env(name).reset))(keys))


def task_fixtures(name: str):
    """A task module's module-scoped `env` and `results` (its `batch`) fixtures: bind them to those names."""
    return (
        pytest.fixture(scope="module", name="env")(lambda: env(name)),
        pytest.fixture(scope="module", name="results")(lambda: batch(name)),
    )


def _probes(name: str, info: dict, rows: dict) -> dict:
    """{row: (start qpos, constant action)} of the task's hand-built probes, from the rows' reset info."""
    hole_pos, hole_quat = np.asarray(info["hole_pos"]), np.asarray(info["hole_quat"])

    def at(row, p_hole, yaw=0.0):  # a hole-frame position (and yaw about the hole's z): the body's qpos
        hole = jaxlie.SO3(hole_quat[row])
        pos = hole_pos[row] + np.asarray(hole.apply(jnp.asarray(p_hole, jnp.float32)))
        return np.concatenate([pos, np.asarray((hole @ jaxlie.SO3.from_z_radians(yaw)).wxyz)])

    down, sideways = [0, 0, -0.1, 0, 0, 0], [0.1, 0, 0, 0, 0, 0]  # full speed
    if name == "box_insertion_2d":  # qpos: x, z, angle about y
        x = hole_pos[:, 0]
        return {
            "table": ([x[rows["table"]] + 0.06, 0.03, 0.0], down),  # over the table next to the hole
            "wall": ([x[rows["wall"]], BOX_GOAL_HEIGHT, 0.0], sideways),  # seated, into the hole's wall
            "floor": ([x[rows["floor"]], BOX_GOAL_HEIGHT, 0.0], down),
        }  # seated, into the hole's bottom
    if name == "cube_insertion_3d":  # aligned with the hole
        return {
            "table": (at(rows["table"], [0.06, 0.04, 0.03]), down),  # over the plate
            "wall": (at(rows["wall"], [0, 0, CUBE_GOAL_HEIGHT]), sideways),  # seated; 2 mm clearance
            "floor": (at(rows["floor"], [0, 0, CUBE_GOAL_HEIGHT]), down),
        }  # seated
    # LRot: positions relative to the insertion point on the plate.
    pointing = -math.pi / 2
    return {
        # Seated under the opening, pointing -y, told to turn +z at full speed: the channel blocks it.
        "twist_at_opening": (at(rows["twist_at_opening"], [0, 0, SEATED_HEIGHT], pointing), [0, 0, 0, 0, 0, 1.5]),
        # At the goal, turned: pulled straight up at full speed, layer 2 holds it.
        "lift_locked": (at(rows["lift_locked"], [0, PUSH_DISTANCE, SEATED_HEIGHT]), [0, 0, 0.1, 0, 0, 0]),
        # Seated under the opening, pushed along +y at full speed: slides until the shaft meets the slot's end.
        "push": (at(rows["push"], [0, 0, SEATED_HEIGHT], pointing), [0, 0.1, 0, 0, 0, 0]),
        # Over layer 2 beside the opening, pushed down at full speed.
        "on_roof": (at(rows["on_roof"], [0.05, 0.05, 0.02], pointing), down),
    }


@functools.cache
def batch(name: str) -> dict:
    """The task's batch, as numpy: "first" and "last" states, per-step "obs", "reward", "done", "metrics"
    and "phase" ([rows, steps, ...]), the "modes" and "rows" of `layout`, and the "keys" of its episodes."""
    task = env(name)
    modes, rows = layout(name)
    n = len(modes)
    all_keys, all_starts = starts(name)
    keys = np.asarray(all_keys[:n]).copy()
    keys[rows["repeat"]] = keys[rows["expert"][0]]
    info = jax.tree.map(lambda v: v[:n], all_starts.info)
    nq = all_starts.data.qpos.shape[-1]
    qpos = np.zeros((n, nq), np.float32)
    if nq == 7:  # a free joint: the unused rows' quaternion must still be a rotation
        qpos[:, 3] = 1.0
    action = np.zeros((n, 6), np.float32)
    use = np.zeros(n, bool)
    for row, (q, a) in _probes(name, info, rows).items():
        qpos[rows[row]], action[rows[row]], use[rows[row]] = q, a, True
    run = compile_cache.jit_for(
        task,
        lambda *a: rollout(task, envs.make_expert(name, task), *a, n_steps=N_STEPS[name]),
        options=batch_options(name),
    )
    first, last, trace = jax.device_get(
        run(jnp.asarray(keys), jnp.asarray(qpos), jnp.asarray(use), jnp.asarray(modes), jnp.asarray(action))
    )
    return {
        "first": first,
        "last": last,
        "obs": trace[0],
        "reward": trace[1],
        "done": trace[2],
        "metrics": trace[3],
        "phase": trace[4],
        "modes": np.array(modes),
        "rows": rows,
        "keys": keys,
    }


# ------------------------------------------------------------- checks that the tasks share
def check_absorbing_reward(results: dict) -> None:
    """Expert and random episodes: at the goal the reward is the absorbing 3 and the episode ends there;
    elsewhere it is the sum of the seed-002 terms, never positive."""
    rows = np.concatenate([results["rows"]["expert"], results["rows"]["random"]])
    m = {k: v[rows] for k, v in results["metrics"].items()}
    reward = results["reward"][rows]
    at_goal = m["success"] == 1
    assert at_goal.any() and (~at_goal).any()
    np.testing.assert_allclose(reward[at_goal], 3.0)
    total = m["reward_pos"] + m["reward_rot"] + m["reward_joint"]
    np.testing.assert_allclose(reward[~at_goal], total[~at_goal], rtol=1e-5, atol=1e-5)
    assert (reward[~at_goal] <= 0).all()
    np.testing.assert_array_equal(results["done"][rows], m["success"])


def check_stiff_contacts(results: dict, goal_height: float) -> None:
    """The table, wall and floor probes: pushed at full speed (5 N), the body holds on each surface."""
    obs, m, rows = results["obs"], results["metrics"], results["rows"]
    # Over the table (or plate), pushed down: the aligned body's bottom face rests on the surface at z = 0.
    bottom = obs[rows["table"], :, 2] + goal_height - 0.02
    assert bottom.min() > -0.001, f"the body sank {bottom.min() * 1e3:.2f} mm into the table"
    # Seated, pushed into the wall (2 mm clearance) or into the hole's bottom.
    assert obs[rows["wall"], :, 0].max() < 0.002 + 0.001
    assert obs[rows["floor"], :, 2].min() > -0.001
    assert min(m["contact_force"][rows[p], -1] for p in ("table", "wall", "floor")) > 1.0


def check_fault_row(results: dict) -> None:
    """The env whose velocities were made NaN keeps its last good state, ends its episode with no reward
    and reports the fault; the healthy rows of the same batch are untouched by it."""
    m, row = results["metrics"], results["rows"]["fault"]
    assert m["nan_resets"][row, 0] == 1 and results["done"][row, 0] == 1
    assert np.isfinite(results["obs"][row]).all() and results["reward"][row, 0] == 0
    assert all(np.isfinite(v[row]).all() for v in m.values())
    others = [i for i in range(len(results["modes"])) if i != row]
    assert m["nan_resets"][others].sum() == 0
