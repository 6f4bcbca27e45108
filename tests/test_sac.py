"""The off-policy learner: the device replay ring, SAC learning a tiny task, the untrained residual at zero,
seeds in one vmap, and a train.py run that resumes with its replay buffer to the uninterrupted numbers."""

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TINY
from point_reach import PointReach, sac_config
from xla_options import jit_off_policy

from rlfd import cli
from rlfd.agents.replay import RingBuffer
from rlfd.agents.sac import SAC


def _config(updates=20, **kw):
    return sac_config(updates, **kw)


def test_the_ring_keeps_the_newest_rows_in_order_and_samples_only_filled_slots():
    """Rows of 2 steps, inserted 2 rows at a time into 6: the fourth insert overwrites the first."""
    ring = RingBuffer(capacity=6, rows=2, steps=2, example={"x": jnp.zeros(()), "v": jnp.zeros(3, jnp.int32)})
    state = ring.init()

    def rows(first):  # row r holds 10 r + step
        x = jnp.array([[10 * first, 10 * first + 1], [10 * first + 10, 10 * first + 11]], jnp.float32)
        return {"x": x, "v": jnp.ones((2, 2, 3), jnp.int32)}

    state = ring.insert(state, rows(1))
    assert int(state.count) == 2 and int(state.position) == 2
    drawn = ring.sample(state, jax.random.PRNGKey(0), 1000)
    assert set(np.asarray(drawn["x"]).tolist()) == {10.0, 11.0, 20.0, 21.0}  # never an empty slot
    np.testing.assert_array_equal(drawn["v"], 1)
    for first in (3, 5, 7):
        state = ring.insert(state, rows(first))
    assert int(state.count) == 6 and int(state.position) == 2
    np.testing.assert_array_equal(state.data["x"][:, 0], [70, 80, 30, 40, 50, 60])  # a ring, the oldest out
    drawn = np.asarray(ring.sample(state, jax.random.PRNGKey(1), 6000)["x"])
    kept = {10.0 * r + t for r in (3, 4, 5, 6, 7, 8) for t in (0, 1)}
    assert set(drawn.tolist()) == kept
    counts = np.unique(drawn, return_counts=True)[1]
    assert counts.min() > 400  # uniform over the 12 stored transitions: 500 expected each
    with pytest.raises(ValueError, match="multiple of the insert's 4 rows"):
        RingBuffer(capacity=6, rows=4, steps=2, example={"x": jnp.zeros(())})


def test_sac_learns_a_tiny_task():
    """From the zero residual (no success), 20 updates (12.8K env steps) reach most goals."""
    sac = SAC(_config(), PointReach())
    state = sac.init(jax.random.PRNGKey(0))
    before = jit_off_policy(lambda s: sac.evaluate(s, zero_residual=True))(state)
    state, metrics = jit_off_policy(sac.train_updates)(state)
    after = jit_off_policy(sac.evaluate)(state)
    assert float(before["success"]) < 0.1
    assert float(after["success"]) > 0.7, after["success"]
    assert float(after["return"]) > float(before["return"]) + 3.0
    assert int(metrics["env_steps"]) == 64 * 10 * 20
    assert int(state.replay.count) == sac.buffer.capacity  # the run filled its ring
    assert float(metrics["alpha"]) < 1.0  # the temperature is learned down from Brax's start


def test_untrained_sac_residual_is_exactly_zero():
    sac = SAC(_config(), PointReach())
    state = sac.init(jax.random.PRNGKey(1))
    policy = sac.make_policy((state.normalizer, state.params.policy), deterministic=True)
    obs = jax.random.normal(jax.random.PRNGKey(2), (16, 4)) * 10
    np.testing.assert_array_equal(policy(obs, jax.random.PRNGKey(3))[0], 0.0)
    noisy = sac.make_policy((state.normalizer, state.params.policy))(obs, jax.random.PRNGKey(3))[0]
    assert 0.2 < float(jnp.std(noisy)) < 0.6  # exploration near init_noise_std (0.5), squashed by tanh


def test_sac_updates_are_pure_and_vmap_over_seeds():
    """Each seed's buffer, critics and temperature are its own: a sweep in one vmap gives each seed's run."""
    sac = SAC(_config(updates=2, grad_updates_per_step=2), PointReach())
    updates = jit_off_policy(sac.train_updates)
    s0, s1 = sac.init(jax.random.PRNGKey(0)), sac.init(jax.random.PRNGKey(1))
    _, m0 = updates(s0)
    _, m0_again = updates(s0)
    _, m1 = updates(s1)
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), s0, s1)
    _, mv = jit_off_policy(jax.vmap(sac.train_updates))(both)
    for k in m0:
        np.testing.assert_array_equal(m0[k], m0_again[k])
        np.testing.assert_allclose(mv[k][0], m0[k], rtol=1e-4, atol=1e-5, err_msg=k)
        np.testing.assert_allclose(mv[k][1], m1[k], rtol=1e-4, atol=1e-5, err_msg=k)


def _rows(path):
    return [
        {k: v for k, v in json.loads(line).items() if k != "wall_time_s"}
        for line in (path / "metrics.jsonl").read_text().splitlines()
    ]


def test_a_sac_run_resumes_with_its_replay_buffer_to_the_uninterrupted_numbers(tmp_path):
    """train.py --algo sac on peg (the DMP prior): the checkpoint holds the replay buffer, so a run resumed
    from a checkpoint inside a chunk draws the same batches and ends on the same numbers; its exported
    policy then evaluates."""
    whole = tmp_path / "whole"
    args = [*TINY, "--algo", "sac", "--batch-size", "64", "--replay-size", "320", "--checkpoints-per-eval", "2"]
    assert cli.main([*args, "--seeds", "2", "--out", str(whole)]) == 0
    done = json.loads((whole / "results.json").read_text())
    assert done["config"]["algo"] == "sac" and done["env_steps"] == 960
    rows = _rows(whole)
    assert all(np.isfinite(r["critic_loss"]) for r in rows) and rows[-1]["replay_fill"] == 1.0
    for seed in (0, 1):  # 16 envs x 960 / 16 steps each, episodes of 20 steps, none ended early
        assert sum(r["train_episodes"] for r in rows if r["seed"] == seed) == 16 * 60 // 20
    cut = tmp_path / "cut"
    shutil.copytree(whole, cut)
    shutil.rmtree(cut / "checkpoints" / "6")  # as if stopped after part 1 of chunk 3
    (cut / "results.json").unlink()
    assert cli.main(["--resume", str(cut)]) == 0
    assert _rows(cut) == rows  # bitwise: the buffer came back with the state
    assert json.loads((cut / "results.json").read_text())["success_rate"] == done["success_rate"]
    assert cli.main(["eval", "--checkpoint", str(whole), "--episodes", "4"]) == 0


def _changed(a, b) -> bool:
    return any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.mark.parametrize("algo", ["sac", "dpgfd"])
def test_a_burn_in_holds_the_actor_while_the_critics_learn(algo):
    """--burn-in-steps 640 (one update of 64 envs x 10 steps): the first update changes the critics only, the
    second the actor too, at --actor-learning-rate; SAC's temperature starts at --init-alpha, is held with
    the actor, then falls towards a target entropy far below the policy's."""
    from rlfd.agents.dpgfd import DPGfD

    actor_rate = 1e-4  # the critics' is 1e-3
    if algo == "sac":
        config = _config(2, burn_in_steps=640, init_alpha=0.01, target_entropy=-20.0, actor_learning_rate=actor_rate)
        learner = SAC(config, PointReach())
    else:
        learner = DPGfD(_config(2, algo=algo, burn_in_steps=640, actor_learning_rate=actor_rate), PointReach())
    update = jit_off_policy(learner.update)
    start = learner.init(jax.random.PRNGKey(0))
    first, _ = update(start)
    second, _ = update(first)
    assert _changed(start.params.q, first.params.q)
    assert not _changed(start.params.policy, first.params.policy)
    assert _changed(first.params.policy, second.params.policy)
    # Adam moves a parameter about one step size per gradient step: 80 steps (8 per env step) bound the
    # actor's move at the actor's rate, and the critics, at ten times it, move past that bound.
    steps = learner.config.grad_updates_per_step * learner.config.unroll_length
    bound = 1.5 * steps * actor_rate

    def moved(a, b):
        return max(
            float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))
        )

    assert moved(first.params.policy, second.params.policy) < bound
    assert moved(first.params.q, second.params.q) > bound
    if algo == "sac":
        alphas = [float(jnp.exp(s.params.log_alpha)) for s in (start, first, second)]
        np.testing.assert_allclose(alphas[:2], 0.01, rtol=1e-6)
        assert alphas[2] < 0.0097, alphas


def test_a_target_entropy_above_the_policys_raises_the_temperature():
    """Brax's alpha loss, given --target-entropy 20 (far above the policy's): α rises from --init-alpha."""
    sac = SAC(_config(2, init_alpha=0.01, target_entropy=20.0), PointReach())
    state, _ = jit_off_policy(sac.train_updates)(sac.init(jax.random.PRNGKey(0)))
    assert float(jnp.exp(state.params.log_alpha)) > 0.0105


def test_temperature_and_burn_in_flags_are_checked():
    from rlfd.config import ConfigError, TrainConfig, validate

    for bad, match in [
        (dict(algo="sac", init_alpha=0.0), "--init-alpha 0.0 must be in"),
        (dict(algo="sac", target_entropy=float("nan")), "--target-entropy nan must be a finite"),
        (dict(algo="ppo", init_alpha=0.1), "--init-alpha 0.1: only SAC has an entropy temperature"),
        (dict(algo="dpgfd", target_entropy=-3.0), "--target-entropy -3.0: only SAC"),
        (dict(algo="sac", burn_in_steps=-1), "--burn-in-steps -1 must be >= 0"),
        (dict(algo="ppo", burn_in_steps=100), "--burn-in-steps 100: a burn-in holds an actor"),
        (dict(algo="sac", actor_learning_rate=0.0), "--actor-learning-rate 0.0 must be in"),
        (dict(algo="ppo", actor_learning_rate=1e-4), "--actor-learning-rate 0.0001: PPO has no separate actor"),
    ]:
        with pytest.raises(ConfigError, match=match):
            validate(TrainConfig(**bad))
    validate(TrainConfig(algo="sac", init_alpha=0.01, target_entropy=-6.0, burn_in_steps=5000))
