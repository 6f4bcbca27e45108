"""Tests for rlfd.dmp against movement_primitives' CartesianDMP and DMP theory."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from rlfd.priors import dmp as D

pr = pytest.importorskip("pytransform3d.rotations")
mp_dmp = pytest.importorskip("movement_primitives.dmp")

ALPHA = 25.0


def make_demo():
    """The oracle's own test demo: 1001 steps over tau = 1, sigmoid profile,
    rotation from 0.25 pi about y to 0.25 pi about z."""
    times = np.linspace(0.0, 1.0, 1001)
    sigmoid = 0.5 * (np.tanh(1.5 * np.pi * (times - 0.5)) + 1.0)
    pos = np.stack([np.full_like(times, 0.6), -0.2 + 0.4 * sigmoid, np.full_like(times, 0.45)], axis=1)
    start_aa = np.array([0.0, 1.0, 0.0, 0.25 * np.pi])
    goal_aa = np.array([0.0, 0.0, 1.0, 0.25 * np.pi])
    quat = np.empty((len(times), 4))
    for i, s in enumerate(sigmoid):
        aa = (1.0 - s) * start_aa + s * goal_aa
        aa[:3] /= np.linalg.norm(aa[:3])
        quat[i] = pr.quaternion_from_axis_angle(aa)
    return times, pos, quat


TIMES, POS, QUAT = make_demo()
EVERY_DT = np.arange(0, 1001, 10)  # demo samples at the rollout's dt = 0.01


def rot_dist(q_a, q_b):
    """Geodesic angle between quaternion arrays (..., 4), in numpy float64."""
    q_a, q_b = np.asarray(q_a, np.float64), np.asarray(q_b, np.float64)
    with jax.enable_x64(True):
        return np.linalg.norm(np.asarray(D._rotvec(jnp.asarray(q_a), jnp.asarray(q_b))), axis=-1)


def oracle_rollout():
    """movement_primitives rollout with its Euler steps (its default RK4
    position step evaluates the forcing term one dt late)."""
    oracle = mp_dmp.CartesianDMP(execution_time=1.0, dt=0.01, n_weights_per_dim=10, int_dt=0.001)
    demo = np.hstack([POS, QUAT])
    oracle.imitate(TIMES, demo, regularization_coefficient=1e-10)
    oracle.configure(start_y=demo[0], goal_y=demo[-1])
    _, traj = oracle.open_loop(step_function="euler", quaternion_step_function="python")
    return traj


# The module's fixtures are built once: all its tests run on one xdist worker.
pytestmark = pytest.mark.xdist_group("dmp")


@pytest.fixture(scope="module")
def oracle_traj():
    return oracle_rollout()


def new_start_goal():
    start_p = POS[0] + np.array([0.1, -0.05, 0.05])
    goal_p = POS[-1] + np.array([-0.1, 0.2, 0.1])
    start_q = (jaxlie.SO3.from_x_radians(0.3) @ jaxlie.SO3(jnp.asarray(QUAT[0]))).wxyz
    goal_q = (jaxlie.SO3.from_rpy_radians(0.2, -0.4, 0.5) @ jaxlie.SO3(jnp.asarray(QUAT[-1]))).wxyz
    # Renormalise in float64: jaxlie ran in float32 here.
    start_q, goal_q = (np.asarray(q, np.float64) for q in (start_q, goal_q))
    return start_p, start_q / np.linalg.norm(start_q), goal_p, goal_q / np.linalg.norm(goal_q)


def reproduce(dtype_x64):
    with jax.enable_x64(dtype_x64):
        dmp = D.fit(TIMES, POS, QUAT)
        states = D.rollout(dmp, POS[0], QUAT[0], POS[-1], QUAT[-1], n_steps=100)
        return (np.asarray(states.position, np.float64), np.asarray(states.quaternion, np.float64))


@pytest.mark.parametrize("x64", [True, False], ids=["float64", "float32"])
def test_reproduces_demo_and_matches_oracle(x64, oracle_traj):
    pos, quat = reproduce(x64)
    assert pos.shape == (101, 3) and quat.shape == (101, 4)

    # Measured: 0.617 mm / 2.602 mrad in both precisions (the oracle's Euler
    # rollout gives the same). The rotation error is mostly Euler error of
    # the 1 ms inner step: inner_dt = 1e-4 gives 1.74 mrad.
    pos_rmse = np.sqrt(np.mean(np.sum((pos - POS[EVERY_DT]) ** 2, axis=1)))
    rot_rmse = np.sqrt(np.mean(rot_dist(quat, QUAT[EVERY_DT]) ** 2))
    assert pos_rmse < 1e-3
    assert rot_rmse < 3e-3

    # Same equations and integrator as the oracle, so the only differences are
    # round-off. Measured: float64 5e-16 m / 2e-14 rad; float32 5.4e-7 m /
    # 2.1e-6 rad (float32 ridge fit: weights up to ~1.5e3, rel. error 4e-5).
    # Checked by mutation (float64): a flipped quaternion product deviates by
    # 0.36 rad, dropping f_rot by 0.88 rad, dropping f_pos by 0.3 m, and
    # evaluating f at the sub-step's start instead of end by 0.9 mm / 3.6 mrad.
    pos_tol, rot_tol = (1e-9, 1e-9) if x64 else (5e-6, 2e-5)
    assert np.abs(pos - oracle_traj[:, :3]).max() < pos_tol
    assert rot_dist(quat, oracle_traj[:, 3:]).max() < rot_tol


def test_forcing_term_matters(oracle_traj):
    """Guards the oracle comparison against being vacuous."""
    dmp = D.fit(TIMES, POS, QUAT)
    flat = dmp.replace(weights_pos=jnp.zeros_like(dmp.weights_pos), weights_rot=jnp.zeros_like(dmp.weights_rot))
    states = D.rollout(flat, POS[0], QUAT[0], POS[-1], QUAT[-1], n_steps=100)
    assert np.abs(np.asarray(states.position) - oracle_traj[:, :3]).max() > 1e-2
    assert rot_dist(states.quaternion, oracle_traj[:, 3:]).max() > 1e-2


@pytest.mark.parametrize("x64", [True, False], ids=["float64", "float32"])
def test_quaternion_stays_unit(x64):
    with jax.enable_x64(x64):
        dmp = D.fit(TIMES, POS, QUAT)
        start_p, start_q, goal_p, goal_q = new_start_goal()
        states = D.rollout(dmp, start_p, start_q, goal_p, goal_q, n_steps=500)
        norm_err = np.abs(np.linalg.norm(np.asarray(states.quaternion, np.float64), axis=-1) - 1)
    # Measured: 2.2e-16 (float64), 1.2e-7 (float32).
    assert norm_err.max() < (1e-14 if x64 else 1e-6)


@pytest.mark.parametrize("x64", [True, False], ids=["float64", "float32"])
def test_new_start_and_goal_reached_at_two_tau(x64):
    with jax.enable_x64(x64):
        dmp = D.fit(TIMES, POS, QUAT)
        start_p, start_q, goal_p, goal_q = new_start_goal()
        states = D.rollout(dmp, start_p, start_q, goal_p, goal_q, n_steps=200)
        final_t = float(states.time[-1])
        final_p = np.asarray(states.position[-1], np.float64)
        final_q = np.asarray(states.quaternion[-1], np.float64)
    assert final_t == pytest.approx(2.0, abs=1e-5)
    # Measured: 1.9e-6 m / 2.36e-4 rad (float64), 3.3e-6 m / 2.34e-4 rad
    # (float32); the residual is the forcing term at z(2 tau) = 1e-4.
    assert np.linalg.norm(final_p - goal_p) < (3e-6 if x64 else 1e-4)
    assert rot_dist(final_q, goal_q) < (3e-4 if x64 else 1e-3)


def test_tau_rescales_time_exactly():
    """Doubling tau, dt and inner_dt gives the same path at half the speed."""
    dmp = D.fit(TIMES, POS, QUAT)
    start_p, start_q, goal_p, goal_q = new_start_goal()
    ref = D.rollout(dmp, start_p, start_q, goal_p, goal_q, n_steps=60)
    slow = D.rollout(dmp, start_p, start_q, goal_p, goal_q, n_steps=60, tau=2.0 * dmp.tau, dt=0.02, inner_dt=0.002)
    np.testing.assert_allclose(slow.position, ref.position, atol=1e-6)
    np.testing.assert_allclose(slow.quaternion, ref.quaternion, atol=1e-6)
    np.testing.assert_allclose(2.0 * slow.velocity, ref.velocity, atol=1e-5)
    np.testing.assert_allclose(slow.time, 2.0 * ref.time, atol=1e-5)


def test_vmap_and_jit_match_unbatched():
    dmp = D.fit(TIMES, POS, QUAT)
    key_p, key_q = jax.random.split(jax.random.PRNGKey(0))
    n = 4
    offsets = 0.1 * jax.random.normal(key_p, (2, n, 3))
    tangents = 0.3 * jax.random.normal(key_q, (2, n, 3))
    start_p, goal_p = POS[0] + offsets[0], POS[-1] + offsets[1]

    def perturb(tangent, q):
        return (jaxlie.SO3.exp(tangent) @ jaxlie.SO3(jnp.asarray(q, jnp.float32))).wxyz

    start_q = jax.vmap(perturb, in_axes=(0, None))(tangents[0], QUAT[0])
    goal_q = jax.vmap(perturb, in_axes=(0, None))(tangents[1], QUAT[-1])

    batched = jax.jit(jax.vmap(lambda sp, sq, gp, gq: D.rollout(dmp, sp, sq, gp, gq, n_steps=50)))
    out = batched(start_p, start_q, goal_p, goal_q)
    assert out.position.shape == (n, 51, 3) and out.quaternion.shape == (n, 51, 4)
    assert out.time.shape == (n, 51)

    # Batched single steps, with the DMP shared (in_axes=None).
    step = jax.jit(jax.vmap(D.step, in_axes=(None, 0, 0, 0)))
    state = jax.vmap(D.initial_state)(start_p, start_q)
    for _ in range(3):
        state = step(dmp, state, goal_p, goal_q)

    for i in range(n):
        single = D.rollout(dmp, start_p[i], start_q[i], goal_p[i], goal_q[i], n_steps=50)
        for name in ("position", "velocity", "quaternion", "angular_velocity", "time"):
            np.testing.assert_allclose(getattr(out, name)[i], getattr(single, name), atol=1e-5, err_msg=name)
        np.testing.assert_allclose(state.position[i], single.position[3], atol=1e-6)
        np.testing.assert_allclose(state.quaternion[i], single.quaternion[3], atol=1e-6)


def test_zero_weights_is_critically_damped_attractor():
    """f = 0 leaves tau^2 e'' + alpha tau e' + alpha beta e = 0 with beta =
    alpha / 4: e(t) = e0 (1 + w t) exp(-w t), w = alpha / (2 tau), for the
    position error and (a single-axis geodesic) for the rotation vector."""
    dmp = D.fit(TIMES, POS, QUAT)
    flat = dmp.replace(weights_pos=jnp.zeros_like(dmp.weights_pos), weights_rot=jnp.zeros_like(dmp.weights_rot))
    start_p, start_q, goal_p, goal_q = new_start_goal()
    tau = 0.7
    states = D.rollout(flat, start_p, start_q, goal_p, goal_q, n_steps=150, tau=tau)

    t = np.asarray(states.time, np.float64)
    w = ALPHA / (2.0 * tau)
    decay = ((1.0 + w * t) * np.exp(-w * t))[:, None]
    err_p0 = start_p - goal_p
    err_r0 = np.asarray(D._rotvec(jnp.asarray(goal_q), jnp.asarray(start_q)), np.float64)
    err_p = np.asarray(states.position, np.float64) - goal_p
    err_r = np.asarray(D._rotvec(jnp.asarray(goal_q), states.quaternion), np.float64)

    # Measured deviation: 0.5 % of |e0| (first-order Euler, w h ~ 0.018).
    # A half-angle rotation error, wrong damping or right-multiplied update
    # each break this by tens of percent.
    np.testing.assert_allclose(err_p, decay * err_p0, atol=1e-2 * np.linalg.norm(err_p0))
    np.testing.assert_allclose(err_r, decay * err_r0, atol=1e-2 * np.linalg.norm(err_r0))
    # Critically damped: no overshoot along the initial error direction.
    # (Threshold: float32 round-off once the error has decayed to ~0.)
    assert np.all(err_p @ err_p0 > -1e-6)
    assert np.all(err_r @ err_r0 > -1e-6)


def test_phase_and_basis_layout():
    dmp = D.fit(TIMES, POS, QUAT, n_basis=10)
    assert dmp.weights_pos.shape == (10, 3) and dmp.weights_rot.shape == (10, 3)
    assert float(dmp.tau) == pytest.approx(1.0)
    assert float(D.phase(dmp, 0.0)) == pytest.approx(1.0)
    assert float(D.phase(dmp, dmp.tau)) == pytest.approx(0.01, rel=1e-5)
    assert float(D.phase(dmp, 1.0, tau=2.0)) == pytest.approx(0.1, rel=1e-5)
    np.testing.assert_allclose([dmp.centers[0], dmp.centers[-1]], [1.0, 0.01], rtol=1e-5)
    assert dmp.alpha == ALPHA and dmp.beta == ALPHA / 4
