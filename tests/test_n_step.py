"""n-step returns (rlfd.agents.n_step): a return read along a stored row is the hand-computed one, cut where
the episode or the row ends; one step is the one-step transition exactly; a relabelled window's every
reward is the task's own for the new goal; DPGfD with n-step returns learns the sparse PointGoal (a seed
sweep in one vmap) at least as well as with one-step targets; and a bad --n-step is refused."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.types import Transition
from point_goal import PointGoal
from point_reach import sac_config
from xla_options import jit_off_policy

from envs.base import State
from rlfd.agents.dpgfd import DPGfD
from rlfd.agents.n_step import n_step_transitions, window_rewards
from rlfd.agents.relabel import Relabeller
from rlfd.agents.replay import RingBuffer
from rlfd.config import ConfigError, TrainConfig, validate

# The module's fixture (two compiled DPGfD sweeps) is built once: all its tests run on one xdist worker.
pytestmark = pytest.mark.xdist_group("n_step")
SEEDS = (0, 1, 2)
UPDATES = 10
N = 5


def _hand_ring():
    """Two rows of six steps: row 0's episode terminates at step 2 (d = 1, discount 0); row 1's is cut by
    the horizon at step 3 (truncation, discount 0). Rewards 1..6 and 10..60; s' of (row, t) is 100 row + t."""
    example = Transition(
        observation=jnp.zeros(1),
        action=jnp.zeros(1),
        reward=jnp.zeros(()),
        discount=jnp.zeros(()),
        next_observation=jnp.zeros(1),
        extras={"state_extras": {"truncation": jnp.zeros(())}, "policy_extras": {}},
    )
    buffer = RingBuffer(2, 2, 6, example)
    next_obs = (100 * np.arange(2)[:, None] + np.arange(6)[None]).astype(np.float32)[..., None]
    rows = Transition(
        observation=next_obs - 1,
        action=np.zeros((2, 6, 1), np.float32),
        reward=np.array([[1, 2, 3, 4, 5, 6], [10, 20, 30, 40, 50, 60]], np.float32),
        discount=np.array([[1, 1, 0, 1, 1, 1], [1, 1, 1, 0, 1, 1]], np.float32),
        next_observation=next_obs,
        extras={
            "state_extras": {"truncation": np.array([[0] * 6, [0, 0, 0, 1, 0, 0]], np.float32)},
            "policy_extras": {},
        },
    )
    return buffer, buffer.insert(buffer.init(), rows)


def test_an_n_step_return_is_the_hand_computed_one_cut_at_the_episodes_and_the_rows_end():
    """γ = 0.5, n = 3. Each case: (row, t) -> (Σ γ^k r, γ^{m−1} (1 − d), s_{t+m}) by hand, and the target a
    learner's one-step loss forms from it, r + γ discount V(s'), is Σ_{k<m} γ^k r + γ^m (1 − d) V(s_{t+m})."""
    buffer, replay = _hand_ring()
    cases = {
        (0, 0): (1 + 0.5 * 2 + 0.25 * 3, 0.0, 2),  # terminates at step 2: its reward kept, no bootstrap
        (0, 1): (2 + 0.5 * 3, 0.0, 2),  # m = 2: nothing after the termination
        (0, 3): (4 + 0.5 * 5 + 0.25 * 6, 0.25, 5),  # a whole window
        (0, 4): (5 + 0.5 * 6, 0.5, 5),  # the row ends after m = 2
        (0, 5): (6.0, 1.0, 5),  # the row's last step: one step
        (1, 1): (20 + 0.5 * 30, 0.5, 2),  # stops before the truncated step 3: bootstraps from s_3
        (1, 2): (30.0, 1.0, 2),  # the next step is the truncated one: one step
        (1, 3): (40.0, 0.0, 3),  # truncated itself: as stored (the loss leaves it out)
        (1, 4): (50 + 0.5 * 60, 0.5, 5),  # after the cut, a new episode up to the row's end
    }
    row, step = (jnp.array(i) for i in zip(*cases))
    batch = buffer.at(replay, row, step)
    kept = jnp.zeros(len(cases), bool)
    out = jit_off_policy(lambda r: n_step_transitions(buffer, r, batch, row, step, kept, 3, 0.5, Relabeller()))(replay)
    expected = np.array(list(cases.values()))
    np.testing.assert_allclose(out.reward, expected[:, 0], rtol=1e-6)
    np.testing.assert_allclose(out.discount, expected[:, 1], rtol=1e-6)
    np.testing.assert_array_equal(out.next_observation[:, 0], 100 * np.asarray(row) + expected[:, 2])
    np.testing.assert_array_equal(out.observation, batch.observation)
    np.testing.assert_array_equal(out.extras["state_extras"]["truncation"], batch.extras["state_extras"]["truncation"])
    value = lambda s: 1.0 + s[:, 0]  # noqa: E731  any bootstrap V
    m = np.array([3, 2, 3, 2, 1, 2, 1, 1, 2])
    alive = np.array([0, 0, 1, 1, 1, 1, 1, 0, 1])  # 1 − d of the window's last step
    by_hand = expected[:, 0] + 0.5**m * alive * value(out.next_observation)
    np.testing.assert_allclose(out.reward + 0.5 * out.discount * value(out.next_observation), by_hand, rtol=1e-6)


@pytest.fixture(scope="module")
def runs():
    """DPGfD on PointGoal with the demonstrations replayed and no cloning term (the critics alone carry what
    the demonstrations show, so their targets decide what is learnt), one-step and n-step, seeds 0-2 in one
    vmap each: (the task, its demonstrations, n -> (learner, trained states, each seed's success))."""
    env = PointGoal()
    demos = jax.device_get(env.demonstrations(jax.random.PRNGKey(5), 10))
    keys = jnp.stack([jax.random.PRNGKey(s) for s in SEEDS])
    out, evaluate = {}, None
    for n in (1, N):
        config = sac_config(UPDATES, algo="dpgfd", demo_ratio=0.25, n_step=n, eval_episodes=128)
        dpgfd = DPGfD(config, env, demonstrations=demos)
        state, _ = jit_off_policy(jax.vmap(dpgfd.train_updates))(jax.vmap(dpgfd.init)(keys))
        evaluate = evaluate or jit_off_policy(jax.vmap(dpgfd.evaluate))  # n does not change the policy: one program
        out[n] = (dpgfd, state, np.asarray(evaluate(state)["success"]))
    return env, demos, out


def test_dpgfd_with_n_step_returns_learns_the_sparse_goal_task_at_least_as_well(runs):
    """10 updates (6.4K env steps, 800 gradient steps) of each, seeds 0-2 (n = 1: 54, 74, 84%; n = 5: 75,
    57, 82%): n = 5 reaches most goals and on average over the seeds no fewer than one-step targets, less a
    margin for the 128 evaluation episodes. (n-step rewards bootstrapped from s_{t+1} instead of s_{t+5}
    reached 41% on average.)"""
    _, _, out = runs
    one, n_step = out[1][2], out[N][2]
    assert n_step.mean() > 0.55 and n_step.mean() >= one.mean() - 0.1, {"n=1": one, f"n={N}": n_step}


def _seed(state, i=0):
    return jax.tree.map(lambda x: x[i], state)


def test_one_step_is_the_plain_one_step_transition_exactly(runs):
    """n = 1: the n-step transition is the relabelled transition bit for bit, and a learner's batch is
    what relabelling alone draws with the same keys (the agent's ring, then the demonstrations')."""
    env, demos, out = runs
    replay = _seed(out[1][1]).replay
    relabeller = Relabeller("future", env, goal_start=2, ratio=0.5)

    # A learner of future goals with the demonstrations, on the same ring.
    config = sac_config(UPDATES, algo="dpgfd", relabel="future", demo_ratio=0.25, n_step=1)
    learner = DPGfD(config, env, demonstrations=demos)
    buffer = learner.buffer

    def draws(replay, key):
        k_index, k_relabel = jax.random.split(key)
        row, step = buffer.sample_index(replay, k_index, 512)
        batch, relabelled = relabeller.relabel(buffer, replay, buffer.at(replay, row, step), row, step, k_relabel)
        one = n_step_transitions(buffer, replay, batch, row, step, relabelled, 1, 0.9, relabeller)
        # The learner's batch, and the batch as relabelling alone draws it with the same keys.
        k_agent, k_demo = jax.random.split(key)
        agent, _ = learner.relabeller.sample(buffer, replay, k_agent, 256 - learner.demo_batch)
        demo, _ = learner.relabeller.sample(learner.demo_buffer, learner.demo_replay, k_demo, learner.demo_batch)
        relabelled_only = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), agent, demo)
        return batch, one, learner._sample(replay, key)[0], relabelled_only

    batch, one, sampled, relabelled_only = jit_off_policy(draws)(replay, jax.random.PRNGKey(3))
    jax.tree.map(np.testing.assert_array_equal, one, batch)
    jax.tree.map(np.testing.assert_array_equal, sampled, relabelled_only)


def test_a_relabelled_window_rewards_every_step_as_the_task_does_for_the_new_goal(runs):
    """Future goals on the n-step learner's ring: each step t+k the window takes, stepped by the task from
    its stored state with its stored action towards the transition's (new) goal, gives the window's reward
    r'_{t+k}; a transition that keeps its goal keeps the stored rewards."""
    env, _, out = runs
    dpgfd, state, _ = out[N]
    replay = _seed(state).replay
    relabeller = Relabeller("future", env, goal_start=2, ratio=0.5)
    buffer = dpgfd.buffer

    def window(replay, key):
        k_index, k_relabel = jax.random.split(key)
        row, step = buffer.sample_index(replay, k_index, 512)
        batch, relabelled = relabeller.relabel(buffer, replay, buffer.at(replay, row, step), row, step, k_relabel)
        goal = batch.observation[:, 2:]
        reward, taken, index = window_rewards(buffer, replay, row, step, N, relabeller, goal, relabelled)
        at = buffer.at(replay, row[:, None], index)
        return reward, taken, at, goal, relabelled, batch.reward

    reward, taken, at, goal, relabelled, first = jit_off_policy(window)(replay, jax.random.PRNGKey(6))
    relabelled, taken = np.asarray(relabelled), np.asarray(taken) > 0
    assert 0.4 < relabelled.mean() < 0.6 and taken[:, 1:].any()
    np.testing.assert_array_equal(reward[:, 0], first)  # step t's as relabelling gives it

    def task_reward(obs, action, g):
        s = State(data={"pos": obs[:2], "goal": g}, obs=obs, reward=0.0, done=0.0, metrics={}, info={"rng": 0})
        return env.step(s, action).reward

    goals = jnp.broadcast_to(goal[:, None], (*taken.shape, 2))
    by_task = jax.vmap(jax.vmap(task_reward))(at.observation, at.action, goals)
    np.testing.assert_array_equal(np.asarray(reward)[taken], np.asarray(by_task)[taken])
    kept = ~relabelled[:, None] & taken
    np.testing.assert_array_equal(np.asarray(reward)[kept], np.asarray(at.reward)[kept])
    later = relabelled[:, None] & taken
    later[:, 0] = False
    assert np.asarray(reward)[later].sum() > 0  # some later steps reach their new goal: not all 0


def test_a_bad_n_step_is_refused():
    with pytest.raises(ConfigError, match="--n-step 0 must be a positive integer"):
        validate(TrainConfig(algo="dpgfd", n_step=0))
    with pytest.raises(ConfigError, match="--n-step 3: n-step returns are read from a replay ring"):
        validate(TrainConfig(n_step=3))
    with pytest.raises(ConfigError, match="--n-step 30 is longer than a replay row"):
        validate(TrainConfig(algo="sac", n_step=30, unroll_length=20))
    validate(TrainConfig(algo="dpgfd", env="reach_waypoints", demo_ratio=0.25, bc_weight=1.0, n_step=5))
