"""Residual pose composition: Q_f = Q_d o Q_b, p_f = p_b + d, bounded, in the estimate frame."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rlfd.residual import compose_pose

unit = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(unit, unit, unit)


def _quat(rotvec):
    return jaxlie.SO3.exp(jnp.asarray(rotvec, jnp.float32)).wxyz


@settings(max_examples=30, deadline=None)
@given(vec3, vec3, st.floats(-3.0, 3.0))
def test_zero_residual_is_the_base(p, r, yaw):
    base_q = _quat(r)
    pos, quat = compose_pose(
        jnp.asarray(p), base_q, jnp.zeros(6), "full_pose", 0.01, 0.2, jaxlie.SO3.from_z_radians(yaw).wxyz
    )
    np.testing.assert_allclose(pos, p, atol=1e-7)
    np.testing.assert_allclose(jaxlie.SO3(quat).as_matrix(), jaxlie.SO3(base_q).as_matrix(), atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(vec3, vec3, st.floats(-3.0, 3.0))
def test_rotation_residual_is_unit_and_logs_back_to_rho(r, a, yaw):
    base_q = _quat(r)
    action = jnp.concatenate([jnp.zeros(3), jnp.asarray(a, jnp.float32)])
    max_rot = 1.0  # |rho| <= sqrt(3) < pi: the log is unique
    frame = jaxlie.SO3.from_z_radians(yaw)
    _, quat = compose_pose(jnp.zeros(3), base_q, action, "full_pose", 0.01, max_rot, frame.wxyz)
    assert abs(float(jnp.linalg.norm(quat)) - 1.0) < 1e-6
    rho = (jaxlie.SO3(quat) @ jaxlie.SO3(base_q).inverse()).log()
    np.testing.assert_allclose(rho, frame.apply(max_rot * jnp.asarray(a)), atol=2e-5)


def test_translation_only_keeps_orientation_and_adds_position_in_frame():
    base_q = _quat([0.1, -0.2, 0.3])
    frame = jaxlie.SO3.from_z_radians(jnp.pi / 2)
    pos, quat = compose_pose(
        jnp.array([1.0, 2.0, 3.0]), base_q, jnp.array([1.0, 0.0, -0.5]), "translation", 0.01, 0.2, frame.wxyz
    )
    np.testing.assert_allclose(quat, base_q)
    # +x of the frame is world +y after a 90 degree yaw.
    np.testing.assert_allclose(pos, [1.0, 2.01, 2.995], atol=1e-6)


def test_actions_are_clipped_to_the_bounds():
    pos, quat = compose_pose(
        jnp.zeros(3),
        jnp.array([1.0, 0, 0, 0]),
        jnp.array([5.0, -5.0, 0, 0, 0, 9.0]),
        "full_pose",
        0.006,
        0.1,
        jnp.array([1.0, 0, 0, 0]),
    )
    np.testing.assert_allclose(pos, [0.006, -0.006, 0.0], atol=1e-7)
    np.testing.assert_allclose(jaxlie.SO3(quat).log(), [0, 0, 0.1], atol=1e-6)


def test_compose_is_jittable_and_vmappable():
    f = jax.jit(
        jax.vmap(
            lambda a: compose_pose(
                jnp.zeros(3), jnp.array([1.0, 0, 0, 0]), a, "full_pose", 0.01, 0.1, jnp.array([1.0, 0, 0, 0])
            )
        )
    )
    pos, quat = f(jnp.ones((4, 6)) * 0.5)
    assert pos.shape == (4, 3) and quat.shape == (4, 4)


def test_traced_once_traces_the_task_once_across_programs_and_acts_as_the_plain_method():
    """Inside `tracing_once` two programs calling the task's reset share one trace of it; outside it every
    trace calls the method again; either way the states are the plain method's."""
    import envs
    from rlfd import residual

    env = envs.make("peg_insertion")
    original, calls = env.reset, []

    def counted(rng):
        calls.append(rng)
        return original(rng)

    env.reset = counted  # on the instance: what traced_once jits
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    batched = lambda k: jax.vmap(lambda key: residual.traced_once(env, "reset", key).obs)(k)  # noqa: E731
    single = lambda k: residual.traced_once(env, "reset", k[0]).obs  # noqa: E731
    with residual.tracing_once():
        jax.jit(batched).lower(keys)
        jax.jit(single).lower(keys)
        inside = jax.jit(batched)(keys)
    assert len(calls) == 1
    # A new function (jit caches an outer trace per function): outside the scope the method is called again.
    outside = jax.jit(lambda k: jax.vmap(lambda key: residual.traced_once(env, "reset", key).obs)(k))(keys)
    assert len(calls) == 2
    np.testing.assert_array_equal(np.asarray(inside), np.asarray(outside))
    # The plain method compiled alike (run op by op, XLA may round differently).
    plain = jax.jit(lambda k: jax.vmap(original)(k).obs)(keys)
    np.testing.assert_array_equal(np.asarray(inside), np.asarray(plain))
