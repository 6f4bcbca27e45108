"""The PPO loop: it learns, it is a pure function of its key, seeds vmap, the untrained residual is zero."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from point_reach import PointReach

from envs.base import State
from rlfd.agents.ppo import PPO
from rlfd.config import TrainConfig, resolve


def _config(**kw):
    base = dict(
        num_envs=64,
        num_timesteps=64 * 10 * 4 * 12,
        episode_length=20,
        unroll_length=10,
        num_evals=4,
        num_minibatches=4,
        num_updates_per_batch=4,
        eval_episodes=64,
        learning_rate=1e-3,
        policy_hidden=(32, 32),
        value_hidden=(32, 32),
        discounting=0.9,
        init_noise_std=0.5,
    )
    base.update(kw)
    return resolve(TrainConfig(**base))


def test_ppo_learns_a_tiny_task():
    """The run's own sequence (rlfd.training): the normaliser seeded from the prior's evaluation, then
    chunks of updates; the zero-initialised policy does not move, a trained one reaches most goals."""
    ppo = PPO(_config(), PointReach())
    state = ppo.init(jax.random.PRNGKey(0))
    before, statistics = jax.jit(lambda s: ppo.evaluate_and_observe(s, zero_residual=True))(state)
    state = ppo.with_prior_statistics(state, statistics)
    updates, steps = jax.jit(ppo.train_updates), []
    for _ in range(ppo.config.num_evals):
        state, metrics = updates(state)
        steps.append(int(metrics["env_steps"]))
    after = jax.jit(ppo.evaluate)(state)
    assert float(before["success"]) < 0.1
    assert float(after["success"]) > 0.7, after["success"]
    assert float(after["return"]) > float(before["return"]) + 3.0
    assert steps == [ppo.config.updates_per_eval * ppo.config.env_steps_per_update * (i + 1) for i in range(4)]


def test_untrained_residual_is_exactly_zero():
    ppo = PPO(_config(), PointReach())
    state = ppo.init(jax.random.PRNGKey(1))
    policy = ppo.make_policy((state.normalizer, state.params.policy), deterministic=True)
    obs = jax.random.normal(jax.random.PRNGKey(2), (16, 4)) * 10
    action, _ = policy(obs, jax.random.PRNGKey(3))
    np.testing.assert_array_equal(action, 0.0)
    a = jax.jit(ppo.evaluate)(state)
    b = jax.jit(lambda s: ppo.evaluate(s, zero_residual=True))(state)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_updates_are_pure_and_vmap_over_seeds():
    """A chunk of updates is a pure function of its state: the same state gives the same numbers, and a
    seed sweep in one vmap gives each seed's own run (what rlfd.training compiles)."""
    ppo = PPO(_config(num_evals=2, num_timesteps=64 * 10 * 2 * 2), PointReach())
    updates = jax.jit(ppo.train_updates)
    s0, s1 = ppo.init(jax.random.PRNGKey(0)), ppo.init(jax.random.PRNGKey(1))
    _, m0 = updates(s0)
    _, m0_again = updates(s0)
    _, m1 = updates(s1)
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), s0, s1)
    _, mv = jax.jit(jax.vmap(ppo.train_updates))(both)
    for k in m0:
        np.testing.assert_array_equal(m0[k], m0_again[k])  # same state, same numbers
        np.testing.assert_allclose(mv[k][0], m0[k], rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(mv[k][1], m1[k], rtol=1e-4, atol=1e-5)
    assert not np.allclose(m0["total_loss"], m1["total_loss"])  # seeds differ


def test_one_flagged_evaluation_program_is_the_prior_or_the_residual():
    """One evaluation program serves the prior's row and every chunk's: a traced flag zeroes the residual
    exactly as the Python bool does."""
    ppo = PPO(_config(num_evals=2, num_timesteps=64 * 10 * 2 * 2), PointReach())
    updated, _ = jax.jit(ppo.train_updates)(ppo.init(jax.random.PRNGKey(0)))
    evaluate = jax.jit(lambda s, zero: ppo.evaluate(s, zero))
    for zero in (True, False):
        flagged = evaluate(updated, jnp.array(zero))
        static = jax.jit(lambda s, z=zero: ppo.evaluate(s, zero_residual=z))(updated)
        for k in static:
            np.testing.assert_allclose(flagged[k], static[k], rtol=1e-6, atol=1e-7, err_msg=k)
    assert float(evaluate(updated, jnp.array(True))["return"]) != float(evaluate(updated, jnp.array(False))["return"])


def test_gradient_norms_show_what_reward_scale_does_to_the_value_loss():
    # Advantages are normalised, so the policy's gradient hardly depends on the reward's scale; the value
    # loss's does, and one global-norm clip covers both networks: what --reward-scaling exists to fix.
    def first_update(scale):
        ppo = PPO(_config(reward_scaling=scale), PointReach())
        _, metrics = jax.jit(ppo.update)(ppo.init(jax.random.PRNGKey(0)))
        return float(metrics["policy_grad_norm"]), float(metrics["value_grad_norm"])

    policy_1, value_1 = first_update(1.0)
    policy_100, value_100 = first_update(100.0)
    assert value_100 > 30 * value_1, (value_1, value_100)
    assert 1 / 3 < policy_100 / policy_1 < 3, (policy_1, policy_100)
    assert np.isfinite([policy_1, value_1]).all() and policy_1 > 0 and value_1 > 0


def test_each_task_gets_its_own_reward_scale_unless_one_is_given():
    from rlfd.config import resolve

    assert resolve(TrainConfig(env="lrot")).reward_scaling == 0.01  # seed 002's -90 per step
    assert resolve(TrainConfig(env="cube_insertion_3d")).reward_scaling == 0.01
    assert resolve(TrainConfig(env="peg_insertion")).reward_scaling == 1.0
    assert resolve(TrainConfig(env="lrot", reward_scaling=0.5)).reward_scaling == 0.5
    # PPO given an unresolved config (0) uses the task's own scale, never zero rewards.
    ppo_default = PPO(_config(), PointReach())
    ppo_one = PPO(_config(reward_scaling=1.0), PointReach())
    state = ppo_default.init(jax.random.PRNGKey(0))
    _, m_default = jax.jit(ppo_default.update)(state)
    _, m_one = jax.jit(ppo_one.update)(state)
    np.testing.assert_array_equal(m_default["value_grad_norm"], m_one["value_grad_norm"])


def test_each_task_gets_its_own_entropy_cost_unless_one_is_given():
    from rlfd.config import resolve

    assert resolve(TrainConfig(env="lrot")).entropy_cost == 0.01  # measured: 5 of 6 seeds against 2 of 6
    assert resolve(TrainConfig(env="peg_insertion")).entropy_cost == 1e-3  # Brax's default
    assert resolve(TrainConfig(env="lrot", entropy_cost=0.0)).entropy_cost == 0.0  # no bonus is a choice
    # PPO given an unresolved config (None) uses the task's own cost: the loss is the explicit 1e-3's.
    state = PPO(_config(), PointReach()).init(jax.random.PRNGKey(0))
    losses = [
        jax.jit(PPO(_config(entropy_cost=c), PointReach()).update)(state)[1]["entropy_loss"] for c in (None, 1e-3, 1e-2)
    ]
    np.testing.assert_array_equal(losses[0], losses[1])
    np.testing.assert_allclose(losses[2], 10 * losses[1], rtol=1e-2)  # the weight, not the entropy, is 10x


@dataclasses.dataclass(frozen=True)
class Countdown:
    """Observes its step count t; done once t reaches 3. Counts how often `step` is traced."""

    observation_size: int = 1
    action_size: int = 1
    traced_steps: list = dataclasses.field(default_factory=list)

    def reset(self, rng):
        return State(
            data={"t": jnp.zeros(())},
            obs=jnp.zeros((1,)),
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics={"success": jnp.zeros(())},
            info={"rng": rng},
        )

    def step(self, state, action):
        self.traced_steps.append(1)
        t = state.data["t"] + 1
        return state.replace(data={"t": t}, obs=t[None], done=(t >= 3).astype(jnp.float32))


def test_training_starts_from_the_normaliser_the_priors_evaluation_seeds():
    """init steps no env (no physics is compiled into it); the prior's evaluation seeds the normaliser
    with the observations it acted on, each episode's up to its first done and none after."""
    env = Countdown()
    ppo = PPO(_config(episode_length=6, eval_episodes=8, num_envs=4, num_minibatches=2), env)
    jax.eval_shape(ppo.init, jax.random.PRNGKey(0))
    assert env.traced_steps == []  # the envs are reset, never stepped
    state = jax.jit(ppo.start)(jax.random.PRNGKey(0))
    assert env.traced_steps
    # Each episode acts on t = 0, 1, 2 (done after the third step); steps 3..5 are past its end.
    assert int(state.normalizer.count) == 8 * 3
    np.testing.assert_allclose(state.normalizer.mean, [1.0], rtol=1e-6)
    np.testing.assert_allclose(state.normalizer.std, [np.sqrt(2 / 3)], rtol=1e-5)
    # normalizer_start empty (Brax's): the same evaluation runs, the normaliser stays as init made it.
    empty_ppo = PPO(
        _config(episode_length=6, eval_episodes=8, num_envs=4, num_minibatches=2, normalizer_start="empty"), env
    )
    empty = jax.jit(empty_ppo.start)(jax.random.PRNGKey(0))
    assert int(empty.normalizer.count) == 0
    np.testing.assert_array_equal(empty.normalizer.mean, [0.0])
    # The prior's evaluation itself is unchanged by the observing.
    metrics, _ = jax.jit(lambda s: ppo.evaluate_and_observe(s, True))(state)
    plain = jax.jit(lambda s: ppo.evaluate(s, True))(state)
    assert metrics.keys() == plain.keys()
    for k in plain:
        np.testing.assert_array_equal(metrics[k], plain[k])


def test_fixed_starts_replay_each_envs_first_start_and_fresh_resets_do_not():
    """`fixed_starts` (Brax's AutoResetWrapper): every reset of an env restores its first start (point and
    goal); by default each reset draws a new episode; the envs differ from one another either way."""
    from envs.wrappers import AutoResetEnv, VmapEnv

    keys = jax.random.split(jax.random.PRNGKey(6), 3)
    actions = jax.random.uniform(jax.random.PRNGKey(7), (7, 3, 2), minval=-1.0, maxval=1.0)

    def run(fixed):
        train_env = VmapEnv(AutoResetEnv(PointReach(), 3, fixed_starts=fixed))
        first = train_env.reset(keys)

        def body(s, a):
            s = train_env.step(s, a)
            return s, (s.obs, s.data["pos"], s.data["goal"])

        return (first.obs, first.data["pos"], first.data["goal"]), jax.lax.scan(body, first, actions)[1]

    for fixed in (True, False):
        start, steps = jax.jit(lambda: run(fixed))()
        assert not np.allclose(start[1][0], start[1][1])  # three envs, three starts
        for t in (2, 5):  # the steps that end the 3-step episodes: their obs and data are the next start
            same = all(np.allclose(x[t], x0) for x, x0 in zip(steps, start))
            assert same == fixed, (fixed, t)
        assert not np.allclose(steps[1][1], start[1])  # mid-episode the point moved on
