"""rlfd.se3: chart, exact pull-back, twists and velocities (float64 where the tolerance needs it)."""

import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rlfd.priors import se3

# Float64 for the 1e-6 finite-difference checks (jax.enable_x64 replaced jax.experimental.enable_x64).
if hasattr(jax, "enable_x64"):
    enable_x64 = jax.enable_x64
else:  # older jax
    from jax.experimental import enable_x64

SETTINGS = settings(max_examples=40, deadline=None)
seeds = st.integers(0, 2**31 - 1)


def random_pose(key, scale=0.2, max_angle=math.pi - 0.05, min_angle=0.0):
    """A pose with translation ~ scale and rotation angle in [min_angle, max_angle) (inside the chart)."""
    k1, k2, k3 = jax.random.split(key, 3)
    axis = jax.random.normal(k1, (3,))
    axis = axis / jnp.linalg.norm(axis)
    angle = jax.random.uniform(k2, (), minval=min_angle, maxval=max_angle)
    p = scale * jax.random.normal(k3, (3,))
    return jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.exp(axis * angle), p)


def random_vector(key, n=6):
    return jax.random.normal(key, (n,))


@jax.jit
def _roundtrip(key):
    x = random_pose(key).log()  # rotation angle below π: Log is single-valued there
    return x, jaxlie.SE3.exp(x).log()


@SETTINGS
@given(seeds)
def test_exp_log_round_trip(seed):
    with enable_x64():
        x, back = _roundtrip(jax.random.PRNGKey(seed))
        np.testing.assert_allclose(back, x, atol=1e-10)


@SETTINGS
@given(seeds)
def test_chart_is_zero_at_the_goal_and_inverts(seed):
    with enable_x64():
        k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
        goal, current = random_pose(k1), random_pose(k2)
        np.testing.assert_allclose(se3.chart(goal, goal), 0.0, atol=1e-12)
        x_hat = se3.chart(goal, current)
        np.testing.assert_allclose((goal @ jaxlie.SE3.exp(x_hat)).as_matrix(), current.as_matrix(), atol=1e-10)
        assert bool(se3.in_chart(x_hat)) == bool(jnp.linalg.norm(x_hat[3:]) < math.pi - se3.CHART_ANGLE_MARGIN)


def test_in_chart_masks_angles_near_pi():
    x = jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, math.pi - 1e-4])
    assert not bool(se3.in_chart(x))
    assert bool(se3.in_chart(x.at[5].set(3.0)))


@SETTINGS
@given(seeds)
def test_adjoint_maps_body_twists_to_world_twists(seed):
    """(Ad_H ξ)^ = H ξ^ H⁻¹, and the body origin's velocity is R v_b = v + ω × p."""
    with enable_x64():
        k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
        h, xi = random_pose(k1), random_vector(k2)
        hat = lambda t: jnp.block([[se3.skew(t[3:]), t[:3, None]], [jnp.zeros((1, 4))]])
        m = h.as_matrix()
        world = se3.body_to_world_twist(h, xi)
        np.testing.assert_allclose(hat(world), m @ hat(xi) @ jnp.linalg.inv(m), atol=1e-10)
        velocity = se3.world_twist_to_velocity(h, world)
        np.testing.assert_allclose(velocity[:3], h.rotation() @ xi[:3], atol=1e-10)
        np.testing.assert_allclose(se3.velocity_to_body_twist(h, velocity), xi, atol=1e-10)


@SETTINGS
@given(seeds)
def test_jlog_is_the_derivative_of_log_under_right_perturbation(seed):
    """jaxlie's convention: T.jlog() = d Log(T Exp(ξ)) / dξ at 0 (what the pull-back inverts). Angles from
    0.05 rad: below that jaxlie's closed form loses accuracy (next test), which a 1e-8 check would catch
    instead of the convention (the left Jacobian differs by O(angle), 0.18 in a typical entry)."""
    with enable_x64():
        t = random_pose(jax.random.PRNGKey(seed), min_angle=0.05)
        numeric = jax.jacfwd(lambda xi: (t @ jaxlie.SE3.exp(xi)).log())(jnp.zeros(6))
        np.testing.assert_allclose(t.jlog(), numeric, atol=1e-8)


def test_jlog_is_accurate_in_float32_where_jaxlies_closed_form_is_not():
    """se3.jlog (autodiff of jaxlie's Log) against the float64 derivative, over rotation angles 1e-6 to
    3 rad in float32 (training's dtype): within 1e-5 everywhere (measured 4e-6 at worst). jaxlie 1.5's
    closed-form SE3.jlog() is off by more than 0.05 just above its small-angle switch (measured: 0.16 at
    3.5e-3 rad), which is why the pull-back does not use it."""
    angles = np.logspace(-6, math.log10(3.0), 200)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    p = np.array([0.1, -0.2, 0.15])

    def errors(dtype):
        def one(angle):
            t = jaxlie.SE3.from_rotation_and_translation(
                jaxlie.SO3.exp(jnp.asarray(axis * angle, dtype)), jnp.asarray(p, dtype)
            )
            return se3.jlog(t), t.jlog()

        return jax.jit(jax.vmap(one))(jnp.asarray(angles, dtype))

    with enable_x64():
        truth, _ = errors(jnp.float64)
        truth = np.asarray(truth)
    ours, closed_form = (np.asarray(x, np.float64) for x in errors(jnp.float32))
    ours_error = np.abs(ours - truth).max(axis=(1, 2))
    closed_error = np.abs(closed_form - truth).max(axis=(1, 2))
    assert ours_error.max() < 1e-5, (ours_error.max(), angles[ours_error.argmax()])
    assert closed_error.max() > 0.05  # the reason for se3.jlog; if jaxlie fixes it, this says so


@SETTINGS
@given(seeds)
def test_chart_and_body_velocities_invert_each_other(seed):
    with enable_x64():
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
        goal, h, dx = random_pose(k1), random_pose(k2), random_vector(k3)
        velocity = se3.chart_velocity_to_velocity(goal, h, dx)
        np.testing.assert_allclose(se3.velocity_to_chart_velocity(goal, h, velocity), dx, atol=1e-9)


def _pullback_fd_error(key, dt=1e-4):
    """max |(x̂(+dt) - x̂(-dt)) / 2dt - dx̂| when the body moves at the pulled-back velocity, both through the
    world twist (H(t) = Exp(ξ_s t) H) and through the env's [ṗ, ω] (p + ṗ t, Exp(ω t) R)."""
    k1, k2, k3 = jax.random.split(key, 3)
    goal, h, dx = random_pose(k1, max_angle=2.5), random_pose(k2, max_angle=2.5), random_vector(k3)
    twist = se3.chart_velocity_to_world_twist(goal, h, dx)
    moved = lambda t: jaxlie.SE3.exp(twist * t) @ h
    fd_twist = (se3.chart(goal, moved(dt)) - se3.chart(goal, moved(-dt))) / (2 * dt)
    velocity = se3.chart_velocity_to_velocity(goal, h, dx)
    fd_velocity = (
        se3.chart(goal, se3.integrate_velocity(h, velocity, dt))
        - se3.chart(goal, se3.integrate_velocity(h, velocity, -dt))
    ) / (2 * dt)
    return jnp.max(jnp.abs(fd_twist - dx)), jnp.max(jnp.abs(fd_velocity - dx))


def test_pullback_matches_finite_differences():
    with enable_x64():
        keys = jax.random.split(jax.random.PRNGKey(0), 200)
        err_twist, err_velocity = jax.jit(jax.vmap(_pullback_fd_error))(keys)
        assert float(jnp.max(err_twist)) < 1e-6
        assert float(jnp.max(err_velocity)) < 1e-6


def test_adjoint_only_pullback_is_wrong_off_radial_directions():
    """The official code maps dx̂ by the adjoint alone; that is exact only along x̂ itself (J_r x̂ = x̂)."""
    with enable_x64():
        k1, k2 = jax.random.split(jax.random.PRNGKey(1))
        goal, h = random_pose(k1, max_angle=2.0), random_pose(k2, max_angle=2.0)
        x_hat = se3.chart(goal, h)
        body_radial = se3.chart_velocity_to_body_twist(goal, h, x_hat)
        np.testing.assert_allclose(body_radial, x_hat, atol=1e-9)
        general = jnp.array([1.0, -0.5, 0.3, 0.2, 0.7, -0.4])
        exact = se3.chart_velocity_to_body_twist(goal, h, general)
        assert float(jnp.linalg.norm(exact - general)) > 1e-2
