"""The peg task: the hidden hole, the seated expert, stiff contacts, the fault guard, the prior.

Shapes, jit, determinism, finiteness and the expert's success are tests/test_envs.py's, on the batch of
scripted episodes (tests/insertion_helpers.py) that the expert and contact tests here read too.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from insertion_helpers import task_fixtures

import envs
from envs.base import scan_rows
from envs.peg_insertion import GOAL_HEIGHT
from rlfd.priors import bases
from rlfd.residual import PoseComposer, ResidualEnv

env, batch = task_fixtures("peg_insertion")
# The module's fixtures are built once, and the task's batch (read by test_envs.py too) once per worker.
pytestmark = pytest.mark.xdist_group("peg_insertion")


@pytest.fixture(scope="module")
def expert(env):
    return envs.make_expert("peg_insertion", env)


def test_hidden_hole(env):
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), 512))
    error = np.linalg.norm(np.asarray(states.info["goal_estimate_pos"] - states.info["goal_pos"]), axis=-1)
    c = env.config
    # The estimate is off by up to its bound, and (almost surely) never exact.
    assert error.max() <= c.estimate_xy_error + 1e-6 and error.min() > 0
    assert error.max() > 0.8 * c.estimate_xy_error  # errors well beyond the 0.5 mm clearance occur
    np.testing.assert_allclose(states.info["goal_pos"][:, 2], GOAL_HEIGHT, atol=1e-7)


def test_estimate_bias_is_the_same_offset_in_every_episodes_hole_frame():
    """A calibration offset moves every episode's estimate by the offset turned into that episode's hole
    frame, and nothing else of the episode (the same key draws the same hole, start and random error)."""
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    bias = (0.0014, -0.0005)
    plain = jax.vmap(envs.make("peg_insertion").reset)(keys)
    biased = jax.vmap(envs.make("peg_insertion", estimate_bias_xy=bias).reset)(keys)
    frame_yaw = 2 * np.arctan2(*np.asarray(plain.info["frame_quat"])[:, [3, 0]].T)  # the estimated frame's
    shift = np.asarray(biased.info["goal_estimate_pos"] - plain.info["goal_estimate_pos"])
    np.testing.assert_allclose(np.linalg.norm(shift[:, :2], axis=-1), np.hypot(*bias), atol=1e-6)
    np.testing.assert_allclose(shift[:, 2], 0.0, atol=1e-7)
    # The estimated frame is the hole's turned by the random yaw error (up to 3 degrees): the offset,
    # seen in it, points the bias's way within that error, in every episode (the holes turn +-45 degrees).
    seen = np.angle(np.exp(1j * (np.arctan2(shift[:, 1], shift[:, 0]) - frame_yaw - np.arctan2(bias[1], bias[0]))))
    assert np.abs(seen).max() <= envs.make("peg_insertion").config.estimate_yaw_error + 1e-4
    assert np.ptp(frame_yaw) > 1.0
    np.testing.assert_array_equal(biased.info["goal_pos"], plain.info["goal_pos"])
    np.testing.assert_array_equal(biased.obs.shape, plain.obs.shape)
    with pytest.raises(ValueError, match="estimate_bias_xy"):
        envs.make("peg_insertion", estimate_bias_xy=(0.2, 0.0))


def test_expert_seats_the_peg(batch):
    b = batch["expert"]
    assert np.abs(b["dz"][:, -1]).max() < 5e-4
    assert b["contact_force"][:, -1].min() > 0.1  # seated: the peg presses on the bottom of the hole
    # At rest the controller's push (its gravity compensation left out) is what the hole pushes back with:
    # the gentleness metrics measure the same force from both sides.
    np.testing.assert_allclose(b["commanded_force"][:, -1], b["contact_force"][:, -1], rtol=1e-3)


def test_contacts_are_stiff_enough_to_block_a_misaligned_peg(batch):
    """A peg pushed down 3 mm off the hole's axis must rest on the rim, not sink in."""
    b = batch["off_axis_3mm"]
    # Centre of the peg's bottom face; it sits a little low because the peg tilts on the rim's edge.
    peg_bottom = b["qpos"][..., 2].min() - 0.03
    assert peg_bottom > -0.001, f"peg sank {peg_bottom * 1e3:.2f} mm past the rim"
    assert b["success"].sum() == 0
    assert b["contact_force"][:, -1].min() > 1.0  # it presses on the rim and the wrench shows it


def test_physics_fault_resets_only_that_env(env):
    from envs.wrappers import AutoResetEnv, VmapEnv

    batch = VmapEnv(AutoResetEnv(env, episode_length=50))
    states = batch.reset(jax.random.split(jax.random.PRNGKey(5), 4))
    bad_qvel = states.data.qvel.at[1, 0].set(jnp.nan)  # env 1 blows up during this step
    states = states.replace(data=states.data.replace(qvel=bad_qvel))
    action = jnp.concatenate([states.info["start_pos"], states.info["start_quat"]], axis=-1)
    out = jax.jit(batch.step)(states, action)
    np.testing.assert_array_equal(out.done, [0, 1, 0, 0])
    np.testing.assert_array_equal(out.metrics["nan_resets"], [0, 1, 0, 0])
    assert bool(jnp.all(jnp.isfinite(out.obs))) and bool(jnp.all(jnp.isfinite(out.reward)))
    # Env 1 starts a fresh episode; the others carry on untouched by its fault.
    assert bool(jnp.all(jnp.isfinite(out.data.qpos))) and bool(jnp.all(jnp.isfinite(out.data.qvel)))
    np.testing.assert_array_equal(out.info["steps"], [1, 0, 1, 1])
    clean = jax.jit(batch.step)(states.replace(data=states.data.replace(qvel=jnp.zeros_like(bad_qvel))), action)
    np.testing.assert_array_equal(out.data.qpos[jnp.array([0, 2, 3])], clean.data.qpos[jnp.array([0, 2, 3])])


def test_dmp_prior_alone_often_fails_and_zero_residual_is_the_prior(env, expert):
    prior, demo = bases.fit_dmp_prior(env, expert, jax.random.PRNGKey(12345), demo_duration=2.2)
    assert demo["success"] == 1.0
    residual_env = ResidualEnv(env, prior, PoseComposer("full_pose"))
    keys = jax.random.split(jax.random.PRNGKey(6), 64)

    def episodes(keys):
        s, _ = scan_rows(
            lambda s, _: (residual_env.step(s, jnp.zeros(6)), None), jax.vmap(residual_env.reset)(keys), length=60
        )
        return s.metrics["success"], s.info["applied_base_action"][:, :3] - s.info["goal_estimate_pos"]

    success, base_end = jax.jit(episodes)(keys)
    # The DMP converges laterally on the *estimated* goal (and presses a little below the seat, as the
    # demonstration, which stopped on the hole's bottom, taught it) ...
    assert float(jnp.abs(base_end[:, :2]).max()) < 5e-4
    assert float(jnp.abs(base_end[:, 2]).max()) < 4e-3
    # ... which is off by more than the clearance often enough that it fails a good share of episodes.
    assert 0.2 <= float(success.mean()) <= 0.6


_LARGE_BATCH = """
from rlfd.cli import set_xla_cpu_flags
set_xla_cpu_flags()  # what train.py does before JAX starts
import jax, envs
from envs.base import mjx
env = envs.make("peg_insertion")
data = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 4096)).data
step = jax.jit(jax.vmap(mjx.step, in_axes=(None, 0)))
for _ in range(4):
    data = jax.block_until_ready(step(env.mjx_model, data))
print("stepped")
"""


def test_a_4096_env_cpu_batch_steps_without_hanging():
    """Regression: with XLA's CPU scheduler as it comes, about half of such runs parked every thread and
    never returned; the command line turns that scheduler off (rlfd.cli.set_xla_cpu_flags).
    Run with the optimised XLA a user gets, not the suite's unoptimised one."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", _LARGE_BATCH], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "stepped" in out.stdout, out.stderr[-2000:]
