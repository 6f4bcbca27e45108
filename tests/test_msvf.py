"""rlfd.msvf: the coupling stack inverts and keeps det J > 0, the field is stable (‖φ‖ falls along every
rollout and each reaches the goal), the exact pull-back matches finite differences, the output respects
the limits; with box_insertion_2d's axes masked, φ maps the plane to itself and every planar rollout at 25 Hz
reaches the goal. Random, non-trivial weights throughout (zero-init is the identity and proves little)."""

import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from xla_options import OPTIMISED

from envs.base import scan_rows
from rlfd.priors import msvf, se3

if hasattr(jax, "enable_x64"):
    enable_x64 = jax.enable_x64
else:  # older jax
    from jax.experimental import enable_x64


def randomised(policy, key, std=0.1):
    """Every weight moved by N(0, std²): a far-from-identity diffeomorphism (|φ(x) - x| up to ~10 for
    |x| ~ 3, cond J_φ up to ~400) and a varying speed. (std 0.3 gives cond J ~ 1e7: float32 then loses the
    pull-back, which is why the trained fields' bounds matter.)"""
    leaves, treedef = jax.tree.flatten(policy.net)
    keys = jax.random.split(key, len(leaves))
    net = jax.tree.unflatten(treedef, [w + std * jax.random.normal(k, w.shape, w.dtype) for w, k in zip(leaves, keys)])
    return policy.replace(net=net)


# The module's fixtures are built once: all its tests run on one xdist worker.
pytestmark = pytest.mark.xdist_group("msvf")


@pytest.fixture(scope="module")
def policy():
    return randomised(msvf.init_msvf(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))


def test_zero_init_is_the_identity():
    p = msvf.init_msvf(jax.random.PRNGKey(0))
    x = jax.random.normal(jax.random.PRNGKey(2), (6,))
    np.testing.assert_allclose(msvf.latent(p, x), x, atol=1e-6)
    np.testing.assert_allclose(msvf.coupling_stack(p, jnp.zeros(6)), 0.0, atol=1e-7)


def test_coupling_stack_inverts_with_positive_jacobian(policy):
    """φ⁻¹(φ(x)) = x to 1e-5 and det J_φ > 0, in float64 and in float32 (the policy's dtype)."""
    with enable_x64():
        pol = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), policy)
        xs = 1.5 * jax.random.normal(jax.random.PRNGKey(3), (256, 6), jnp.float64)
        z = jax.vmap(lambda x: msvf.latent(pol, x))(xs)
        assert float(jnp.max(jnp.abs(z - xs))) > 0.3  # far from the identity
        back = jax.vmap(lambda u: msvf.latent_inverse(pol, u))(z)
        assert float(jnp.max(jnp.abs(back - xs))) < 1e-5
        det = jax.vmap(lambda x: jnp.linalg.det(jax.jacfwd(lambda u: msvf.latent(pol, u))(x)))(xs)
        assert bool(jnp.all(det > 0))
        np.testing.assert_allclose(msvf.latent(pol, jnp.zeros(6)), 0.0, atol=1e-12)  # centred: goal -> 0
    xs32 = 1.5 * jax.random.normal(jax.random.PRNGKey(3), (64, 6))
    back32 = jax.vmap(lambda u: msvf.latent_inverse(policy, u))(jax.vmap(lambda x: msvf.latent(policy, x))(xs32))
    assert float(jnp.max(jnp.abs(back32 - xs32))) < 1e-5


def test_both_pullbacks_agree(policy):
    """J_φ(x)⁻¹ ż by jacfwd + solve equals the forward-mode derivative of the closed-form inverse."""
    xs = jax.random.normal(jax.random.PRNGKey(4), (64, 6))
    a = jax.vmap(lambda x: msvf.chart_velocity(policy, x))(xs)
    b = jax.vmap(lambda x: msvf.chart_velocity(policy.replace(pullback="inverse_jvp"), x))(xs)
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


@pytest.fixture(scope="module")
def mild_policy():
    """Weights moved by N(0, 0.05²) (|φ(x) - x| up to ~4): rollouts from moderate rotations stay inside the
    chart. With std 0.1, 17 of 100 SE(3) rollouts from rotations ~N(0, 1 rad) reach the cut at π, where the
    chart jumps to the antipode and ‖φ‖ with it: stability holds in the chart (R⁶), not across its cut."""
    return randomised(msvf.init_msvf(jax.random.PRNGKey(0)), jax.random.PRNGKey(1), std=0.05)


def _assert_lyapunov(latent_norm, chart_norm):
    increase = np.diff(latent_norm, axis=1)
    # Monotone down to the float32 floor of c(x) - c(0) (~1e-6 at the goal).
    assert np.all(increase <= 1e-5), float(increase.max())
    assert np.all(chart_norm[:, -1] < 0.01), float(chart_norm[:, -1].max())


def test_lyapunov_decrease_in_the_chart_from_100_points(mild_policy):
    """Euler steps of the field in the (scaled) chart: ‖φ(x)‖ falls at every step, ‖x̂‖ ends below 0.01."""
    pol = mild_policy

    def step(x, _, dt=0.02):
        return x + dt * msvf.chart_velocity(pol, x), (
            jnp.linalg.norm(msvf.latent(pol, x)),
            jnp.linalg.norm(x * pol.chart_scale),
        )

    x0 = 2.0 * jax.random.normal(jax.random.PRNGKey(7), (100, 6))
    latent_norm, chart_norm = jax.jit(lambda x: scan_rows(step, x, length=3000)[1], compiler_options=OPTIMISED)(x0)
    _assert_lyapunov(np.asarray(latent_norm), np.asarray(chart_norm))


def test_lyapunov_decrease_on_se3_from_100_poses(mild_policy):
    """The policy's action integrated on SE(3) (the env's [ṗ, ω], first order, limits applied)."""
    pol = mild_policy
    goal = se3.pose(jnp.zeros(3), jnp.eye(3))

    def step(h, _, dt=0.01):
        x_hat = se3.chart(goal, h)
        velocity = msvf.msvf_velocity(pol, h.translation(), h.rotation().as_matrix(), jnp.zeros(3), jnp.eye(3))
        return se3.integrate_velocity(h, velocity, dt), (
            jnp.linalg.norm(msvf.latent(pol, x_hat / pol.chart_scale)),
            jnp.linalg.norm(x_hat),
        )

    k1, k2 = jax.random.split(jax.random.PRNGKey(5))
    p0 = 0.1 * jax.random.normal(k1, (100, 3))
    r0 = jaxlie.SO3.exp(0.5 * jax.random.normal(k2, (100, 3))).as_matrix()
    rollouts = jax.jit(
        lambda p, r: scan_rows(step, jax.vmap(se3.pose)(p, r), length=2500)[1], compiler_options=OPTIMISED
    )
    latent_norm, chart_norm = rollouts(p0, r0)
    _assert_lyapunov(np.asarray(latent_norm), np.asarray(chart_norm))


PLANAR_AXES = jnp.array([1.0, 0.0, 1.0, 0.0, 1.0, 0.0])  # box_insertion_2d's active axes: x, z, ωy


def test_masked_stack_maps_the_active_subspace_to_itself(policy):
    """With the box's axes φ = φ_a × id: planar chart points have planar latents, the inactive coordinates
    pass through unchanged, and the pulled-back field has no inactive component on the plane."""
    pol = policy.replace(active_axes=PLANAR_AXES)
    inactive = np.flatnonzero(np.asarray(PLANAR_AXES) == 0)
    x = 1.5 * jax.random.normal(jax.random.PRNGKey(8), (64, 6)) * PLANAR_AXES
    z = jax.vmap(lambda u: msvf.latent(pol, u))(x)
    assert float(jnp.max(jnp.abs(z - x))) > 0.3  # far from the identity on the plane
    np.testing.assert_array_equal(z[:, inactive], 0.0)
    off_plane = x + jax.random.normal(jax.random.PRNGKey(9), (64, 6)) * (1 - PLANAR_AXES)
    z_off = jax.vmap(lambda u: msvf.latent(pol, u))(off_plane)
    np.testing.assert_array_equal(z_off[:, inactive], off_plane[:, inactive])
    np.testing.assert_array_equal(z_off * PLANAR_AXES, z)
    dx = jax.vmap(lambda u: msvf.chart_velocity(pol, u))(x)
    assert float(jnp.max(jnp.abs(dx[:, inactive]))) < 1e-6


def test_masked_fields_reach_the_goal_from_planar_starts_at_the_control_rate():
    """box_insertion_2d's setting: the masked action integrated at 25 Hz from the task's planar starts
    (x ±0.1 m, 5-13 cm above the goal, ±π/4 about y), 4 draws of weights around the identity (std 0.1),
    16 episodes each: all 64 end within 1 mm and 0.01 rad of the goal after 400 steps (16 s)."""
    base = msvf.init_msvf(jax.random.PRNGKey(0), active_axes=PLANAR_AXES)
    draws = [randomised(base, k) for k in jax.random.split(jax.random.PRNGKey(20), 4)]
    policies = jax.tree.map(lambda *leaves: jnp.stack(leaves), *draws)
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(21), 3)
    shape = (4, 16)
    p0 = jnp.stack(
        [
            jax.random.uniform(k1, shape, minval=-0.1, maxval=0.1),
            jnp.zeros(shape),
            jax.random.uniform(k2, shape, minval=0.05, maxval=0.13),
        ],
        axis=-1,
    )
    angle0 = jax.random.uniform(k3, shape, minval=-math.pi / 4, maxval=math.pi / 4)

    def final_error(pol, p, angle, dt=0.04, steps=400):
        def step(h, _):
            velocity = msvf.msvf_velocity(pol, h.translation(), h.rotation().as_matrix(), jnp.zeros(3), jnp.eye(3))
            return se3.integrate_velocity(h, velocity, dt), None

        h0 = se3.pose(p, jaxlie.SO3.from_y_radians(angle).as_matrix())
        x_hat = jax.lax.scan(step, h0, None, length=steps)[0].log()
        return jnp.linalg.norm(x_hat[:3]), jnp.linalg.norm(x_hat[3:])

    rollouts = jax.jit(jax.vmap(jax.vmap(final_error, in_axes=(None, 0, 0))))
    position, rotation = (np.asarray(e) for e in rollouts(policies, p0, angle0))
    assert np.all(position < 1e-3), (int(np.sum(position >= 1e-3)), float(position.max()))
    assert np.all(rotation < 1e-2), (int(np.sum(rotation >= 1e-2)), float(rotation.max()))


def test_exact_pullback_moves_the_chart_at_the_field_velocity(policy):
    """The action the policy sends changes the chart at the field's dx̂ (central differences, float64)."""
    with enable_x64():
        pol = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), policy)
        keys = jax.random.split(jax.random.PRNGKey(6), 50)

        def error(key, dt=1e-4):
            k1, k2, k3 = jax.random.split(key, 3)
            goal_rotation = jaxlie.SO3.exp(0.5 * jax.random.normal(k2, (3,))).as_matrix()
            goal = se3.pose(0.05 * jax.random.normal(k1, (3,)), goal_rotation)
            current = jaxlie.SE3.exp(jnp.concatenate([0.05 * jax.random.normal(k3, (3,)), jax.random.normal(k3, (3,))]))
            x_hat = se3.chart(goal, current)
            dx_hat = msvf.chart_velocity(pol, x_hat / pol.chart_scale) * pol.chart_scale
            velocity = se3.chart_velocity_to_velocity(goal, current, dx_hat)
            fd = (
                se3.chart(goal, se3.integrate_velocity(current, velocity, dt))
                - se3.chart(goal, se3.integrate_velocity(current, velocity, -dt))
            ) / (2 * dt)
            return jnp.max(jnp.abs(fd - dx_hat))

        assert float(jnp.max(jax.jit(jax.vmap(error))(keys))) < 1e-6


def test_action_is_normalised_to_the_limits_without_turning(policy):
    p = jnp.array([0.3, -0.2, 0.4])  # far away: the raw field exceeds the limits
    r = jaxlie.SO3.exp(jnp.array([0.0, 1.0, 0.5])).as_matrix()
    action = msvf.msvf_velocity(policy, p, r, jnp.zeros(3), jnp.eye(3))
    assert bool(jnp.all(jnp.abs(action) <= policy.action_limit * (1 + 1e-6)))
    raw = msvf.msvf_velocity(policy.replace(action_limit=jnp.full(6, 1e6)), p, r, jnp.zeros(3), jnp.eye(3))
    cosine = jnp.dot(action, raw) / (jnp.linalg.norm(action) * jnp.linalg.norm(raw))
    assert float(cosine) > 1 - 1e-5
    axes = jnp.array([1.0, 0.0, 1.0, 0.0, 1.0, 0.0])
    planar = msvf.msvf_velocity(policy.replace(active_axes=axes), p, r, jnp.zeros(3), jnp.eye(3))
    assert bool(jnp.all(planar[axes == 0] == 0.0))


def test_zero_velocity_at_the_goal_and_jit_vmap(policy):
    r_goal = jaxlie.SO3.exp(jnp.array([0.1, -0.2, 0.3])).as_matrix()
    p_goal = jnp.array([0.01, 0.02, -0.01])
    np.testing.assert_allclose(msvf.msvf_velocity(policy, p_goal, r_goal, p_goal, r_goal), 0.0, atol=1e-6)
    batched = jax.jit(jax.vmap(msvf.msvf_velocity, in_axes=(None, 0, 0, None, None)))
    out = batched(policy, jnp.zeros((8, 3)) + 0.05, jnp.broadcast_to(jnp.eye(3), (8, 3, 3)), p_goal, r_goal)
    assert out.shape == (8, 6) and bool(jnp.all(jnp.isfinite(out)))


def test_rotation_velocity_is_masked_at_the_chart_cut(policy):
    """At rotation angle π (π − 1e-5 rounds to π in float32) the action keeps its translation and has no
    rotation, in full SE(3) (about z) and with the box's axes (about y)."""
    p = jnp.array([0.02, 0.0, 0.01])
    for pol, axis in ((policy, 2), (policy.replace(active_axes=PLANAR_AXES), 1)):
        r = jaxlie.SO3.exp(jnp.zeros(3).at[axis].set(math.pi - 1e-5)).as_matrix()
        action = msvf.msvf_velocity(pol, p, r, jnp.zeros(3), jnp.eye(3))
        assert bool(jnp.all(jnp.isfinite(action))) and float(jnp.abs(action[:3]).sum()) > 0
        np.testing.assert_array_equal(action[3:], 0.0)
