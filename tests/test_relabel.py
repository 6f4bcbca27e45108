"""Hindsight relabelling (rlfd.agents.relabel): where an episode ends within a stored row, a relabelled
transition's reward is the task's own for its new goal, each strategy draws its goals from where it should,
and on a sparse goal-reaching task HER's future goals learn what SAC without relabelling does not."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from point_goal import PointGoal
from point_reach import sac_config
from xla_options import jit_off_policy

from envs.base import State
from envs.wrappers import AutoResetEnv
from rlfd.agents.relabel import Relabeller, episode_last_step
from rlfd.agents.sac import SAC
from rlfd.config import ConfigError, TrainConfig, validate

# The module's fixture (a filled ring) is built once: all its tests run on one xdist worker.
pytestmark = pytest.mark.xdist_group("relabel")


def _config(relabel, updates=20, **kw):
    return sac_config(updates, relabel=relabel, eval_episodes=128, **kw)


def test_each_step_knows_the_last_step_of_its_episode_in_the_row():
    ends = jnp.array([[0, 0, 1, 0, 0, 1, 0], [1, 0, 0, 0, 0, 0, 0]], jnp.float32)
    np.testing.assert_array_equal(episode_last_step(ends), [[2, 2, 2, 5, 5, 5, 6], [0, 6, 6, 6, 6, 6, 6]])


@pytest.fixture(scope="module")
def filled():
    """A SAC state on PointGoal after two updates of 20 steps of 64 envs: each stored row is one whole episode."""
    env = PointGoal()
    config = _config("future", unroll_length=20, num_timesteps=64 * 20 * 2, replay_size=64 * 20 * 2)
    sac = SAC(dataclasses.replace(config, grad_updates_per_step=1), env)
    state = sac.init(jax.random.PRNGKey(0))
    state, _ = jit_off_policy(sac.train_updates)(state)
    return env, sac, state


@pytest.mark.parametrize("strategy", ["final", "future", "hindrl"])
def test_a_relabelled_transition_gets_the_reward_the_task_gives_its_new_goal(filled, strategy):
    env, sac, state = filled
    demo_goals = env.demonstration_goals(jax.random.PRNGKey(5), 4)
    relabeller = Relabeller(strategy, env, goal_start=2, ratio=0.5, demo_goals=demo_goals, demo_share=0.5)
    batch, relabelled = jit_off_policy(lambda r, k: relabeller.sample(sac.buffer, r, k, 512))(
        state.replay, jax.random.PRNGKey(3)
    )
    relabelled = np.asarray(relabelled)
    assert 0.4 < relabelled.mean() < 0.6
    goal = batch.observation[:, 2:]
    np.testing.assert_array_equal(goal, batch.next_observation[:, 2:])  # one goal for s and s'

    # The task itself, stepped from s with the transition's action towards the new goal, gives that reward.
    def replay_step(obs, action, g):
        s = State(data={"pos": obs[:2], "goal": g}, obs=obs, reward=0.0, done=0.0, metrics={}, info={"rng": 0})
        return env.step(s, action).reward

    rewards = jax.vmap(replay_step)(batch.observation, batch.action, goal)
    np.testing.assert_array_equal(rewards, batch.reward)
    assert batch.reward[relabelled].sum() > 0  # some relabelled goals are reached: the reward is not all 0

    # Where the goals come from: a state the same episode reached at or after the step (future), its last
    # state (final), a demonstration's state or a future one (hindrl, half each).
    data = jax.device_get(state.replay.data)
    achieved = data.extras["state_extras"]["achieved_goal"].reshape(-1, 2)
    new = np.asarray(goal)[relabelled]
    in_pool = lambda pool: np.min(np.linalg.norm(new[:, None] - pool[None], axis=-1), axis=1) == 0  # noqa: E731
    if strategy == "hindrl":
        from_demo = in_pool(np.asarray(demo_goals))
        assert np.all(from_demo | in_pool(achieved)) and 0.3 < from_demo.mean() < 0.7
    else:
        assert np.all(in_pool(achieved))
    if strategy == "final":
        last = data.extras["state_extras"]["achieved_goal"][:, -1]  # each row is one whole episode
        assert np.all(np.min(np.linalg.norm(new[:, None] - last[None], axis=-1), axis=1) == 0)


def test_her_future_learns_a_sparse_goal_task_that_sac_without_relabelling_does_not():
    """20 updates (12.8K env steps, 1,600 gradient steps) each: future goals reach most goals."""
    results = {}
    for relabel in ("none", "future"):
        sac = SAC(_config(relabel), PointGoal())
        state, _ = jit_off_policy(sac.train_updates)(sac.init(jax.random.PRNGKey(0)))
        results[relabel] = float(jit_off_policy(sac.evaluate)(state)["success"])
    assert results["future"] > 0.8 and results["none"] < 0.3, results


def test_the_auto_reset_keeps_the_steps_own_achieved_goal():
    """At an episode's end the state is the next episode's start; info["achieved_goal"] is still ψ of the
    state the step reached (what a stored transition's relabelled reward needs)."""
    env = PointGoal()
    wrapped = AutoResetEnv(env, episode_length=3)
    s = wrapped.reset(jax.random.PRNGKey(4))
    np.testing.assert_array_equal(s.info["achieved_goal"], s.obs[:2])
    for _ in range(3):
        before = s
        s = wrapped.step(s, jnp.ones(2))
    assert float(s.done) == 1.0
    reached = env.step(before, jnp.ones(2))
    np.testing.assert_array_equal(s.info["achieved_goal"], env.achieved_goal(reached))
    assert not np.allclose(s.obs[:2], reached.obs[:2])  # the observation is the next episode's start


def test_relabelling_needs_sac_and_a_goal_conditioned_task():
    with pytest.raises(ConfigError, match="peg_insertion is not goal-conditioned"):
        validate(TrainConfig(algo="sac", relabel="future"))
    with pytest.raises(ConfigError, match="use it with --algo sac"):
        validate(TrainConfig(relabel="future"))
    with pytest.raises(ValueError, match="give demo_goals"):
        Relabeller("hindrl", PointGoal(), 2)
    with pytest.raises(ConfigError, match="--bc-weight 1.0 clones the batch's demonstrations: give --demo-ratio"):
        validate(TrainConfig(algo="sac", bc_weight=1.0))
    with pytest.raises(ConfigError, match="--demo-ratio 0.5: peg_insertion is not goal-conditioned"):
        validate(TrainConfig(algo="sac", demo_ratio=0.5))


def test_a_batch_mixes_the_demonstrations_in_and_clones_them_under_their_own_goals(filled):
    """--demo-ratio 0.25: a quarter of each batch are expert transitions, relabelled like the rest for the
    critics, and the cloning term reads them with the goal they were demonstrated for."""
    env, _, state = filled
    demos = jax.device_get(env.demonstrations(jax.random.PRNGKey(5), 4))
    config = _config("future", demo_ratio=0.25, bc_weight=1.0)
    sac = SAC(config, env, demonstrations=demos)
    replay = sac.buffer.init()  # an empty agent ring of this config's shape: only the demonstrations matter
    batch, (is_demo, shown) = jit_off_policy(sac._sample)(replay, jax.random.PRNGKey(0))
    assert sac.demo_batch == 64 and float(is_demo.sum()) == 64 and np.all(np.asarray(is_demo[-64:]) == 1)
    demo_obs = demos["observation"].reshape(-1, 4)
    shown = np.asarray(shown[-64:])
    assert np.all(np.min(np.abs(shown[:, None] - demo_obs[None]).sum(-1), axis=1) == 0)  # as demonstrated
    # For the critics they are relabelled like the agent's: each goal is the demonstrated one or a state
    # the demonstrations reached; the state part is as demonstrated.
    goals = np.asarray(batch.observation[-64:, 2:])
    pool = np.concatenate([demos["achieved_goal"].reshape(-1, 2), demo_obs[:, 2:]])
    assert np.all(np.min(np.abs(goals[:, None] - pool[None]).sum(-1), axis=1) == 0)
    np.testing.assert_array_equal(batch.observation[-64:, :2], shown[:, :2])


def test_demonstrations_in_the_replay_with_cloning_learn_what_sac_alone_does_not():
    """No relabelling: SAC alone on the sparse PointGoal stays near chance, and with a quarter of each batch
    from 10 expert episodes and the cloning term it reaches most goals, in the same 20 updates."""
    env = PointGoal()
    demos = jax.device_get(env.demonstrations(jax.random.PRNGKey(5), 10))
    results = {}
    for name, extra in (("alone", {}), ("demos", {"demo_ratio": 0.25, "bc_weight": 10.0})):
        sac = SAC(_config("none", **extra), env, demonstrations=demos if extra else None)
        state, _ = jit_off_policy(sac.train_updates)(sac.init(jax.random.PRNGKey(0)))
        results[name] = float(jit_off_policy(sac.evaluate)(state)["success"])
    assert results["demos"] > 0.8 and results["alone"] < 0.3, results
