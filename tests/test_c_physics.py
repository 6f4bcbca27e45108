"""The opt-in C physics backend (`physics="c"`, envs/c_physics.py) against MuJoCo C and MJX.

Tolerances: the backend's qfrc_constraint is rebuilt from a contact sensor, so against MjData's own
qfrc_constraint it must agree to float64 rounding (1e-9 relative). Against MJX (float32, its own
collision and solver code) one physics step from the same state agrees to float32 rounding amplified
by the contact solve: measured 1e-5 relative at most for the peg over 250 in-contact states, so 1e-4.
"""

import jax
import jax.numpy as jnp
import jaxlie
import mujoco
import numpy as np
import pytest

import envs
from envs.base import ASSETS, mjx
from envs.c_physics import constraint_force_from_sensor, with_part_contact_sensor
from rlfd.priors import bases

INSERTION = ["peg_insertion", "gear_insertion", "rj45_insertion"]


@pytest.mark.parametrize("name", INSERTION)
def test_sensor_rebuilds_qfrc_constraint_exactly(name):
    env = envs.make(name)
    m = with_part_contact_sensor(ASSETS / env.xml, env.part)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    part = m.jnt_bodyid[0]
    contacts = 0
    for _ in range(10):
        mujoco.mj_resetData(m, d)
        d.qpos[:2] = rng.uniform(-0.002, 0.002, 2)
        d.qpos[2] = env.goal_height + rng.uniform(0.0, 0.03)
        for _ in range(60):
            d.xfrc_applied[part] = np.r_[rng.normal(0, 5, 3) + [0, 0, -5], rng.normal(0, 0.05, 3)]
            pos, quat = d.qpos[:3].copy(), d.qpos[3:7].copy()
            mujoco.mj_step(m, d)
            rebuilt = constraint_force_from_sensor(d.sensordata[None], pos[None], quat[None])[0]
            scale = max(1.0, np.abs(d.qfrc_constraint).max())
            np.testing.assert_allclose(rebuilt, d.qfrc_constraint, rtol=0, atol=1e-9 * scale)
            contacts += d.ncon > 0
    assert contacts > 100  # the check saw contacts, not only free flight


def test_default_backend_is_mjx():
    env = envs.make("peg_insertion")
    assert env.config.physics == "mjx" and env._physics_step.func is mjx.step


def test_one_step_matches_mjx_in_contact():
    """Peg states along expert episodes (many pressing on the rim or walls): one physics step each."""
    em, ec = envs.make("peg_insertion"), envs.make("peg_insertion", physics="c")
    expert = envs.make_expert("peg_insertion", em)

    def episode(key):
        s, es = em.reset(key), expert.init(key)

        def body(carry, _):
            s, es = carry
            es, a = expert.act(es, s)
            s = em.step(s, a)
            return (s, es), s.data

        return jax.lax.scan(body, (s, es), None, length=40)[1]

    datas = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(1), 8))
    datas = jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), datas)
    datas = datas.replace(xfrc_applied=jnp.zeros_like(datas.xfrc_applied).at[:, 1, 2].set(4.81))  # 5 N down
    a = jax.jit(jax.vmap(lambda d: mjx.step(em.mjx_model, d)))(datas)
    b = jax.jit(jax.vmap(ec._physics_step))(datas)
    qa, qb = np.asarray(a.qfrc_constraint), np.asarray(b.qfrc_constraint)
    in_contact = np.abs(qa).max(1) > 1e-3
    assert in_contact.sum() > 20
    rel = np.abs(qa - qb).max(1) / np.maximum(np.abs(qa).max(1), 1e-3)
    assert rel[in_contact].max() < 1e-4
    np.testing.assert_allclose(b.qpos, a.qpos, atol=1e-6)
    np.testing.assert_allclose(b.qvel, a.qvel, atol=1e-5)
    np.testing.assert_allclose(b.time, a.time, rtol=1e-6)


def test_env_steps_match_mjx_and_expert_succeeds():
    """Whole control steps: the same up to float32 rounding, in free flight and in contact; the expert seats the
    peg on both engines."""
    results = {}
    for physics in ("mjx", "c"):
        env = envs.make("peg_insertion", physics=physics)
        expert = envs.make_expert("peg_insertion", env)

        def episode(key):
            s, es = env.reset(key), expert.init(key)

            def body(carry, _):
                s, es = carry
                es, a = expert.act(es, s)
                s = env.step(s, a)
                return (s, es), (s.data.qpos, s.metrics["success"])

            return jax.lax.scan(body, (s, es), None, length=50)[1]

        results[physics] = jax.device_get(jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(0), 8)))
    (qm, sm), (qc, sc) = results["mjx"], results["c"]
    # The part's position along whole expert episodes, contact included (measured: within 2.3e-8 m): what
    # lets a DMP prior's demonstration be recorded on MuJoCo C for an MJX run (bases.recording_env).
    np.testing.assert_allclose(qc[:, :, :3], qm[:, :, :3], atol=1e-6)
    assert sc[:, -1].mean() == 1.0 and sm[:, -1].mean() == 1.0
    assert bases.recording_env(envs.make("peg_insertion", physics="mjx")).config.physics == "c"


def test_unknown_backend_is_named():
    with pytest.raises(ValueError, match="physics 'gpu'"):
        envs.make("peg_insertion", physics="gpu")


def test_engines_are_shared_by_content_and_programs_reused_only_for_the_same_engine():
    """JAX never caches a program with host callbacks on disk; compile_reusing keeps one per process. Two
    models alike share one engine and its program; a model that differs (friction) gets its own engine,
    and its program, the same lowered text, is compiled afresh and steps the other model."""
    from envs import c_physics
    from rlfd.compile_cache import compile_reusing, has_host_callback

    def model(friction):
        m = with_part_contact_sensor(ASSETS / "peg_insertion.xml", "peg")
        m.pair_friction[:, :2] = friction  # the explicit contact pairs' own sliding friction
        return m

    base = model(0.4)
    a, same, other = c_physics.shared(base), c_physics.shared(model(0.4)), c_physics.shared(model(1.5))
    assert a is same and other is not a and other.key != a.key
    # The peg pressed sideways into the rim: friction decides how far it slides.
    d = mujoco.MjData(base)
    d.qpos[:3] = [0.006, 0.0, 0.0005]
    mj = mjx.put_data(base, d)
    mj = mj.replace(xfrc_applied=mj.xfrc_applied.at[base.jnt_bodyid[0]].set(jnp.array([20.0, 0, -20, 0, 0, 0])))

    def lower(engine):
        return jax.jit(lambda data: jax.lax.fori_loop(0, 20, lambda _, x: engine.step(x), data).qpos).lower(mj)

    low_a, low_same, low_other = lower(a), lower(same), lower(other)
    assert has_host_callback(low_a) and low_a.as_text() == low_other.as_text()  # the engine is not in the text
    compiled_a, reused = compile_reusing(low_a, None, a.key)
    assert not reused
    assert compile_reusing(low_same, None, same.key) == (compiled_a, True)
    compiled_other, reused = compile_reusing(low_other, None, other.key)
    assert not reused and compiled_other is not compiled_a
    assert compile_reusing(low_a, None, None)[1] is False  # no key: never reused
    qa, qo = np.asarray(compiled_a(mj)), np.asarray(compiled_other(mj))
    assert np.abs(qa[0] - qo[0]) > 1e-4, (qa[:3], qo[:3])  # each program stepped its own model


def test_impedance_law_on_the_host_is_the_envs_own():
    """c_physics.impedance_wrench (numpy, float64) is InsertionEnv._impedance_wrench: random poses and
    targets, rotations past pi/2 and quaternions of either sign, forces past max_force."""
    from envs.c_physics import impedance_wrench

    env = envs.make("peg_insertion")
    c = env.config
    rng = np.random.default_rng(3)
    n = 64
    pos, target_pos = rng.normal(0, 0.05, (n, 3)), rng.normal(0, 0.05, (n, 3))
    quat, target_quat = (q / np.linalg.norm(q, axis=1, keepdims=True) for q in rng.normal(size=(2, n, 4)))
    stiffness = rng.uniform(0.5, 1.5, n)
    weight = env._mass * 9.81
    gains = np.stack([c.stiffness_pos * stiffness, c.stiffness_rot * stiffness, np.full(n, c.max_force)], axis=1)
    gains = np.concatenate([gains, np.full((n, 1), weight)], axis=1)
    host = impedance_wrench(pos, quat, target_pos, target_quat, gains)

    def law(p, q, tp, tq, k):
        data = env._data0.replace(qpos=jnp.concatenate([p, q]))
        return env._impedance_wrench(data, tp, jaxlie.SO3(tq), k)

    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    jax_law = np.asarray(jax.vmap(law)(f32(pos), f32(quat), f32(target_pos), f32(target_quat), f32(stiffness)))
    assert np.linalg.norm(host[:, :3], axis=1).max() == pytest.approx(c.max_force)  # some forces clipped
    assert np.any(np.sum(quat * target_quat, axis=1) < 0)  # some pairs the other way round
    np.testing.assert_allclose(host, jax_law, rtol=1e-4, atol=1e-4)


def test_a_control_period_in_one_host_call_steps_as_a_callback_per_step():
    """The period the env runs (CPhysics.control_period: its n_substeps steps and impedance law in one host
    call) against the same period as a scan of one-step callbacks under the JAX law, from states along
    expert episodes: equal up to float32 rounding, in contact too."""
    env = envs.make("peg_insertion", physics="c")
    expert = envs.make_expert("peg_insertion", env)

    def episode(key):
        def body(carry, _):
            s, es = carry
            es, a = expert.act(es, s)
            return (env.step(s, a), es), (s.data, a)

        return jax.lax.scan(body, (env.reset(key), expert.init(key)), None, length=45)[1]

    datas, actions = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(1), 4))
    datas, actions = jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), (datas, actions))

    def period(run):
        def one(d, a):
            return run(d, a[:3], jaxlie.SO3(a[3:7] / jnp.linalg.norm(a[3:7])), 1.0, None)

        return jax.device_get(jax.jit(jax.vmap(one))(datas, actions))

    (da, qa, ca), (db, qb, cb) = period(env._control_period), period(env._scan_control_period)
    in_contact = np.abs(qb).max((1, 2)) > 1e-3
    assert in_contact.sum() > 20
    rel = np.abs(qa - qb).max((1, 2)) / np.maximum(np.abs(qb).max((1, 2)), 1e-3)
    assert rel[in_contact].max() < 1e-4
    np.testing.assert_allclose(da.qpos, db.qpos, atol=1e-6)
    np.testing.assert_allclose(da.qvel, db.qvel, atol=2e-5)
    np.testing.assert_allclose(ca, cb, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(da.qfrc_constraint, qa[:, -1], rtol=0, atol=0)
    np.testing.assert_allclose(da.xfrc_applied[:, env._part_body], ca[:, -1], rtol=0, atol=0)
