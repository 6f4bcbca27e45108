"""Domain randomisation of the insertion family (InsertionConfig's `*_scale` ranges, envs/randomise.py).

The physics checks step C physics (it compiles in seconds); one MJX run checks that MJX's per-env model
swap steps the same variants as C physics.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.peg_insertion import PegInsertion, PegInsertionConfig

MODERATE = dict(
    friction_scale=(0.5, 1.5),
    mass_scale=(0.8, 1.2),
    stiffness_scale=(0.8, 1.2),
    clearance_scale=(0.5, 1.5),
    estimate_error_scale=(1.0, 2.0),
    physics_variants=16,
)
# Hole fixed at the origin, so the scripted targets below are world positions on the hole's plate.
FIXED_HOLE = dict(hole_xy_range=0.0, hole_yaw_range=0.0)


def peg(**overrides) -> PegInsertion:
    return PegInsertion(dataclasses.replace(PegInsertionConfig(), **overrides))


@pytest.fixture(scope="module")
def resets():
    """Resets of 128 keys: the default task, physics scales only, and every scale (MJX envs: no physics);
    "again": every scale's resets once more."""
    keys = jax.random.split(jax.random.PRNGKey(0), 128)
    out = {}
    for name, overrides in [
        ("default", {}),
        ("physics", {k: v for k, v in MODERATE.items() if k != "estimate_error_scale"}),
        ("all", MODERATE),
    ]:
        env = peg(**overrides)
        reset = jax.jit(jax.vmap(env.reset))
        out[name] = (env, jax.device_get(reset(keys)))
    out["again"] = jax.device_get(reset(keys))
    return out


def test_scales_vary_within_ranges_and_are_reproducible(resets):
    env, s = resets["all"]
    domain = s.info["domain"]
    for name in ("friction", "mass", "stiffness", "clearance", "estimate_error"):
        low, high = MODERATE[f"{name}_scale"]
        assert np.all((domain[name] >= low - 1e-6) & (domain[name] <= high + 1e-6)), name
        assert np.std(domain[name]) > 0.1 * (high - low), name  # they vary across episodes
    variant = domain["variant"]
    assert variant.min() >= 0 and variant.max() < MODERATE["physics_variants"]
    assert len(np.unique(variant)) == MODERATE["physics_variants"]  # 128 draws reach all 16
    np.testing.assert_array_equal(domain["friction"], np.asarray(env._variant_scales["friction"])[variant])
    jax.tree.map(np.testing.assert_array_equal, s, resets["again"])  # a key gives the same episode
    assert "domain" not in resets["default"][1].info  # off by default: the info is the task's own


def test_physics_scales_leave_the_episode_and_observation_alone(resets):
    """The domain draws have a key of their own: hole, start and estimate are the default task's for the
    same key, and the observation (same size) does not reveal the physics."""
    (_, default), (_, physics) = resets["default"], resets["physics"]
    # Two programs (the physics draws are a second one's), so equal to float32 rounding, not bit for bit.
    for key in ("goal_pos", "goal_quat", "start_pos", "goal_estimate_pos", "frame_quat"):
        np.testing.assert_allclose(physics.info[key], default.info[key], rtol=0, atol=1e-6)
    np.testing.assert_allclose(physics.obs, default.obs, rtol=0, atol=1e-5)


def test_estimate_error_scale_and_shape():
    c = PegInsertionConfig()
    env = peg(estimate_error_scale=(2.0, 2.0), estimate_error_shape="edge")
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), 64))
    up = jnp.array([0.0, 0.0, env.goal_height])
    hole = s.info["goal_pos"] - up
    err = np.linalg.norm(np.asarray(s.info["goal_estimate_pos"] - up - hole)[:, :2], axis=1)
    np.testing.assert_allclose(err, 2 * c.estimate_xy_error, rtol=1e-4)  # "edge": exactly the scaled max
    yaw = lambda q: 2 * np.arctan2(q[:, 3], q[:, 0])  # noqa: E731 (quaternions about z)
    hole_yaw = yaw(np.asarray(s.data.mocap_quat[:, 0]))
    np.testing.assert_allclose(
        np.abs(yaw(np.asarray(s.info["frame_quat"])) - hole_yaw), 2 * c.estimate_yaw_error, rtol=1e-3
    )


def test_c_variants_are_the_mjx_rows():
    """Both backends step the same K models: each C variant's fields are MJX's row for it."""
    em, ec = peg(**MODERATE), peg(**MODERATE, physics="c")
    assert {"pair_friction", "body_mass", "body_inertia", "dof_damping", "geom_size"} <= set(em._variant_fields)
    for i, model in enumerate(ec._c_physics.variants):
        for name, rows in em._variant_fields.items():
            np.testing.assert_array_equal(np.asarray(rows[i]), np.asarray(getattr(model, name), rows.dtype))
    # The nominal damping follows the stiffness as 2 zeta sqrt(k m) does; the peg's width follows the clearance.
    i = 3
    scale = {k: float(v[i]) for k, v in ec._variant_scales.items()}
    m0, m = ec.mj_model, ec._c_physics.variants[i]
    np.testing.assert_allclose(m.dof_damping, m0.dof_damping * math.sqrt(scale["stiffness"]), rtol=1e-6)
    np.testing.assert_allclose(m.geom("peg").size[:2], 0.0105 - 0.0005 * scale["clearance"], rtol=1e-5)
    np.testing.assert_allclose(m.body("peg").mass, scale["mass"], rtol=1e-6)


def scripted(env):
    """Holds the part 70 mm above a point of the plate beside the hole (15 steps), presses it 10 mm into the
    plate there (10), then pulls the target 15 mm sideways (10): qpos (35, 7) of four episodes."""
    hold = jnp.array([0.025, -0.015, 0.07, 1.0, 0.0, 0.0, 0.0])
    press = hold.at[2].set(0.02)
    pull = press.at[1].set(0.0)
    actions = jnp.concatenate([jnp.tile(a, (n, 1)) for a, n in [(hold, 15), (press, 10), (pull, 10)]])

    def episode(key):
        def body(s, a):
            s = env.step(s, a)
            return s, s.data.qpos

        return jax.lax.scan(body, env.reset(key), actions)[1]

    return np.asarray(jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(2), 4)))


@pytest.fixture(scope="module")
def trajectories():
    return {
        name: scripted(peg(physics="c", **FIXED_HOLE, **overrides))
        for name, overrides in [
            ("nominal", {}),
            ("heavy", {"mass_scale": (2.0, 2.0)}),
            ("slippery", {"friction_scale": (0.2, 0.2)}),
        ]
    }


def test_heavier_part_sags_and_slippery_contact_slides(trajectories):
    """Mass: the controller compensates the nominal 1 kg, so twice the mass hangs m g / k = 24.5 mm lower.
    Friction: pressed down with ~4 N and pulled 15 mm (6 N) sideways, the peg stops where the spring's
    pull meets friction: ~5 mm on at friction 1 (the peg's pairs), ~13 mm at 0.2."""
    nominal, heavy, slippery = trajectories["nominal"], trajectories["heavy"], trajectories["slippery"]
    sag = nominal[:, 14, 2] - heavy[:, 14, 2]
    np.testing.assert_allclose(sag, 9.81 / 400.0, rtol=0.1)
    slide = lambda q: q[:, -1, 1] - q[:, 24, 1]  # noqa: E731 (toward the target, +y)
    assert np.all((slide(nominal) > 0.004) & (slide(nominal) < 0.008))
    assert np.all(slide(slippery) > 0.011)


def test_mjx_steps_the_variants_as_c_physics_does(trajectories):
    """One MJX run of the friction variant's script: the contact phase follows C physics' (and not the
    nominal one), so MJX swaps in the env's variant."""
    mjx_slippery = scripted(peg(**FIXED_HOLE, friction_scale=(0.2, 0.2)))
    np.testing.assert_allclose(mjx_slippery[:, :, :3], trajectories["slippery"][:, :, :3], atol=5e-4)
    assert np.abs(mjx_slippery[:, -1, 1] - trajectories["nominal"][:, -1, 1]).min() > 0.004


def test_expert_solves_peg_under_moderate_randomisation():
    env = peg(physics="c", **MODERATE)
    expert = envs.make_expert("peg_insertion", env)

    def episode(key):
        def body(carry, _):
            s, es = carry
            es, a = expert.act(es, s)
            return (env.step(s, a), es), None

        (s, _), _ = jax.lax.scan(body, (env.reset(key), expert.init(key)), None, length=50)
        return s.metrics["success"], s.info["domain"]["variant"]

    success, variant = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(3), 16))
    assert len(np.unique(variant)) > 6
    assert float(success.mean()) == 1.0


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"friction_scale": (1.5, 0.5)}, "friction_scale (1.5, 0.5): the low end must not be above the high end"),
        ({"friction_scale": (-0.5, 1.0)}, "friction_scale (-0.5, 1): the low end must be at least 0"),
        ({"mass_scale": (0.0, 1.0)}, "mass_scale (0, 1): must be > 0"),
        ({"stiffness_scale": (1.0,)}, "stiffness_scale (1): must be a tuple of 2 numbers"),
        ({"physics_variants": 0}, "physics_variants 0: must be > 0"),
        ({"physics_variant_seed": -1}, "physics_variant_seed -1: must be >= 0"),
        ({"estimate_error_shape": "gauss"}, "estimate_error_shape 'gauss': must be one of 'radius', 'disc', 'edge'"),
        ({"clearance_scale": (0.5, 30.0)}, "clearance_scale (0.5, 30.0): the high end must be below 21"),
    ],
)
def test_bad_ranges_name_the_field(overrides, message):
    with pytest.raises(ValueError) as e:
        envs.make("peg_insertion", **overrides)
    assert message in str(e.value)


def test_a_task_without_a_clearance_geom_refuses_clearance_scale():
    no_fit = type("NoFit", (PegInsertion,), {"clearance_geom": None})
    no_fit(PegInsertionConfig(friction_scale=(0.5, 1.5)))  # the other scales need no geometry
    with pytest.raises(ValueError, match=r"clearance_scale \(0.5, 1.5\): NoFit names no clearance_geom"):
        no_fit(PegInsertionConfig(clearance_scale=(0.5, 1.5)))
