"""Hand-designed pose corrections (rlfd.hand_designed): the linear force-feedback law, the random wiggle,
the prior alone as None / None, and benchmarks/rlfd_tables.py --table 4.5 at a tiny size."""

import functools
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from straight_descent import straight_descent_prior

import envs
from envs.insertion import obs_slice
from rlfd import evaluation
from rlfd import hand_designed as hd
from rlfd.priors import dmp as dmp_lib
from rlfd.residual import PoseComposer, ResidualEnv

HORIZON = 50  # the task's episode: the synthetic DMP reaches the rim at about 1.5 s of its 2.5 s


@pytest.fixture(scope="module")
def peg():
    """Peg on C physics under a synthetic DMP (a straight descent to the seat; no expert demo compiles)."""
    task = envs.make("peg_insertion", physics="c")
    prior = straight_descent_prior(task.dt)
    full = ResidualEnv(task, prior, PoseComposer("full_pose"), HORIZON)
    translation = ResidualEnv(task, prior, PoseComposer("translation"), HORIZON)
    return task, prior, full, translation


def _obs(env, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0), clock=0.5, estimate=(0.01, -0.02, 0.03, 1.0, 0.0)):
    """A residual observation with the given contact wrench (N, N m, hole frame) and clock."""
    task = env.unwrapped
    obs = np.zeros(task.observation_size + 4, np.float32)
    obs[obs_slice("force")] = np.asarray(force) / task.config.force_scale
    obs[obs_slice("torque")] = np.asarray(torque) / (task.config.force_scale * task.torque_lever)
    obs[obs_slice("estimate")] = estimate
    obs[-1] = clock
    return jnp.asarray(obs)


def test_the_observation_carries_the_wrench_where_the_laws_read_it(peg):
    task, *_ = peg
    state = jax.jit(task.reset)(jax.random.PRNGKey(0))
    wrench = jnp.array([0.7, -1.1, 4.0, 0.02, -0.01, 0.03])
    obs = jax.jit(task._obs)(state.data, {**state.info, "wrench": wrench})
    frame = jaxlie.SO3(state.info["frame_quat"]).inverse()
    np.testing.assert_allclose(obs[obs_slice("force")] * task.config.force_scale, frame.apply(wrench[:3]), atol=1e-6)
    torque = obs[obs_slice("torque")] * task.config.force_scale * task.torque_lever
    np.testing.assert_allclose(torque, frame.apply(wrench[3:]), atol=1e-7)
    assert obs.shape[-1] == obs_slice("estimate").stop


def test_the_linear_law_yields_along_the_lateral_force_with_its_gain(peg):
    *_, full, translation = peg
    act = jax.jit(hd.make_act(full, hd.policy("linear", "none", hd.HandDesigned(force_gain=2e-3))))
    force = np.array([0.6, -0.3, 8.0])  # N: pressed down on a rim that pushes toward +x, -y
    a = np.asarray(act(_obs(full, force=force)))
    np.testing.assert_allclose(a[:2], 2e-3 * force[:2] / full.composer.max_translation, rtol=1e-5)
    assert a[2] == 0 and np.all(a[3:] == 0)  # no correction along the press, none of the orientation
    assert np.all(np.asarray(act(_obs(full))) == 0)  # no contact, no correction
    assert np.all(np.abs(np.asarray(act(_obs(full, force=(50.0, 0.0, 0.0))))) <= 1)  # clipped to the bounds
    # Torque feedback: ρ = k_τ τ, on all three axes.
    act = jax.jit(hd.make_act(full, hd.policy("none", "linear", hd.HandDesigned(torque_gain=2.0))))
    torque = np.array([0.01, -0.02, 0.005])
    a = np.asarray(act(_obs(full, force=force, torque=torque)))
    np.testing.assert_allclose(a[3:], 2.0 * torque / full.composer.max_rotation, rtol=1e-4)
    assert np.all(a[:3] == 0)
    # Translation corrections: the residual's action has the translation's three entries only.
    act = hd.make_act(translation, hd.policy("linear", "linear", hd.HandDesigned(force_gain=2e-3, torque_gain=2.0)))
    assert act(_obs(translation, force=force)).shape == (3,)


def test_the_clock_reads_back_as_seconds(peg):
    *_, full, _ = peg
    t = jnp.array([0.0, 0.05, 1.0, 2.45])
    np.testing.assert_allclose(hd.clock_seconds(full)(dmp_lib.phase(full.base.dmp, t)), t, atol=1e-5)


def test_the_random_wiggle_is_bounded_smooth_random_per_episode_and_reproducible(peg):
    *_, full, _ = peg
    hand = hd.policy("random", "random", hd.HandDesigned(wiggle_translation=0.5, wiggle_rotation=0.25))
    phases = dmp_lib.phase(full.base.dmp, full.dt * jnp.arange(HORIZON))

    def episode(key, hand):  # the wiggle over an episode's clock, on its own reset's observation
        obs = full.reset(key).obs
        return jax.vmap(lambda z: hd.make_act(full, hand)(obs.at[-1].set(z)))(phases)

    run = jax.jit(jax.vmap(episode, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    a = np.asarray(run(keys, hand))
    assert np.abs(a[..., :2]).max() <= 0.5 + 1e-6 and np.abs(a[..., 3:]).max() <= 0.25 + 1e-6
    assert np.all(a[..., 2] == 0)  # lateral only
    assert a[..., :2].std(axis=1).min() > 0.02 and a[..., 3:].std(axis=1).min() > 0.01  # it moves
    assert np.abs(np.diff(a, axis=1)).max() < 0.5  # and smoothly (a sum of sinusoids of at most 1 Hz)
    assert min(np.abs(a[i] - a[j]).max() for i in range(4) for j in range(i)) > 0.05  # episodes differ
    np.testing.assert_array_equal(np.asarray(run(keys, hand)), a)  # the same keys, the same wiggle
    assert np.abs(np.asarray(run(keys, hand.replace(seed=1))) - a).max() > 0.05  # another seed, another
    # Gated on contact: with no contact force the wiggle rests.
    assert np.all(np.asarray(run(keys, hand.replace(wiggle_contact=1.0))) == 0)


def test_policy_refuses_bad_laws_and_gains():
    with pytest.raises(ValueError, match="translation law 'wiggle'"):
        hd.policy("wiggle", "none", hd.HandDesigned())
    with pytest.raises(ValueError, match="force_gain 0.0 must be positive"):
        hd.policy("linear", "none", hd.HandDesigned())
    # Laws not named are switched off whatever their gains.
    hand = hd.policy("none", "random", hd.HandDesigned(force_gain=1e-3, wiggle_rotation=0.5))
    assert hand.force_gain == 0 and hand.wiggle_rotation == 0.5
    with pytest.raises(KeyError, match="no hand-designed gains for box_insertion_2d"):
        hd.default_gains("box_insertion_2d", "linear_none")


@pytest.fixture(scope="module")
def program(peg):
    *_, full, _ = peg
    return jax.jit(functools.partial(hd.evaluate, full, episode_length=HORIZON))


def test_none_none_is_the_prior_alone_and_the_laws_act_in_one_jitted_program(peg, program):
    *_, full, _ = peg
    rows = [
        hd.policy("none", "none", hd.HandDesigned()),
        hd.policy("linear", "linear", hd.HandDesigned(force_gain=8e-3, torque_gain=4.0)),
        hd.policy("random", "random", hd.HandDesigned(wiggle_translation=1.0, wiggle_rotation=1.0)),
    ]
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    out = jax.device_get(program(hd.stack(rows), np.broadcast_to(keys, (3, *keys.shape))))
    prior = jax.device_get(jax.jit(lambda k: evaluation.evaluate(full, lambda o: jnp.zeros(6), k, HORIZON, True))(keys))
    for name, value in prior.items():
        np.testing.assert_array_equal(out[name][0], value, err_msg=name)
    assert prior["peak_contact_force"] > 1  # the prior's episodes reach the rim: the laws have a wrench
    # The laws change the episodes: the commanded torque (the prior commands none) and the forces.
    assert np.all(out["mean_commanded_torque"][1:] > prior["mean_commanded_torque"] + 1e-4)
    assert np.all(out["mean_contact_force"][1:] != prior["mean_contact_force"])


def test_table_4_5_runs_on_peg_at_a_tiny_size(peg, program, tmp_path, monkeypatch):
    """benchmarks/rlfd_tables.py --table 4.5 end to end: three rows on one evaluation seed of four episodes
    (the shape of the test above: its compiled program serves), a train.py results.json for the full-pose
    PPO row, the translation one listed as its command."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import rlfd_tables

    *_, full, _ = peg
    monkeypatch.setattr(rlfd_tables, "env_for_table_4_5", lambda task, physics: (full, HORIZON, {"base": "dmp"}))
    monkeypatch.setattr(rlfd_tables, "evaluator", lambda env, horizon: program)
    ppo = tmp_path / "results.json"
    record = {"env": "peg_insertion", "config": {"corrections": "full_pose"}, "success_rate": [0.9, 1.0]}
    ppo.write_text(json.dumps(record))
    args = rlfd_tables.Args(
        table="4.5",
        tasks=("peg_insertion",),
        rows=("none_none", "linear_none", "linear_random"),
        eval_seeds=1,
        eval_episodes=4,
        ppo_results=(f"peg_insertion={ppo}",),
        out=str(tmp_path / "table"),
    )
    rows = rlfd_tables.main(args)
    by = {r["row"]: r for r in rows}
    assert set(by) == {"ppo_full_pose", "none_none", "linear_none", "linear_random"}
    assert by["ppo_full_pose"]["success_mean"] == pytest.approx(0.95)
    assert len(by["linear_none"]["success_per_seed"]) == 1 and by["linear_none"]["gains"]["force_gain"] > 0
    assert by["linear_random"]["gains"]["wiggle_rotation"] > 0 and by["linear_random"]["gains"]["torque_gain"] == 0
    assert by["none_none"]["peak_contact_force"] >= by["none_none"]["mean_contact_force"] > 0
    table = (tmp_path / "table" / "table.md").read_text()
    assert "| full pose | PPO / PPO | 95.0% ± 5.0 (SE 5.0) | 97.9 / 92.2 / 70.6% |" in table
    assert "--corrections translation" in table and "| peg | Linear / None |" in table
    assert json.loads((tmp_path / "table" / "table.json").read_text())["table"] == "4.5"
