"""DQN (rlfd.agents.dqn): with HER's future goals it learns a tiny discrete goal task, a relabelled reward is
the task's own for the new goal (a failure's goal-independent reward kept), exploration follows its
schedule and evaluation is greedy, a seed sweep is one vmapped program, a checkpointed state resumes to the
same numbers, and a config without discrete actions is refused."""

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from point_goal import PointGoalDiscrete, dqn_config
from xla_options import jit_off_policy

from envs.base import State
from rlfd import cli
from rlfd.agents.dqn import DQN, epsilon_at
from rlfd.agents.relabel import Relabeller
from rlfd.checkpoint import Checkpointer
from rlfd.config import ConfigError, TrainConfig, validate

# The module's fixture (one compiled training program, its run) is built once: all its tests on one worker.
pytestmark = pytest.mark.xdist_group("dqn")
UPDATES = 16


@pytest.fixture(scope="module")
def trained():
    """16 updates (20.5K env steps) of DQN with future goals on PointGoalDiscrete, from seed 0."""
    env = PointGoalDiscrete()
    dqn = DQN(dqn_config(UPDATES), env)
    updates, evaluate = jit_off_policy(dqn.train_updates), jit_off_policy(dqn.evaluate)
    start = dqn.init(jax.random.PRNGKey(0))
    state, metrics = updates(start)
    return {"env": env, "dqn": dqn, "updates": updates, "evaluate": evaluate, "start": start}, state, metrics


def test_dqn_with_future_goals_learns_a_tiny_discrete_goal_task(trained):
    run, state, metrics = trained
    before, after = run["evaluate"](run["start"]), run["evaluate"](state)
    assert float(before["success"]) < 0.2
    assert float(after["success"]) > 0.8, after["success"]
    assert int(metrics["env_steps"]) == 64 * 20 * UPDATES
    assert np.isfinite(float(metrics["q_loss"])) and float(metrics["q_loss"]) > 0
    assert int(state.replay.count) == run["dqn"].buffer.capacity
    # Relabelled batches reach their goals far more often than the agent's own episodes did early on.
    assert float(metrics["batch_reward"]) > float(metrics["reward"])


def test_a_relabelled_reward_is_the_tasks_own_for_the_new_goal_and_a_failure_keeps_its_own(trained):
    """Every transition of the filled ring relabelled (future goals): stepping the task from s with the
    transition's action towards the new goal gives the relabelled reward, failures included."""
    run, state, _ = trained
    env, dqn = run["env"], run["dqn"]
    relabeller = Relabeller("future", env, goal_start=2, ratio=1.0)
    batch, relabelled = jit_off_policy(lambda r, k: relabeller.sample(dqn.buffer, r, k, 4096))(
        state.replay, jax.random.PRNGKey(3)
    )
    assert np.all(np.asarray(relabelled))
    goal = batch.observation[:, 2:]

    def replay_step(obs, action, g):
        s = State(data={"pos": obs[:2], "goal": g}, obs=obs, reward=0.0, done=0.0, metrics={}, info={"rng": 0})
        return env.step(s, action).reward

    rewards = np.asarray(jax.vmap(replay_step)(batch.observation, batch.action, goal))
    np.testing.assert_array_equal(rewards, batch.reward)
    values = set(np.unique(rewards).tolist())
    assert values == {env.failure_reward, -1.0, 0.0}, values  # failures, misses and hits all present


def test_exploration_follows_its_schedule_and_evaluation_is_greedy(trained):
    run, state, _ = trained
    config, dqn = run["dqn"].config, run["dqn"]
    decay = config.epsilon_decay_steps
    np.testing.assert_allclose(
        [float(epsilon_at(config, jnp.asarray(n))) for n in (0, decay // 2, decay, 10 * decay)],
        [1.0, 0.55, 0.1, 0.1],
        rtol=1e-6,
    )
    obs = jax.random.uniform(jax.random.PRNGKey(1), (2000, 4), minval=-0.5, maxval=0.5)
    params = (state.normalizer, state.params.policy)
    q = dqn.networks.q_network.apply(*params, obs)
    greedy = np.asarray(dqn.make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(0))[0])
    np.testing.assert_array_equal(greedy.argmax(-1), np.asarray(q).argmax(-1))
    assert np.all(greedy.sum(-1) == 1.0)  # one-hot
    explored = np.asarray(dqn.make_policy(params, epsilon=0.5)(obs, jax.random.PRNGKey(2))[0]).argmax(-1)
    # Half the actions uniformly random: greedy on 1/2 + 1/2 x 1/5 of them.
    assert 0.55 < np.mean(explored == greedy.argmax(-1)) < 0.65


def test_a_seed_sweep_is_one_vmapped_program_and_gives_each_seeds_run(trained):
    run, state, metrics = trained
    dqn = run["dqn"]
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), run["start"], dqn.init(jax.random.PRNGKey(1)))
    _, swept = jit_off_policy(jax.vmap(dqn.train_updates))(both)
    for k in metrics:
        np.testing.assert_allclose(swept[k][0], metrics[k], rtol=1e-4, atol=1e-5, err_msg=k)
    assert float(swept["train_success"][1]) > 0.3  # seed 1 learns too, on its own episodes


def test_a_checkpointed_state_resumes_to_the_same_numbers(trained, tmp_path):
    """The replay ring, ε's step count, the target network and the optimiser are all in the checkpointed
    state: a part more from a restored checkpoint equals a part more from the state in memory."""
    run, state, _ = trained
    checkpointer = Checkpointer(tmp_path / "checkpoints")
    checkpointer.save(1, state, {})
    restored, _ = checkpointer.restore(jax.eval_shape(lambda: state), 1)
    checkpointer.close()
    go_on = run["updates"]
    kept, resumed = go_on(state), go_on(restored)
    for a, b in zip(jax.tree.leaves(kept), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(a, b)


def test_dqn_needs_a_task_of_discrete_actions():
    with pytest.raises(ConfigError, match="--algo dqn: peg_insertion takes continuous actions.*friction_finger"):
        validate(TrainConfig(algo="dqn"))
    continuous = TrainConfig(algo="dqn", env="friction_finger", env_config=("discrete=false",))
    with pytest.raises(ConfigError, match="--algo dqn: friction_finger takes continuous actions"):
        validate(continuous)
    finger = dict(algo="dqn", env="friction_finger", env_config=("discrete=true",))
    validate(TrainConfig(**finger))
    with pytest.raises(ConfigError, match="friction_finger is not goal-conditioned.*observation=goal_conditioned"):
        validate(TrainConfig(**finger, relabel="future"))
    conditioned = ("discrete=true", "observation=goal_conditioned")
    validate(TrainConfig(**{**finger, "env_config": conditioned}, relabel="future"))
    with pytest.raises(ConfigError, match="--bc-weight 1.0: the cloning term is SAC's"):
        validate(TrainConfig(**finger, bc_weight=1.0))
    with pytest.raises(ConfigError, match="--epsilon-start 0.1 / --epsilon-end 0.2"):
        validate(TrainConfig(**finger, epsilon_start=0.1, epsilon_end=0.2))
    with pytest.raises(ConfigError, match="--epsilon-decay-steps -1 must be >= 0"):
        validate(TrainConfig(**finger, epsilon_decay_steps=-1))
    with pytest.raises(ValueError, match="DQN needs a task of discrete actions"):
        DQN(dqn_config(2, relabel="none"), PointGoalDiscrete(discrete=False))


def _rows(path):
    return [
        {k: v for k, v in json.loads(line).items() if k != "wall_time_s"}
        for line in (path / "metrics.jsonl").read_text().splitlines()
    ]


@pytest.mark.slow  # MJX physics: the hand's unroll and its evaluation, compiled
def test_a_dqn_run_on_the_hand_resumes_with_its_replay_buffer_to_the_uninterrupted_numbers(tmp_path):
    """train.py --algo dqn --relabel future on the goal-conditioned hand: a run resumed from a checkpoint
    inside a chunk ends on the same numbers, and its exported greedy policy evaluates."""
    whole = tmp_path / "whole"
    args = [
        *("--env", "friction_finger", "--env-config", "discrete=true", "observation=goal_conditioned"),
        *("--algo", "dqn", "--relabel", "future", "--num-envs", "8", "--episode-length", "10"),
        *("--num-timesteps", "240", "--num-evals", "3", "--eval-episodes", "4", "--checkpoints-per-eval", "2"),
        *("--batch-size", "32", "--replay-size", "160", "--policy-hidden", "32", "32"),
    ]
    assert cli.main([*args, "--seeds", "2", "--out", str(whole)]) == 0
    done = json.loads((whole / "results.json").read_text())
    assert done["config"]["algo"] == "dqn" and done["env_steps"] == 480
    rows = _rows(whole)
    assert all(np.isfinite(r["q_loss"]) for r in rows) and rows[-1]["replay_fill"] == 1.0
    cut = tmp_path / "cut"
    shutil.copytree(whole, cut)
    shutil.rmtree(cut / "checkpoints" / "6")  # as if stopped after part 1 of chunk 3
    (cut / "results.json").unlink()
    assert cli.main(["--resume", str(cut)]) == 0
    assert _rows(cut) == rows  # bitwise: the buffer, target network and ε's count came back with the state
    assert json.loads((cut / "results.json").read_text())["success_rate"] == done["success_rate"]
    assert cli.main(["eval", "--checkpoint", str(whole), "--episodes", "4"]) == 0
