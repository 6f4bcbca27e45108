"""The LRot task: the three phases (forward and back), the reward's formulas and its no-drop constants,
the expert's way through the phases, the twist lock's physics, faults.

The physics tests read the rows of the task's batch of episodes (tests/velocity_helpers.py: the expert,
random policies, a faulty env, hand-built constant-action probes); tests/test_envs.py checks the same
batch for shapes, jit, determinism, finiteness and the expert's success.
"""

import itertools
import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from velocity_helpers import check_fault_row, layout, starts, task_fixtures

import envs
from envs.lrot import BASE_HEIGHT, CAVITY_X, CAVITY_Y, FOOT_HALF_HEIGHT, PUSH_DISTANCE, ROOF_BOTTOM, SEATED_HEIGHT

NAME = "lrot"
ROWS = layout(NAME)[1]
TWIST_AT_OPENING, LIFT_LOCKED, PUSH, ON_ROOF = (ROWS[k] for k in ("twist_at_opening", "lift_locked", "push", "on_roof"))
INSERT_HEIGHT = ROOF_BOTTOM - FOOT_HALF_HEIGHT + 0.001  # the default insert_height_margin
env, results = task_fixtures(NAME)
pytestmark = pytest.mark.xdist_group(NAME)  # with test_envs.py's checks of the task: one worker builds its batch


@pytest.fixture(scope="module")
def reward_fn(env):
    return jax.jit(jax.vmap(env.reward))


@pytest.fixture(scope="module")
def terms_fn(env):
    return jax.jit(jax.vmap(env.reward_terms))


def _x(p_hole, yaw, tilt=0.0):
    """x = [p, R] (goal-relative, hole frame) for a position relative to the insertion point and a yaw/tilt."""
    p = np.asarray(p_hole, np.float64) - [0.0, PUSH_DISTANCE, SEATED_HEIGHT]
    rot = jaxlie.SO3.from_z_radians(yaw) @ jaxlie.SO3.from_x_radians(tilt)
    return np.concatenate([p, np.asarray(rot.as_matrix()).ravel()]).astype(np.float32)


def _hole_pos(obs):
    return obs[..., :3] + np.array([0.0, PUSH_DISTANCE, SEATED_HEIGHT])


def _yaw(obs):
    rot = obs[..., 3:12].reshape(*obs.shape[:-1], 3, 3)
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def _funnel(e, u=10.0, v=1.0, alpha=1e-4):
    return u * e**2 + v * np.log(e**2 + alpha) - v * math.log(alpha)


def test_config_and_sizes_are_seed_002s(env, results):
    c = envs.default_config(NAME)
    assert (c.horizon, c.success_pos_tol, c.beta_pos, c.beta_rot, c.beta_joint) == (500, 0.01, 5.0, 10.0, 5.0)
    assert env.action_size == 6 and env.observation_size == 21
    assert {
        "success",
        "distance",
        "rotation_error",
        "phase",
        "contact_force",
        "nan_resets",
        "reward_pos",
        "reward_rot",
        "reward_joint",
        "reward_align",
        "reward_pos_progress",
        "reward_rot_progress",
        "reward_phase_offset",
    } == set(results["first"].metrics)


def test_the_phase_is_in_info_metrics_and_obs(results):
    """info["phase"] (what the rollout records), the phase metric and the observation's one-hot tail."""
    np.testing.assert_array_equal(results["metrics"]["phase"], results["phase"])
    np.testing.assert_array_equal(results["obs"][..., 18:].argmax(-1), results["phase"])


def test_start_is_randomised_above_the_plate(env):
    c = env.config
    s = starts(NAME)[1]
    obs = np.asarray(s.obs)
    p = _hole_pos(obs)
    assert np.abs(p[:, :2]).max() <= c.start_xy_range + 1e-6 and p[:, :2].std() > 0.02
    assert p[:, 2].min() >= c.start_height[0] - 1e-6 and p[:, 2].max() <= c.start_height[1] + 1e-6
    yaw = _yaw(obs) + math.pi / 2
    assert (
        np.abs(yaw).max() <= c.start_yaw_range + 0.01 and yaw.std() > 0.2
    )  # the tilt shifts the read-off yaw a little
    assert (np.asarray(s.info["phase"]) == 0).all()
    hole = np.asarray(s.info["hole_pos"])
    assert np.abs(hole[:, :2]).max() <= c.hole_xy_range and hole[:, :2].std() > 0.2 * c.hole_xy_range


def test_phases_switch_forward_and_back(env, reward_fn):
    """Hand-built states either side of each threshold, crossing it both ways."""
    tol = env.config.push_y_tolerance
    eps = 5e-4
    pointing = -math.pi / 2
    states = np.stack(
        [
            _x([0, 0, INSERT_HEIGHT + eps], pointing),  # 0: above the height threshold at the opening
            _x([0, 0, INSERT_HEIGHT - eps], pointing),  # 1: below it: inserted
            _x([0, PUSH_DISTANCE - tol - eps, SEATED_HEIGHT], pointing),  # 2: pushed, not yet far enough
            _x([0, PUSH_DISTANCE - tol + eps, SEATED_HEIGHT], pointing),  # 3: within the y tolerance
            _x([0, PUSH_DISTANCE + tol - eps, SEATED_HEIGHT], 0.0),  # 4: rotated at the goal
            _x([0.12, 0.02, SEATED_HEIGHT], pointing),  # 5: low enough, but outside the cavity
        ]
    )
    reward, aux = reward_fn(jnp.asarray(states), jnp.asarray(states), jnp.zeros((len(states), 6)))
    phase, reward = np.asarray(aux["phase"]), np.asarray(reward)
    np.testing.assert_array_equal(phase, [0, 1, 1, 2, 2, 0])
    assert np.asarray(aux["success"]).tolist() == [False, False, False, False, True, False]
    # Forward switches (0 -> 1, 2 -> 3) jump the reward up; going back (1 -> 0, 3 -> 2) is the reverse.
    assert reward[1] > reward[0] + 1.0 and reward[3] > reward[2] + 1.0
    # Regress: the same states visited in reverse order give the earlier phases again.
    back, aux_back = reward_fn(jnp.asarray(states[[3, 2, 1, 0]]), jnp.asarray(states[[3, 2, 1, 0]]), jnp.zeros((4, 6)))
    np.testing.assert_array_equal(np.asarray(aux_back["phase"]), [2, 1, 1, 0])
    np.testing.assert_allclose(np.asarray(back), reward[[3, 2, 1, 0]], rtol=1e-6)


def _adversarial_states(env, region, n, rng):
    """States in a switching region: random; at the earlier phase's own goal (its terms near zero, the next
    phase's far from theirs); half a turn from the final goal. Previous poses near or anywhere; velocities
    zero or random."""
    tol = env.config.push_y_tolerance
    y_range = CAVITY_Y if region == "cavity" else (PUSH_DISTANCE - tol, PUSH_DISTANCE + tol)
    p = np.stack([rng.uniform(*CAVITY_X, n), rng.uniform(*y_range, n), rng.uniform(BASE_HEIGHT, INSERT_HEIGHT, n)], -1)
    keys = jax.random.split(jax.random.PRNGKey(len(region)), 2)
    rot = np.array(jax.vmap(lambda k: jaxlie.SO3.sample_uniform(k).as_matrix())(jax.random.split(keys[0], n)))
    axes = rng.normal(size=(n, 3))
    half_turns = np.asarray(
        jax.vmap(lambda a: jaxlie.SO3.exp(a).as_matrix())(
            jnp.asarray(math.pi * axes / np.linalg.norm(axes, axis=-1, keepdims=True), jnp.float32)
        )
    )
    q = n // 4
    # The earlier phase's goal: seated under the opening (insertion) or at the end of the channel (push).
    p[q : 2 * q] = [0.0, 0.0 if region == "cavity" else PUSH_DISTANCE, SEATED_HEIGHT]
    p[q : 2 * q, :2] += rng.normal(0, 0.0005, (q, 2))
    rot[q : 2 * q] = np.asarray(jaxlie.SO3.from_z_radians(-math.pi / 2).as_matrix())
    rot[2 * q : 3 * q] = half_turns[2 * q : 3 * q]
    x = np.concatenate([p - [0, PUSH_DISTANCE, SEATED_HEIGHT], rot.reshape(n, 9)], -1).astype(np.float32)
    near = x[:, :3] + rng.normal(0, 0.005, (n, 3))
    far = rng.uniform(-0.2, 0.2, (n, 3))
    prev_rot = np.array(
        jax.vmap(lambda k: jaxlie.SO3.sample_uniform(k).as_matrix())(jax.random.split(keys[1], n))
    ).reshape(n, 9)
    prev_rot[::2] = x[::2, 3:]
    prev = np.concatenate([np.where(rng.random((n, 1)) < 0.5, near, far), prev_rot], -1).astype(np.float32)
    qvel = np.where(rng.random((n, 1)) < 0.5, 0.0, rng.normal(0, 1.0, (n, 6))).astype(np.float32)
    return x, prev, qvel


@pytest.mark.parametrize("region", ["cavity", "goal_band"])
def test_forward_switch_never_lowers_the_reward(env, terms_fn, region):
    """Wherever a forward switch can happen (inserted: anywhere in the cavity below the height threshold;
    and the band around the goal's y), with any rotation, velocity and previous pose, the reward in the
    state's phase is at least the reward the same transition would get in any earlier phase."""
    n = 4000
    x, prev, qvel = _adversarial_states(env, region, n, np.random.default_rng(len(region)))
    phase = np.asarray(jax.vmap(env.phase)(jnp.asarray(x[:, :3])))
    assert (phase == 2).all() if region == "goal_band" else ((phase >= 1).all() and (phase == 1).mean() > 0.9)
    by_phase = []
    for k in range(3):
        terms = terms_fn(jnp.asarray(x), jnp.asarray(prev), jnp.asarray(qvel), jnp.full(n, k))
        by_phase.append(np.minimum(sum(np.asarray(v) for v in terms.values()), 0.0) + float(env.phase_offsets[k]))
    by_phase = np.stack(by_phase)
    mine = by_phase[phase, np.arange(n)]
    closest = []
    for k in range(2):
        earlier = phase > k
        drop = by_phase[k, earlier] - mine[earlier]
        assert (drop <= 1e-4).all(), f"reward drops by up to {drop.max():.3f} on a switch from phase {k}"
        closest.append(drop.max())
    # The constants are not needlessly large: the adversarial states come within a few units of a drop.
    assert max(closest) > -12.0, closest


def test_phase_constants_are_the_stated_bounds(env):
    """C_push = -(5 f(farthest corner of the cavity from the push goal) + 2 * 0.5): the goal moves, its
    rotation does not. C_rotation = -(10 pi^2 / 3 + 2 * 0.5): the goal turns, its position does not."""
    corners = np.array(list(itertools.product(CAVITY_X, CAVITY_Y, (BASE_HEIGHT, INSERT_HEIGHT))))
    e = np.linalg.norm(corners - [0, PUSH_DISTANCE, SEATED_HEIGHT], axis=-1).max()
    expected = [-(5 * _funnel(e) + 1.0), -(10 * math.pi**2 / 3 + 1.0)]
    np.testing.assert_allclose(env.phase_constants(), expected, rtol=1e-5)
    np.testing.assert_allclose(env.phase_offsets, [expected[0] + expected[1], expected[1], 0.0], rtol=1e-5)


def test_reward_terms_match_their_formulas(env, terms_fn, reward_fn):
    tilt, prev_tilt = 0.2, 0.25
    x = _x([0.003, PUSH_DISTANCE - 0.04, SEATED_HEIGHT + 0.002], -math.pi / 2, tilt)
    prev = _x([0.003, PUSH_DISTANCE - 0.045, SEATED_HEIGHT + 0.002], -math.pi / 2, prev_tilt)
    qvel = np.array([0.05, 0.08, -0.01, 0.1, 0.0, 0.4], np.float32)
    terms = terms_fn(jnp.asarray(x[None]), jnp.asarray(prev[None]), jnp.asarray(qvel[None]), jnp.ones(1, int))
    terms = {k: float(v[0]) for k, v in terms.items()}
    e, e_prev = np.linalg.norm(x[:3]), np.linalg.norm(prev[:3])  # push phase: its goal is the final position
    np.testing.assert_allclose(terms["pos"], -5 * _funnel(e), rtol=1e-5)
    # Tilted by phi about the foot's axis from the push goal Rz(-90): |omega_err| = phi.
    np.testing.assert_allclose(terms["rot"], -10 * tilt**2 / 3, rtol=1e-4)
    np.testing.assert_allclose(terms["joint"], -5 * np.mean(qvel**2), rtol=1e-5)
    np.testing.assert_allclose(terms["align"], -2 * math.sin(tilt / 2), rtol=1e-4)  # -|z_cur - z_goal|
    np.testing.assert_allclose(terms["pos_progress"], np.clip(5 * (e_prev - e), -0.5, 0.5), rtol=1e-4)
    np.testing.assert_allclose(terms["rot_progress"], np.clip((prev_tilt**2 - tilt**2) / 3, -0.5, 0.5), rtol=1e-3)
    assert terms["pos_progress"] > 0 and terms["rot_progress"] > 0  # progress is rewarded
    # The total: min(sum, 0) plus the rotation phase's constant (the phase here is push).
    reward, aux = reward_fn(jnp.asarray(x[None]), jnp.asarray(prev[None]), jnp.asarray(qvel[None]))
    assert int(aux["phase"][0]) == 1
    np.testing.assert_allclose(float(reward[0]), min(sum(terms.values()), 0.0) + env.phase_constants()[1], rtol=1e-5)
    # The progress terms are clipped to +-0.5; the absorbing reward at the goal is 3.
    far = _x([0.003, -0.04, 0.05], 0.0, 1.5)
    terms = terms_fn(jnp.asarray(x[None]), jnp.asarray(far[None]), jnp.asarray(qvel[None]), jnp.ones(1, int))
    assert float(terms["pos_progress"][0]) == 0.5
    goal = _x([0, PUSH_DISTANCE, SEATED_HEIGHT], 0.0)
    reward, aux = reward_fn(jnp.asarray(goal[None]), jnp.asarray(goal[None]), jnp.zeros((1, 6)))
    assert bool(aux["success"][0]) and float(reward[0]) == 3.0


def test_expert_goes_through_the_three_phases_in_order(results):
    rows = ROWS["expert"]
    phase, reward = results["phase"][rows], results["reward"][rows]
    for ph, r in zip(phase, reward):
        # Insertion, then push, then rotation, in that order ...
        firsts = [np.argmax(ph == k) for k in range(3)]
        assert (ph == 1).any() and (ph == 2).any() and firsts[1] < firsts[2]
        # ... and each forward switch along the way raises the reward.
        ups = np.nonzero(np.diff(ph) > 0)[0]
        assert (r[ups + 1] > r[ups]).all()


def test_the_twist_lock(results):
    obs, phase = results["obs"], results["phase"]
    # At the opening the channel stops a turn after a few degrees.
    assert np.abs(_yaw(obs[TWIST_AT_OPENING]) + math.pi / 2).max() < math.radians(10)
    # Turned at the goal, it cannot come out: pulled up at 5 N its foot stays under layer 2.
    assert _hole_pos(obs[LIFT_LOCKED])[:, 2].max() < INSERT_HEIGHT
    assert (phase[LIFT_LOCKED] == 2).all()
    # Pushed along the channel, it stops where the shaft meets the end of the slot: the goal's y.
    y = _hole_pos(obs[PUSH])[:, 1]
    assert abs(y[-1] - PUSH_DISTANCE) < 0.002 and y.max() < PUSH_DISTANCE + 0.002
    assert phase[PUSH, 0] == 1 and phase[PUSH, -1] == 2
    # Pushed down onto layer 2 at full speed: rests on it.
    foot_bottom = _hole_pos(obs[ON_ROOF])[:, 2] - FOOT_HALF_HEIGHT
    assert foot_bottom.min() > -0.001 and results["metrics"]["contact_force"][ON_ROOF, -1] > 1.0


def test_physics_fault_keeps_the_state_and_ends_the_episode(results):
    check_fault_row(results)
