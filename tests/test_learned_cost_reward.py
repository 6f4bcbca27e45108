"""The placing task's learned-cost reward (reward=learned_cost): summed over an episode it is minus the
learned cost C_ψ (rlfd/irl/costs.py) of the episode's keypoints, step by step its own term; the weights
come from a `train.py irl` run's results.json or are given; a bad source or shape is named."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rlfd.config import ConfigError, TrainConfig, validate
from rlfd.irl import costs

HORIZON = 8  # a short episode: one small program to compile


def _nested(weights: np.ndarray) -> tuple:
    return tuple(tuple(tuple(float(x) for x in row) for row in k) for k in weights)


def _cost() -> costs.TimeDependentCost:
    """A time-dependent cost with weights far from uniform (log-weights N(0, 1))."""
    log_weights = jax.random.normal(jax.random.PRNGKey(3), (HORIZON, 3, 3))
    return costs.TimeDependentCost(log_weights)


@pytest.fixture(scope="module")
def episodes():
    """Episodes of the learned-cost task: the expert from both deterministic starts and random actions
    from a random reset, one jitted program. Per row the rewards [T], the keypoints reached [T, K, 3], the
    success metric and the reward term's metric [T], and the placement indicator of each state reached."""
    cost = _cost()
    weights = np.asarray(costs.weights_of(cost, HORIZON, 3))
    e = envs.make("placing", horizon=HORIZON, reward="learned_cost", cost_weights=_nested(weights))
    expert = envs.make_expert("placing", e)
    starts = [e.start(0), e.start(1), e.reset(jax.random.PRNGKey(5))]
    first = jax.tree.map(lambda *x: jnp.stack(x), *starts)

    def episode(s, key, random):
        def body(s, k):
            action = jnp.where(random, jax.random.uniform(k, (4,), minval=-1, maxval=1), expert.act({}, s)[1])
            n = e.step(s, action)
            return n, (
                n.reward,
                e.keypoints(n),
                n.metrics["success"],
                n.metrics["reward_learned_cost"],
                e.placed(n.data.qpos),
            )

        return jax.lax.scan(body, s, jax.random.split(key, HORIZON))[1]

    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    out = jax.device_get(jax.jit(jax.vmap(episode))(first, keys, jnp.array([False, False, True])))
    return e, cost, dict(zip(("reward", "keypoints", "success", "term", "placed"), out))


def test_the_episode_return_is_minus_the_learned_cost_of_its_keypoints(episodes):
    e, cost, out = episodes
    goal = e.goal_keypoints()
    for row in range(3):
        z = jnp.asarray(out["keypoints"][row])
        c = float(cost(z, goal))
        assert c > 0.01  # far enough from the goal that a wrong weight or step index shows
        np.testing.assert_allclose(out["reward"][row].sum(), -c, rtol=1e-5)
        # Step by step: the reward of the t-th action is the cost's term for index t, weight W_t.
        w = np.asarray(costs.weights_of(cost, HORIZON, 3))
        per_step = -(w * np.square(np.asarray(z) - np.asarray(goal)[None])).sum((1, 2))
        np.testing.assert_allclose(out["reward"][row], per_step, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(out["term"][row], out["reward"][row])
    # The step's weight matters: the same keypoints weighed by the weights one step later cost differently.
    z = np.asarray(out["keypoints"][2])
    shifted = -(np.roll(np.asarray(costs.weights_of(cost, HORIZON, 3)), 1, 0) * np.square(z - np.asarray(goal))).sum()
    assert abs(shifted - out["reward"][2].sum()) > 1e-3 * abs(shifted)


def test_success_stays_the_placement(episodes):
    _, _, out = episodes
    np.testing.assert_array_equal(out["success"], out["placed"])


def test_the_weights_are_read_from_an_irl_run(tmp_path):
    """cost_from reads seed cost_seed's weights of a results.json (or its directory), as train.py irl
    writes them ("weights" [seeds, T, K, 3]); train.py's --env-config takes the same."""
    stacked = np.stack([np.asarray(costs.weights_of(_cost(), HORIZON, 3)), np.full((HORIZON, 3, 3), 2.0)])
    (tmp_path / "results.json").write_text(json.dumps({"cost": "time_dependent", "weights": stacked.tolist()}))
    for source in (tmp_path / "results.json", tmp_path):
        e = envs.make("placing", horizon=HORIZON, reward="learned_cost", cost_from=str(source), cost_seed=1)
        np.testing.assert_allclose(np.asarray(e._cost_weights), stacked[1])
    config = TrainConfig(
        env="placing", env_config=(f"horizon={HORIZON}", "reward=learned_cost", f"cost_from={tmp_path}")
    )
    validate(config)
    with pytest.raises(ValueError, match=r"cost_seed 2: .* seeds 0 to 1"):
        envs.make("placing", horizon=HORIZON, reward="learned_cost", cost_from=str(tmp_path), cost_seed=2)


def test_a_bad_cost_source_or_shape_is_named(tmp_path):
    good = _nested(np.ones((HORIZON, 3, 3)))
    with pytest.raises(ValueError, match=r"cost_weights: .* shape \(4, 3, 3\); .* \(8, 3, 3\) \(horizon=8\)"):
        envs.make("placing", horizon=HORIZON, reward="learned_cost", cost_weights=_nested(np.ones((4, 3, 3))))
    with pytest.raises(ValueError, match=r"cost_weights: .* shape \(8, 2, 3\)"):
        envs.make("placing", horizon=HORIZON, reward="learned_cost", cost_weights=_nested(np.ones((HORIZON, 2, 3))))
    with pytest.raises(ValueError, match=r"finite numbers >= 0"):
        envs.make("placing", horizon=HORIZON, reward="learned_cost", cost_weights=_nested(-np.ones((HORIZON, 3, 3))))
    with pytest.raises(ValueError, match=r"cost_weights: a list; must be nested tuples"):
        envs.make("placing", horizon=HORIZON, reward="learned_cost", cost_weights=np.ones((HORIZON, 3, 3)).tolist())
    with pytest.raises(ValueError, match=r"reward 'cost': must be one of 'task', 'learned_cost'"):
        envs.make("placing", reward="cost")
    with pytest.raises(ValueError, match=r"cost_weights: given with reward 'task'; read only with reward=learned_cost"):
        envs.make("placing", horizon=HORIZON, cost_weights=good)
    with pytest.raises(ValueError, match=r"takes one of cost_from and cost_weights"):
        envs.make("placing", reward="learned_cost")
    # A run of another horizon: its weights' shape is named against this task's.
    (tmp_path / "results.json").write_text(json.dumps({"weights": np.ones((1, 30, 3, 3)).tolist()}))
    with pytest.raises(ValueError, match=r"cost_from: the weights in .* shape \(30, 3, 3\); .* \(8, 3, 3\)"):
        envs.make("placing", horizon=HORIZON, reward="learned_cost", cost_from=str(tmp_path))
    (tmp_path / "other.json").write_text(json.dumps({"cost": "rbf"}))
    with pytest.raises(ValueError, match=r"holds no cost weights"):
        envs.make("placing", reward="learned_cost", cost_from=str(tmp_path / "other.json"))
    # Through train.py's --env-config: a ConfigError naming the missing file.
    missing = tmp_path / "nowhere" / "results.json"
    config = TrainConfig(env="placing", env_config=("reward=learned_cost", f"cost_from={missing}"))
    with pytest.raises(ConfigError, match=r"--env-config: cost_from '.*nowhere/results.json': not a readable JSON"):
        validate(config)
