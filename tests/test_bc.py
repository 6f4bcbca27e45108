"""rlfd.bc: expert demonstrations (valid until success), goal poses from obs, the MSVF fit (the validation
loss falls, c(0) -> 0) and the Brax-loadable MLP clone. One short box_insertion_2d collection per module."""

import functools

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as ppo_networks

import envs
from envs.velocity_task import cube_symmetries
from rlfd.priors import bc, msvf

NAME = "box_insertion_2d"
EPISODE_LENGTH = 110  # the expert seats the box in 80-100 steps


# The module's fixtures are built once: all its tests run on one xdist worker.
pytestmark = pytest.mark.xdist_group("bc")


@pytest.fixture(scope="module")
def env():
    return envs.make(NAME)


@pytest.fixture(scope="module")
def demos(env):
    return bc.collect_demonstrations(
        env, envs.make_expert(NAME, env), jax.random.PRNGKey(0), 5, episode_length=EPISODE_LENGTH
    )


def test_demonstrations_are_recorded_until_success(env, demos):
    n, t = 5, EPISODE_LENGTH
    assert demos["obs"].shape == (n, t, env.observation_size) and demos["actions"].shape == (n, t, 6)
    assert demos["valid"].shape == (n, t) and demos["success"].shape == (n,)
    assert demos["success"].all()
    valid = demos["valid"]
    # A prefix of each episode, ending at the step that succeeded; then nothing.
    first_invalid = valid.sum(axis=1)
    assert np.all(first_invalid < t)
    for i, k in enumerate(first_invalid):
        assert valid[i, :k].all() and not valid[i, k:].any()
    # The step before the first invalid one is not yet at the goal (success comes after its action).
    last_obs = demos["obs"][np.arange(n), first_invalid - 1]
    assert np.all(np.linalg.norm(last_obs[:, :3], axis=-1) > 0.0)
    assert np.all(np.abs(demos["actions"]) <= np.asarray(env.action_limit) + 1e-6)


def test_goal_pose_is_the_nearest_symmetry():
    r = jaxlie.SO3.from_y_radians(1.2).as_matrix()  # nearest quarter turn about y: +90°
    obs = jnp.concatenate([jnp.array([0.01, 0.0, 0.02]), r.reshape(9), jnp.zeros(6)])
    p_goal, r_goal = bc.goal_pose(envs.make(NAME), obs)
    np.testing.assert_allclose(p_goal, 0.0)
    np.testing.assert_allclose(r_goal, jaxlie.SO3.from_y_radians(jnp.pi / 2).as_matrix(), atol=1e-6)
    r3 = (jaxlie.SO3.from_x_radians(jnp.pi / 2) @ jaxlie.SO3.from_z_radians(0.3)).as_matrix()
    _, r_goal3 = bc.goal_pose(envs.make("cube_insertion_3d"), obs.at[3:12].set(r3.reshape(9)))
    assert any(np.allclose(r_goal3, s, atol=1e-6) for s in cube_symmetries())
    np.testing.assert_allclose(r_goal3, jaxlie.SO3.from_x_radians(jnp.pi / 2).as_matrix(), atol=1e-6)
    _, r_goal_lrot = bc.goal_pose(envs.make("lrot"), jnp.concatenate([obs, jnp.zeros(3)]))
    np.testing.assert_allclose(r_goal_lrot, jnp.eye(3))


def test_split_is_by_demonstration(demos):
    train, val = bc.split_demonstrations(demos, jax.random.PRNGKey(1))
    assert len(val) == 1 and len(train) == 4 and not set(train) & set(val)


def test_chart_targets_recover_the_actions(env, demos):
    """The MSVF's targets are the actions mapped into the chart; mapping back gives the actions."""
    from rlfd.priors import se3

    obs, actions = bc.flat_steps(demos, np.arange(5))
    targets = bc.chart_targets(env, obs[:50], actions[:50])

    def back(o, dx):
        goal = se3.pose(*bc.goal_pose(env, o))
        return se3.chart_velocity_to_velocity(goal, se3.pose(*bc.observed_pose(o)), dx)

    recovered = jax.vmap(back)(jnp.asarray(obs[:50]), jnp.asarray(targets["dx_hat"]))
    np.testing.assert_allclose(recovered, actions[:50], atol=1e-5)


def test_fit_msvf_reduces_the_validation_loss(env, demos):
    # Seed 002's 60 epochs: the planar field (a pullback through a diffeomorphism of the plane) is still at
    # 0.8 of the untrained validation loss after 30, at 0.65 after 60.
    policy, report = bc.fit_msvf(env, demos, jax.random.PRNGKey(2), epochs=60, hidden=32, layers=4)
    assert len(report["val_loss"]) == 60 and len(report["train_loss"]) == 60
    untrained = bc.msvf_loss(
        msvf.init_msvf(jax.random.PRNGKey(0), chart_scale=policy.chart_scale, active_axes=policy.active_axes),
        _val_targets(env, demos, report),
    )
    assert report["val_loss"][-1] < 0.7 * float(untrained)
    assert report["train_loss"][-1] < report["train_loss"][0]
    assert report["origin_norm"] < 1e-3
    assert np.all(np.asarray(policy.active_axes) == np.array([1, 0, 1, 0, 1, 0]))
    action = jax.jit(jax.vmap(bc.msvf_act(env, policy)))(jnp.asarray(demos["obs"][:, 0]))
    assert action.shape == (5, 6) and bool(jnp.all(jnp.abs(action) <= env.action_limit + 1e-6))


def _val_targets(env, demos, report):
    targets = bc.chart_targets(env, *bc.flat_steps(demos, np.asarray(report["val_demos"])))
    return {k: jnp.asarray(v) for k, v in targets.items()}


def test_fit_mlp_loads_into_brax_ppo_networks(env, demos):
    normalizer, params, report = bc.fit_mlp(env, demos, jax.random.PRNGKey(3), epochs=6, hidden=(64, 64))
    assert report["val_loss"][-1] < report["val_loss"][0]
    # The lead's networks: same architecture, built independently, take the cloned parameters as they are.
    networks = ppo_networks.make_ppo_networks(
        env.observation_size,
        6,
        policy_hidden_layer_sizes=(64, 64),
        distribution_type="normal",
        noise_std_type="log",
        preprocess_observations_fn=functools.partial(running_statistics.normalize, max_abs_value=10.0),
    )
    assert jax.tree.structure(networks.policy_network.init(jax.random.PRNGKey(0))) == jax.tree.structure(params)
    obs, actions = bc.flat_steps(demos, np.asarray(report["train_demos"]))
    mean, std = networks.policy_network.apply(normalizer, params, jnp.asarray(obs))
    assert mean.shape == (obs.shape[0], 6) and std.shape == mean.shape
    np.testing.assert_allclose(std, 1.0, rtol=1e-6)  # the std parameter is not trained
    target = np.clip(actions / np.asarray(env.action_limit), -1, 1)
    assert float(np.mean(np.abs(np.asarray(mean) - target))) < float(np.mean(np.abs(target)))
    np.testing.assert_allclose(normalizer.mean, obs.mean(axis=0), atol=1e-4)
