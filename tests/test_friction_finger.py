"""The variable-friction hand: shapes in the other action and goal modes, the sliding kinematics against
docs/methods.md §7, friction switching, the expert in the workspace, rewards on hand-built states,
infeasible ends and faults, and the categorical PPO head on this env.

Shapes, jit, determinism, finiteness and the expert's success in the default modes are tests/test_envs.py's,
on the same batch: every physics test here reads the rows of one jitted batched rollout
(tests/finger_helpers.py).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from finger_helpers import (
    EXPERT,
    INFEASIBLE_ROW,
    NAN_ROW,
    ROWS,
    SLIDE_DOWN_RIGHT,
    SLIDE_UP_LEFT,
    SLIDE_UP_RIGHT,
    task_fixtures,
)

import envs
from envs.friction_finger import JOINTS, LEFT, RIGHT, FrictionFinger, contact_geometry, flat_configuration, wrap_quarter

NAME = "friction_finger"
KINEMATIC_STEPS = 8  # of a constant slide, well inside the workspace
METRICS = ("success", "distance", "angle_error", "nan_resets", "infeasible")


env, rollout = task_fixtures()
pytestmark = pytest.mark.xdist_group(NAME)  # with test_envs.py's checks of the task: one worker builds its batch


# -------------------------------------------------------------------- protocol and shapes
def test_actions_are_joint_deltas():
    assert envs.action_kind(NAME) == "joint_delta"


# The default modes (discrete, position: 4 actions, 14 observations) are the conformance test's.
@pytest.mark.parametrize(
    "discrete,goal,action_size,obs_size", [(False, "position", 2, 14), (True, "pose", 4, 16), (False, "pose", 2, 16)]
)
def test_shapes_in_the_other_modes(discrete, goal, action_size, obs_size):
    env = envs.make(NAME, discrete=discrete, goal=goal)
    assert env.action_size == action_size and env.observation_size == obs_size
    s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    s2 = jax.eval_shape(env.step, s, jnp.zeros(action_size))
    assert s2.obs.shape == (obs_size,) and s2.reward.shape == () and s2.done.shape == ()
    assert all(s2.metrics[m].shape == () for m in METRICS)
    assert all(s2.obs.dtype == v.dtype for v in (s.obs, s2.reward, s2.done))  # every array float


def test_bad_goal_mode():
    with pytest.raises(ValueError, match="goal 'orientation': must be one of 'position', 'pose'"):
        envs.make(NAME, goal="orientation")


def test_continuous_action_picks_the_leader_by_magnitude():
    env = envs.make(NAME, discrete=False)
    leader, turn = env.decode_action(jnp.array([0.3, -0.8]))
    assert int(leader) == RIGHT and float(turn) == pytest.approx(-0.8 * env.config.step_angle)
    leader, turn = env.decode_action(jnp.array([-2.0, 0.5]))  # clipped to [-1, 1]
    assert int(leader) == LEFT and float(turn) == pytest.approx(-env.config.step_angle)


def test_reset_samples_valid_grips(env):
    """Starts and goals over the workspace are feasible grips, the goal away from the start."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 256))
    q = np.asarray(states.data.qpos)
    assert not np.asarray(states.done).any() and np.isfinite(np.asarray(states.obs)).all()
    assert np.asarray(states.metrics["distance"]).min() >= env.config.min_goal_distance
    gaps, _ = jax.vmap(contact_geometry)(q[:, :2], q[:, 2:4], q[:, 4])
    assert np.abs(np.asarray(gaps)).max() < 1e-4  # both fingers touch, neither penetrates
    # Spread over the workspace: object x over 40 mm, y over 30 mm, both flat fingers.
    assert np.ptp(q[:, 2]) > 0.04 and np.ptp(q[:, 3]) > 0.03
    assert 0.3 < np.asarray(states.info["flat_finger"]).mean() < 0.7


# -------------------------------------------------------------------- physics
@pytest.mark.parametrize("row,leader", [(SLIDE_UP_RIGHT, LEFT), (SLIDE_DOWN_RIGHT, LEFT), (SLIDE_UP_LEFT, RIGHT)])
def test_sliding_follows_the_kinematics(rollout, row, leader):
    """The object turns rigidly with the high-friction leader about its joint, docs/methods.md §7's
    (x', y') = (-(y - y_J), x - x_J) theta', and slides along the low-friction follower.

    Tolerance 0.25 mm per 2 deg step (the step moves the object about 2 mm): the contacts are soft
    (5 ms time constant), so the stuck contact creeps by about 0.05-0.1 mm a step under the grip force."""
    first, (q, *_) = rollout
    q = np.concatenate([first.data.qpos[row][None], q[row]])[: KINEMATIC_STEPS + 1]
    joint = np.asarray(JOINTS[leader])
    for t in range(KINEMATIC_STEPS):
        dtheta = q[t + 1, leader] - q[t, leader]
        assert abs(dtheta) > math.radians(0.5)  # the leader really turns (the first step lags)
        c, s = math.cos(dtheta), math.sin(dtheta)
        predicted = joint + np.array([[c, -s], [s, c]]) @ (q[t, 2:4] - joint)
        assert np.linalg.norm(q[t + 1, 2:4] - predicted) < 2.5e-4, t
        assert abs((q[t + 1, 4] - q[t, 4]) - dtheta) < math.radians(0.5)  # the object turns with the leader

    # Where the object lies along each finger (its centre, in the finger's frame): fixed on the leader,
    # sliding along the follower.
    def along(qpos):
        return np.array([(qpos[2:4] - JOINTS[f]) @ [math.cos(qpos[f]), math.sin(qpos[f])] for f in (LEFT, RIGHT)])

    moved = np.abs(along(q[-1]) - along(q[0]))
    assert moved[leader] < 5e-4 and moved[1 - leader] > 5e-3, moved


def test_friction_state_in_obs(rollout):
    _, (_, obs, *_) = rollout
    assert np.array_equal(obs[SLIDE_UP_RIGHT, 0, 10:12], [1.0, 0.0])  # left high, right low
    assert np.array_equal(obs[SLIDE_UP_LEFT, 0, 10:12], [0.0, 1.0])


def test_driving_into_the_joint_limit_ends_cleanly(rollout):
    """A constant slide leaves the workspace: done once, with one infeasible metric, then frozen."""
    _, (q, obs, reward, done, m) = rollout
    for row in (SLIDE_UP_RIGHT, SLIDE_DOWN_RIGHT, SLIDE_UP_LEFT):
        assert done[row].any(), row
        t = int(np.argmax(done[row]))
        assert done[row, t:].all() and m["infeasible"][row].sum() == 1 and m["infeasible"][row, t] == 1
        assert reward[row, t] == envs.default_config(NAME).failure_reward and (reward[row, t + 1 :] == 0).all()
        assert (q[row, t:] == q[row, t]).all()  # frozen after the end
        assert np.isfinite(obs[row]).all()


def test_infeasible_start_is_done_without_nan(rollout):
    first, (q, obs, reward, done, m) = rollout
    assert first.done[INFEASIBLE_ROW] == 1 and first.metrics["infeasible_contact_lost"][INFEASIBLE_ROW] == 1
    assert done[INFEASIBLE_ROW].all() and np.isfinite(obs[INFEASIBLE_ROW]).all()
    assert m["success"][INFEASIBLE_ROW].sum() == 0


def test_nan_fault_resets_to_last_good_state(rollout):
    first, (q, obs, reward, done, m) = rollout
    assert m["nan_resets"][NAN_ROW, 0] == 1 and m["nan_resets"][NAN_ROW].sum() == 1
    assert done[NAN_ROW, 0] == 1 and np.isfinite(obs[NAN_ROW]).all() and np.isfinite(q[NAN_ROW]).all()
    np.testing.assert_array_equal(q[NAN_ROW, 0], first.data.qpos[NAN_ROW])


def test_expert_stays_in_the_workspace(rollout):
    _, (_, _, _, done, _) = rollout
    rows = [i for i, r in enumerate(ROWS) if r[0] == EXPERT]
    assert done[rows].sum() == 0  # never driven into a joint limit or out of contact here


@pytest.mark.parametrize("flat", [LEFT, RIGHT])
@pytest.mark.parametrize("discrete", [True, False])
def test_pose_expert_hands_over_to_the_goal_finger_and_turns_to_the_angle(flat, discrete):
    """On the goal, the pose expert makes the goal's flat finger lead (the object lies flat on the leader,
    so that finger's angle is the object's) and turns it toward the goal angle; off the goal it plans as
    the position expert does."""
    env = envs.make(NAME, goal="pose", discrete=discrete)
    expert = envs.make_expert(NAME, env)
    center, angle, theta_other, _ = flat_configuration(flat, jnp.deg2rad(90.0), 0.06)
    theta = jnp.stack([jnp.deg2rad(90.0), theta_other] if flat == LEFT else [theta_other, jnp.deg2rad(90.0)])
    s = env.reset(jax.random.PRNGKey(0))
    for goal_offset, turn_sign in ((math.radians(3.0), 1.0), (-math.radians(3.0), -1.0)):
        info = {
            **s.info,
            "goal_pos": center,
            "goal_angle": angle + goal_offset,
            "flat_finger": jnp.asarray(flat),
            "leader": jnp.asarray(1 - flat),
        }  # the other finger led up to here
        _, action = expert.act({}, env.state_at(theta, center, angle, info))
        leader, turn = env.decode_action(action)
        assert int(leader) == flat and float(turn) * turn_sign > 0, (goal_offset, action)
    far = {**info, "goal_pos": center + jnp.array([0.0, 0.03])}  # 30 mm away: the position plan's leader
    _, action = expert.act({}, env.state_at(theta, center, angle, far))
    _, position_action = envs.make_expert(NAME, env).act(
        {}, envs.make(NAME, discrete=discrete).state_at(theta, center, angle, {k: v for k, v in far.items()})
    )
    np.testing.assert_array_equal(np.asarray(action), np.asarray(position_action))


# -------------------------------------------------------------------- rewards on hand-built states
def _at_goal_offset(env, offset_m, angle_offset_rad):
    """A feasible grip with the goal placed `offset_m` along x and `angle_offset_rad` off the object."""
    center, angle, theta_other, _ = flat_configuration(LEFT, jnp.deg2rad(85.0), 0.055)
    s = env.reset(jax.random.PRNGKey(0))
    info = {**s.info, "goal_pos": center + jnp.array([offset_m, 0.0]), "goal_angle": angle + angle_offset_rad}
    return env.state_at(jnp.stack([jnp.deg2rad(85.0), theta_other]), center, angle, info)


@pytest.mark.parametrize("goal", ["position", "pose"])
@pytest.mark.parametrize("offset,angle_deg", [(0.007, 3.0), (0.012, 3.0), (0.007, 7.0), (0.0, 44.0)])
def test_reward_formulas(goal, offset, angle_deg):
    sparse, dense = (
        FrictionFinger(envs.default_config(NAME).__class__(goal=goal, dense_reward=dr)) for dr in (False, True)
    )
    a = math.radians(angle_deg)
    error = abs(math.remainder(a, math.pi / 2))  # the square repeats every quarter turn
    success = offset <= 0.01 and (goal == "position" or error <= math.radians(5.0))
    for env in (sparse, dense):
        s = _at_goal_offset(env, offset, a)
        m = {k: float(v) for k, v in s.metrics.items()}
        assert m["distance"] == pytest.approx(offset, abs=1e-6)
        assert m["angle_error"] == pytest.approx(error, abs=1e-5)
        assert m["success"] == float(success)
        assert float(s.obs[-1]) == float(success)  # on_goal
        # The reward a step would give in this state (state_at zeroes the reset's own).
        terms = env.reward_terms(jnp.asarray(offset), jnp.asarray(error), jnp.asarray(success))
        if env is sparse:
            assert float(sum(terms.values())) == (0.0 if success else -1.0)
        else:
            expected = -offset / 0.1 - (error / (math.pi / 4) if goal == "pose" else 0.0)
            assert float(sum(terms.values())) == pytest.approx(expected, abs=1e-6)
            assert m["reward_distance"] == pytest.approx(-offset / 0.1, abs=1e-6)


def test_wrap_quarter():
    assert float(wrap_quarter(jnp.asarray(math.radians(88.0)))) == pytest.approx(math.radians(-2.0), abs=1e-6)
    assert float(wrap_quarter(jnp.asarray(math.radians(-46.0)))) == pytest.approx(math.radians(44.0), abs=1e-6)


# -------------------------------------------------------------------- the categorical PPO head
def test_categorical_distribution():
    from rlfd.agents.distributions import CategoricalDistribution

    dist = CategoricalDistribution(4)
    logits = jnp.array([[0.0, 1.0, -1.0, 2.0], [0.0, 0.0, 0.0, 0.0]])
    onehot = jax.nn.one_hot(jnp.array([3, 1]), 4)
    np.testing.assert_allclose(
        dist.log_prob(logits, onehot), jax.nn.log_softmax(logits)[jnp.arange(2), jnp.array([3, 1])], rtol=1e-6
    )
    p = jax.nn.softmax(logits)
    np.testing.assert_allclose(dist.entropy(logits, None), -(p * jnp.log(p)).sum(-1), rtol=1e-6)
    assert float(dist.entropy(logits, None)[1]) == pytest.approx(math.log(4))
    np.testing.assert_array_equal(dist.mode(logits)[0], [0, 0, 0, 1])
    samples = dist.sample(jnp.broadcast_to(logits[0], (20000, 4)), jax.random.PRNGKey(0))
    assert samples.dtype == jnp.float32 and set(np.unique(np.asarray(samples.sum(-1)))) == {1.0}
    np.testing.assert_allclose(samples.mean(0), p[0], atol=0.015)
    np.testing.assert_array_equal(dist.postprocess(onehot), onehot)


def test_ppo_updates_with_the_categorical_head_raise_the_rewarded_actions_probability(env):
    """Brax's generate_unroll and compute_ppo_loss run with the discrete networks on this env: a near-uniform
    first policy (entropy ~ log 4), finite loss and gradients, and a few Adam steps on the PPO loss learn
    what the reward pays for. The rollout's reward is replaced by "took action 0" (discount 0, so each
    step's advantage is its own reward less the value), a signal whose right update is known: the
    probability of action 0 on the rollout's observations must rise and the other three fall."""
    import functools

    import optax
    from brax.training import acting
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import losses as ppo_losses
    from brax.training.agents.ppo import networks as ppo_networks

    from envs.wrappers import AutoResetEnv, VmapEnv
    from rlfd.agents.networks import make_networks
    from rlfd.config import TrainConfig

    config = TrainConfig(env="friction_finger", policy_hidden=(32, 32), value_hidden=(32, 32))
    networks = make_networks(config, env.observation_size, env.action_size, discrete=True)
    k_policy, k_value, k_env, k_unroll, k_loss = jax.random.split(jax.random.PRNGKey(0), 5)
    params = ppo_losses.PPONetworkParams(
        policy=networks.policy_network.init(k_policy), value=networks.value_network.init(k_value)
    )
    train_env = VmapEnv(AutoResetEnv(env, 100))
    optimizer = optax.adam(3e-3)

    @jax.jit
    def update():
        normalizer = running_statistics.init_state(jax.ShapeDtypeStruct((env.observation_size,), jnp.float32))
        state = train_env.reset(jax.random.split(k_env, 16))
        normalizer = running_statistics.update(normalizer, state.obs)
        policy = ppo_networks.make_inference_fn(networks)((normalizer, params.policy))
        _, data = acting.generate_unroll(
            train_env, state, policy, k_unroll, 8, extra_fields=("truncation", "episode_end", "episode_success")
        )
        data = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), data)  # [envs, time], as rlfd/agents/ppo.py passes it
        data = data._replace(reward=data.action[..., 0])
        loss = functools.partial(
            ppo_losses.compute_ppo_loss,
            ppo_network=networks,
            entropy_cost=1e-2,
            discounting=0.0,
            reward_scaling=1.0,
            gae_lambda=0.95,
            clipping_epsilon=0.2,
            normalize_advantage=True,
        )

        def sgd_step(carry, key):
            p, opt_state = carry
            (total, _), grads = jax.value_and_grad(loss, has_aux=True)(p, normalizer, data, key)
            updates, opt_state = optimizer.update(grads, opt_state)
            return (optax.apply_updates(p, updates), opt_state), (total, grads)

        (trained, _), (totals, grads) = jax.lax.scan(
            sgd_step, (params, optimizer.init(params)), jax.random.split(k_loss, 10)
        )

        def probabilities(p):
            return jax.nn.softmax(networks.policy_network.apply(normalizer, p.policy, data.observation)).mean((0, 1))

        logits = networks.policy_network.apply(normalizer, params.policy, data.observation)
        entropy = networks.parametric_action_distribution.entropy(logits, None).mean()
        return totals, grads, entropy, data.action, probabilities(params), probabilities(trained)

    totals, grads, entropy, actions, before, after = update()
    assert np.isfinite(np.asarray(totals)).all()
    assert all(np.isfinite(np.asarray(g)).all() for g in jax.tree.leaves(grads))
    assert abs(float(entropy) - math.log(4)) < 0.1
    assert set(np.unique(np.asarray(actions).sum(-1))) == {1.0}  # one-hot actions in the rollout
    before, after = np.asarray(before), np.asarray(after)
    assert after[0] > before[0] + 0.05, (before, after)
    assert (after[1:] < before[1:]).all(), (before, after)


# -------------------------------------------------------------------- the goal-conditioned task
def test_the_goal_conditioned_observation_ends_with_the_goal_and_holds_nothing_else_of_it():
    from envs.goal_task import is_goal_task

    default, conditioned = envs.make(NAME), envs.make(NAME, observation="goal_conditioned")
    assert not is_goal_task(default) and is_goal_task(conditioned)
    assert conditioned.goal_size == 2 and conditioned.goal_epsilon == 0.01 and conditioned.observation_size == 10
    a, b = default.reset(jax.random.PRNGKey(7)), conditioned.reset(jax.random.PRNGKey(7))
    np.testing.assert_array_equal(b.obs[-2:], b.info["goal_pos"])
    np.testing.assert_array_equal(b.obs[:6], a.obs[:6])  # joints, object position, 4 x its angle
    np.testing.assert_array_equal(b.obs[6:8], a.obs[10:12])  # friction state
    np.testing.assert_array_equal(conditioned.achieved_goal(b), b.data.qpos[2:4])
    for bad, why in [
        ({"goal": "pose"}, "takes position goals"),
        ({"dense_reward": True}, "sparse goal term only"),
        ({"terminate_on_success": True}, "relabelling needs False"),
    ]:
        with pytest.raises(ValueError, match=why):
            envs.make(NAME, observation="goal_conditioned", **bad)


def test_a_relabelled_reward_is_the_hands_own_for_the_new_goal_failures_included(rollout):
    """Every step of the batch's rows, stored as a replay ring and relabelled with future goals (HER): the
    relabelled reward equals the reward the goal-conditioned hand computes for that step's state under the
    new goal (the goal enters a step only through its evaluation, `_evaluate`, not the physics), and an
    infeasible end keeps its failure_reward whatever the goal."""
    from brax.training.types import Transition

    from rlfd.agents.relabel import Relabeller, episode_last_step
    from rlfd.agents.replay import RingBuffer

    first, (qpos, _, reward, done, metrics) = rollout
    task = envs.make(NAME, observation="goal_conditioned")
    rows, steps = reward.shape
    failed_after = jnp.asarray(done, bool)  # terminate_on_success is False: done is failure
    failed_before = jnp.concatenate([jnp.asarray(first.info["failed"])[:, None], failed_after[:, :-1]], axis=1)
    goal = jnp.broadcast_to(jnp.asarray(first.info["goal_pos"])[:, None], (rows, steps, 2))
    obs = jnp.concatenate([jnp.zeros((rows, steps, 8)), goal], -1)  # only the goal's entries matter here
    weight = jax.vmap(jax.vmap(lambda f: task.goal_reward_weight(_failed_state(f))))(failed_after)
    extras = {
        "truncation": jnp.zeros((rows, steps)),
        "achieved_goal": jnp.asarray(qpos)[..., 2:4],
        "goal_reward_weight": weight,
        "episode_last": episode_last_step(jnp.asarray(done)),
    }
    ring_rows = Transition(
        obs,
        jnp.zeros((rows, steps, 4)),
        jnp.asarray(reward),
        1.0 - jnp.asarray(done),
        obs,
        {"state_extras": extras, "policy_extras": {}},
    )
    example = jax.tree.map(lambda x: x[0, 0], ring_rows)
    ring = RingBuffer(rows, rows, steps, example)
    replay = ring.insert(ring.init(), ring_rows)
    row, step = (x.ravel() for x in jnp.meshgrid(jnp.arange(rows), jnp.arange(steps), indexing="ij"))
    relabeller = Relabeller("future", task, goal_start=8, ratio=1.0)
    batch, _ = jax.jit(relabeller.relabel, static_argnums=0)(
        ring, replay, ring.at(replay, row, step), row, step, jax.random.PRNGKey(0)
    )
    new_goal = batch.observation[:, 8:]

    def own_reward(r, t, g):
        """The hand's evaluation of step t's state of row r, with the goal g."""
        info = jax.tree.map(lambda x: jnp.asarray(x)[r], first.info)
        info = {**info, "goal_pos": g, "failed": failed_before[r, t]}
        data = task._data0.replace(qpos=jnp.asarray(qpos)[r, t])
        return task._evaluate(data, info, jnp.asarray(metrics["nan_resets"])[r, t] > 0).reward

    own = jax.jit(jax.vmap(own_reward))
    np.testing.assert_array_equal(own(row, step, goal[row, step]), np.asarray(reward).ravel())  # as stepped
    relabelled = np.asarray(own(row, step, new_goal))
    np.testing.assert_array_equal(batch.reward, relabelled)
    values = set(np.unique(relabelled).tolist())
    assert {task.config.failure_reward, -1.0, 0.0} <= values, values
    hits = (relabelled == 0) & (np.asarray(reward).ravel() == -1)
    assert hits.sum() > 50  # goals the rows did not reach before: the hindsight signal


def _failed_state(failed):
    """A stand-in state holding only what goal_reward_weight reads."""
    return envs.State(data=None, obs=None, reward=None, done=None, metrics={}, info={"failed": failed})
