"""Velocity tasks' base policies and residual strategies (seed 002): additive and combined start as the
base, refined acts alone, the linear base closes the error, the DMP base reproduces its demonstration."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.velocity_task import observed_pose
from rlfd.agents.ppo import PPO
from rlfd.config import ConfigError, TrainConfig, resolve, validate
from rlfd.experiment import build
from rlfd.priors import bases
from rlfd.residual import ResidualEnv, VelocityComposer

# The module's fixtures are built once: all its tests run on one xdist worker.
pytestmark = pytest.mark.xdist_group("strategies")


@pytest.fixture(scope="module")
def box():
    return envs.make("box_insertion_2d")


def _config(**kw) -> TrainConfig:
    c = resolve(
        TrainConfig(
            env="box_insertion_2d",
            num_envs=8,
            num_minibatches=2,
            unroll_length=4,
            num_timesteps=64,
            num_evals=2,
            eval_episodes=4,
            **kw,
        )
    )
    validate(c)
    return c


@pytest.mark.parametrize("strategy", ["additive", "combined"])
def test_stack_equals_base_at_initialisation(box, strategy):
    """PPO's initial policy (zero-initialised mean) adds nothing: the first steps are the base's own."""
    config = _config(base="linear", strategy=strategy, episode_length=4)  # a short warm-up: a small compile
    env = build(config).env
    ppo = PPO(config, env)
    state = ppo.init(jax.random.PRNGKey(0))
    policy = ppo.make_policy((state.normalizer, state.params.policy), deterministic=True)
    base = bases.LinearBase(box.action_limit, box.goal_rotation, config.linear_gain)

    @jax.jit
    def both(key):
        def step(carry, _):  # a scan, not an unrolled loop: one copy of each step to compile
            s, raw = carry
            action = policy(s.obs, key)[0]
            _, a_b = base.act(None, raw.obs, raw.info)
            return (env.step(s, action), box.step(raw, a_b)), action

        (s, raw), actions = jax.lax.scan(step, (env.reset(key), box.reset(key)), None, length=3)
        return actions, s.data.qpos, raw.data.qpos

    actions, qpos, qpos_base = both(jax.random.PRNGKey(1))
    assert np.all(np.asarray(actions) == 0.0)
    np.testing.assert_array_equal(np.asarray(qpos), np.asarray(qpos_base))


def test_compose_and_observation(box):
    limit = np.asarray(box.action_limit)
    a_b = jnp.array([0.05, 0.0, -0.02, 0.0, 0.3, 0.0])
    act = jnp.array([0.5, -2.0, 0.0, 0.0, 1.0, -0.1])  # -2 is clipped to -1
    additive = VelocityComposer(box.action_limit, "additive", residual_scale=0.5)
    np.testing.assert_allclose(additive.compose(a_b, act, {}), a_b + 0.5 * np.clip(act, -1, 1) * limit, rtol=1e-6)
    refined = VelocityComposer(box.action_limit, "refined")
    np.testing.assert_allclose(refined.compose(a_b, act, {}), np.clip(act, -1, 1) * limit, rtol=1e-6)
    # combined sees [s, clock, a_b / limit]; additive [s, clock]
    base = bases.LinearBase(box.action_limit, box.goal_rotation)
    s_add = ResidualEnv(box, base, VelocityComposer(box.action_limit, "additive")).reset(jax.random.PRNGKey(0))
    s_comb = ResidualEnv(box, base, VelocityComposer(box.action_limit, "combined")).reset(jax.random.PRNGKey(0))
    n = box.observation_size
    assert s_add.obs.shape == (n + 1,) and s_comb.obs.shape == (n + 7,)
    np.testing.assert_allclose(s_comb.obs[n + 1 :], s_comb.info["base_action"] / box.action_limit, rtol=1e-6)
    assert float(s_add.obs[n]) == 1.0  # the clock starts full


def test_linear_base_closes_the_error(box):
    """clip(K error): toward the goal on every axis, and saturated at the limits far away."""
    base = bases.LinearBase(box.action_limit, box.goal_rotation, gain=2.0)
    s = box.reset(jax.random.PRNGKey(4))
    qpos = jnp.array([0.02, 0.03, 0.2])  # x, z of the box and its angle about y, near the goal
    s = box.with_qpos(s, qpos)
    _, a = base.act(None, s.obs, s.info)
    p, rot = observed_pose(s.obs)
    np.testing.assert_allclose(a[:3], np.clip(-2.0 * np.asarray(p), -0.1, 0.1), atol=1e-6)
    assert float(a[4]) < 0  # rotates back toward 0 about y
    far = box.with_qpos(s, jnp.array([0.3, 0.4, 0.0]))
    _, a_far = base.act(None, far.obs, far.info)
    np.testing.assert_allclose(np.abs(np.asarray(a_far)[[0, 2]]), [0.1, 0.1], rtol=1e-6)


def test_dmp_base_reproduces_its_demonstration(box):
    """From the demo's own start, the DMP velocity base retraces the demonstrated path (cm) and seats the box."""
    expert = envs.make_expert("box_insertion_2d", box)
    key = jax.random.PRNGKey(12345)
    demo = bases.record_hole_frame_demo(box, expert, key, box.horizon)
    assert demo["success"] == 1
    base = bases.DMPVelocityBase(bases.fit_dmp(demo), box.action_limit, box.goal_rotation, box.dt)
    env = ResidualEnv(box, base, VelocityComposer(box.action_limit, "additive"), horizon=box.horizon)
    n = len(demo["times"])

    @jax.jit
    def run(k):
        s = env.reset(jax.random.split(k)[0])  # the demo's episode (record_hole_frame_demo's env key)

        def body(s, _):
            s = env.step(s, jnp.zeros(6))
            return s, (s.obs[:3], s.metrics["success"])

        return jax.lax.scan(body, s, None, length=n + 20)[1]

    positions, success = run(key)
    error = np.linalg.norm(np.asarray(positions[: n - 1]) - demo["positions"][1:], axis=1)
    assert error.max() < 0.01, error.max()
    assert np.any(np.asarray(success) > 0)


def test_strategy_flags_are_checked():
    for kw, words in [
        ({"env": "box_insertion_2d", "strategy": "refined", "base": "linear"}, "--base mlp"),
        ({"env": "box_insertion_2d", "base": "mlp"}, "--strategy refined"),
        ({"env": "peg_insertion", "strategy": "combined"}, "velocity task"),
        ({"env": "peg_insertion", "base": "msvf"}, "valid: none, dmp"),
        ({"env": "lrot", "env_config": ("horizn=3",)}, "horizon"),
        ({"env": "lrot", "env_config": ("horizon=abc",)}, "not a valid int"),
    ]:
        with pytest.raises(ConfigError, match=words):
            validate(TrainConfig(**kw))
    c = resolve(TrainConfig(env="lrot", env_config=("horizon=40",)))
    assert c.episode_length == 40
    assert resolve(TrainConfig(env="lrot", base="msvf")).num_demos == 15
    assert dataclasses.replace(c, strategy="refined").policy_layers == (512, 512)


def test_exported_msvf_policy_runs_on_the_field_it_was_trained_on(tmp_path):
    """The fitted MSVF travels with the exported policy: the loaded env's base acts bitwise as the
    trained one, with no refit, and a policy directory without it is refused by name."""
    from rlfd.policy import PolicyError, export_policy, load_policy

    config = _config(base="msvf", strategy="additive", num_demos=2, bc_epochs=1)
    experiment = build(config)
    ppo = PPO(config, experiment.env)
    state = ppo.init(jax.random.PRNGKey(0))
    export_policy(
        tmp_path / "policy",
        config,
        state.normalizer,
        state.params.policy,
        experiment.env.observation_size,
        experiment.env.action_size,
        None,
        {},
        msvf_policy=experiment.base_params,
    )
    loaded = load_policy(tmp_path / "policy")
    env = loaded.make_env()
    assert env.base.params.pullback == experiment.base_params.pullback == "inverse_jvp"
    obs = jax.vmap(experiment.env.env.reset)(jax.random.split(jax.random.PRNGKey(1), 8)).obs
    act = lambda base: np.asarray(jax.jit(jax.vmap(lambda o: base.act(base.init(o, None), o, None)[1]))(obs))
    loaded_actions = act(env.base)
    np.testing.assert_array_equal(loaded_actions, act(experiment.env.base))
    assert np.abs(loaded_actions).max() > 0  # a field, not zeros

    (tmp_path / "policy" / "base.msgpack").unlink()
    with pytest.raises(PolicyError, match="base.msgpack is listed in checksums.json but missing"):
        load_policy(tmp_path / "policy")
    sums = json.loads((tmp_path / "policy" / "checksums.json").read_text())
    del sums["sha256"]["base.msgpack"]
    (tmp_path / "policy" / "checksums.json").write_text(json.dumps(sums))
    with pytest.raises(PolicyError, match="lacks base.msgpack"):
        load_policy(tmp_path / "policy")


def test_evaluation_ends_an_episode_where_training_would(box):
    """An absorbing goal ends the episode (done): evaluation judges success there and sums the return
    up to that step, not over the steps a rollout keeps taking after it."""
    from rlfd import evaluation

    env = build(_config(base="dmp")).env
    zero = lambda obs: jnp.zeros(env.action_size)
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    length = 200
    out = jax.jit(lambda k: evaluation.evaluate(env, zero, k, length))(keys)

    def manual(key):
        _, (reward, metrics, done) = evaluation.rollout(env, zero, key, length, keep=lambda s: s.done)
        return reward, metrics["success"], done

    reward, success, done = map(np.asarray, jax.jit(jax.vmap(manual))(keys))
    first = [int(np.argmax(d > 0)) if np.any(d > 0) else length - 1 for d in done]
    assert any(np.any(d > 0) and f < length - 1 for d, f in zip(done, first))  # some episode ended early
    expected_return = np.mean([r[: f + 1].sum() for r, f in zip(reward, first)])
    np.testing.assert_allclose(float(out["return"]), expected_return, rtol=1e-5)
    assert float(out["return"]) != pytest.approx(float(reward.sum(axis=1).mean()))  # steps past done left out
    assert float(out["success"]) == pytest.approx(np.mean([s[f] for s, f in zip(success, first)]))


@dataclasses.dataclass(frozen=True)
class _OnePhase:
    """The residual env seen only through reset/step: AutoResetEnv then selects whole observed states."""

    env: ResidualEnv

    @property
    def action_size(self) -> int:
        return self.env.action_size

    def reset(self, rng):
        return self.env.reset(rng)

    def step(self, state, action):
        return self.env.step(state, action)


def test_auto_reset_runs_the_base_once_with_the_same_states(box):
    """The training env's auto-reset acts with the base on the kept state only: every observation, base
    state (a DMP's clock) and physics state equals the one of resetting through the observed reset."""
    from envs.wrappers import AutoResetEnv, VmapEnv

    env = build(_config(base="dmp", strategy="combined")).env
    two_phase, one_phase = VmapEnv(AutoResetEnv(env, 3)), VmapEnv(AutoResetEnv(_OnePhase(env), 3))
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    actions = jax.random.uniform(jax.random.PRNGKey(5), (7, 3, env.action_size), minval=-1.0, maxval=1.0)

    def run(train_env):
        def body(s, a):
            s = train_env.step(s, a)
            return s, (s.obs, s.info["base"], s.info["base_steps"], s.data.qpos, s.done)

        return jax.lax.scan(body, train_env.reset(keys), actions)[1]

    got, want = jax.jit(lambda: run(two_phase))(), jax.jit(lambda: run(one_phase))()
    assert float(want[-1].sum()) >= 4  # episodes of 3 steps: two ends per env in 7 steps
    assert not np.allclose(want[0][2], want[0][1])  # the DMP's clock moves the observation step to step
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-5, atol=1e-6)
