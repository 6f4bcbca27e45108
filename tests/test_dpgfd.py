"""DPGfD (rlfd.agents.dpgfd): its untrained residual is exactly zero, with the task's demonstrations in the
replay buffer and the cloning term it learns a sparse goal task, and a config it cannot train is refused."""

import jax
import numpy as np
import pytest
from point_goal import PointGoal
from point_reach import sac_config
from xla_options import jit_off_policy

from rlfd.agents.dpgfd import DPGfD
from rlfd.config import ConfigError, TrainConfig, validate

pytestmark = pytest.mark.xdist_group("dpgfd")


@pytest.fixture(scope="module")
def demos():
    return jax.device_get(PointGoal().demonstrations(jax.random.PRNGKey(5), 10))


def test_untrained_dpgfd_residual_is_exactly_zero_and_explores_with_its_noise(demos):
    dpgfd = DPGfD(sac_config(2, algo="dpgfd", demo_ratio=0.25, bc_weight=1.0), PointGoal(), demonstrations=demos)
    state = jit_off_policy(dpgfd.init)(jax.random.PRNGKey(1))
    obs = jax.random.normal(jax.random.PRNGKey(2), (256, 4)) * 10
    params = (state.normalizer, state.params.policy)
    np.testing.assert_array_equal(dpgfd.make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(3))[0], 0.0)
    noisy = dpgfd._explore(params)(obs, jax.random.PRNGKey(3))[0]
    assert 0.17 < float(noisy.std()) < 0.23  # --action-noise 0.2


def test_dpgfd_with_demonstrations_and_cloning_learns_a_sparse_goal_task(demos):
    """No relabelling: a quarter of each batch from 10 expert episodes and the cloning term reach most goals
    of the sparse PointGoal in 20 updates (12.8K env steps)."""
    config = sac_config(20, algo="dpgfd", demo_ratio=0.25, bc_weight=10.0, eval_episodes=128)
    dpgfd = DPGfD(config, PointGoal(), demonstrations=demos)
    start = jit_off_policy(dpgfd.init)(jax.random.PRNGKey(0))
    state, metrics = jit_off_policy(dpgfd.train_updates)(start)
    evaluate = jit_off_policy(dpgfd.evaluate)
    assert float(evaluate(start)["success"]) < 0.2
    assert float(evaluate(state)["success"]) > 0.8, metrics
    assert np.isfinite(float(metrics["critic_loss"])) and int(metrics["env_steps"]) == 64 * 10 * 20


def test_dpgfd_trains_continuous_actions_only():
    with pytest.raises(ConfigError, match="--algo dpgfd with discrete actions: DPGFD trains a continuous"):
        validate(TrainConfig(algo="dpgfd", env="friction_finger"))
    with pytest.raises(ConfigError, match="--action-noise 3.0 must be in"):
        validate(TrainConfig(algo="dpgfd", action_noise=3.0))
    validate(TrainConfig(algo="dpgfd", env="reach_waypoints", demo_ratio=0.25, bc_weight=1.0))
