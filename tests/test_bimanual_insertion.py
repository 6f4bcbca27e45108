"""Bimanual insertion: the scripted expert brings the hands together and inserts the peg, zero and random
actions do not, the walls stop a misaligned or off-axis peg, the only contacts are the declared pairs, every
reward is the goal indicator in the task's goal space and a relabelled goal gets the task's own reward, the
demonstrations are the expert's, a fault is caught, and bad config values are refused. The rows come from
tests/bimanual_helpers.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from bimanual_helpers import NAME, OFFSET_Y, ROWS, batch

import envs
from envs.bimanual_insertion import CLEARANCE, DEPTH, BimanualInsertionConfig

pytestmark = pytest.mark.xdist_group(NAME)  # with test_envs.py's checks of the task: one worker builds its batch


@pytest.fixture(scope="module")
def env():
    return envs.make(NAME)


def _rows(tree, rows):
    return jax.tree.map(lambda v: np.asarray(v)[rows], tree)


def _psi(env, obs):
    """ψ as the observation shows it: the tip and the peg's axis (in the socket's frame) before the goal."""
    g = env.goal_size
    tip, axis = obs[..., -g - 6 : -g - 3], obs[..., -g - 3 : -g]
    return np.concatenate([tip, env.config.orient_scale * (axis - np.array([1.0, 0.0, 0.0]))], -1)


def test_the_expert_inserts_the_peg_and_keeps_it_there(env):
    b = batch()
    rows = ROWS["expert"]
    success = b["metrics"]["success"][rows]
    assert len(rows) >= 32 and success[:, -1].mean() >= 0.9, success[:, -1]
    assert success[:, -10:].mean() >= 0.9  # held at the goal, not only passing through it
    done = success[:, -1] > 0
    assert np.all(b["metrics"]["inserted"][rows][done, -1] == 1)
    assert np.all(np.abs(b["metrics"]["depth"][rows][done, -1] - DEPTH) < 0.002)  # the tip on the bottom
    assert np.all(b["metrics"]["misalignment"][rows][done, -1] < 0.05)
    # The starts differ: the hands apart, each turned its own way (the pair up to 0.4 rad apart).
    yaw = b["first"].info["yaw"][rows]
    assert np.ptp(yaw[:, 0] - yaw[:, 1]) > 0.3
    tip = b["first"].info["tip"][rows]
    assert np.all(tip[:, 0] < -0.05) and np.ptp(tip[:, 1]) > 0.05 and np.ptp(tip[:, 2]) > 0.05


def test_zero_and_random_actions_insert_nothing():
    b = batch()
    assert b["reward"][ROWS["random"]].sum() == 0 and b["reward"][ROWS["zero"]].sum() == 0
    assert np.all(b["metrics"]["goal_distance"][ROWS["random"]] > 0.05)
    # Zero action holds both hands where they are: the controller cancels their weight, and yaw does not drift.
    row = ROWS["zero"]
    assert np.abs(b["positions"][row] - b["first"].info["positions"][row]).max() < 1e-3
    assert np.abs(b["yaw"][row] - b["first"].info["yaw"][row]).max() < 1e-3
    assert np.abs(b["last"].data.qvel[row]).max() < 0.01


def test_the_walls_stop_a_misaligned_peg_and_the_rim_an_offset_one(env):
    """Pushed straight along the hole's axis with the hands 0.4 rad apart, the peg jams in the mouth; lined
    up but 5 mm off the axis (twice the clearance), it rests on the rim. Neither earns a reward."""
    b = batch()
    row = ROWS["misaligned"]
    assert b["reward"][row].sum() == 0
    yaw = b["yaw"][row, -1]
    assert abs(yaw[0] - yaw[1]) > 0.3  # still turned apart: the walls jam the peg, they do not turn it
    assert 0.005 < b["metrics"]["depth"][row, -1] < DEPTH / 2
    row = ROWS["offset"]
    assert b["reward"][row].sum() == 0
    assert abs(b["metrics"]["depth"][row, -1]) < 0.002 and abs(b["metrics"]["lateral"][row, -1] - OFFSET_Y) < 5e-4
    assert b["metrics"]["nan_resets"][[ROWS["misaligned"], row]].sum() == 0


def test_the_only_contacts_are_the_peg_with_the_socket(env):
    """Five declared pairs (the peg with each wall and the bottom), every geom out of the default collisions:
    MJX's candidate contacts are those pairs' four each, nothing else."""
    m = env.mj_model
    assert m.npair == 5 and not m.geom_contype.any() and not m.geom_conaffinity.any()
    peg = m.geom("peg").id
    socket = {m.geom(n).id for n in ("wall_left", "wall_right", "wall_top", "wall_bottom", "socket_floor")}
    pairs = {(int(a), int(b)) for a, b in zip(m.pair_geom1, m.pair_geom2)}
    assert pairs == {(peg, g) for g in socket}
    geoms = np.asarray(batch()["last"].data._impl.contact.geom[0])  # MJX keeps its contacts in `_impl`
    assert len(geoms) <= 20 and {tuple(g) for g in geoms.tolist()} <= pairs
    # A seated peg touches: some of the candidates are active contacts (distance <= 0).
    dist = np.asarray(batch()["last"].data._impl.contact.dist[ROWS["expert"]])
    assert np.all((dist <= 1e-4).any(axis=-1))


def test_every_reward_is_the_goal_indicator_of_the_step_reached(env):
    """r = 1[‖ψ(s') − ψ(g)‖ < ε], ψ(g) the observation's last six entries, ψ(s') the tip and the peg's axis
    in the socket's frame (entries of the observation too): what relabelling recomputes."""
    b = batch()
    goal = b["obs"][..., -env.goal_size :]
    expected = np.linalg.norm(b["achieved"] - goal, axis=-1) < env.goal_epsilon
    np.testing.assert_array_equal(b["reward"], expected.astype(np.float32))
    np.testing.assert_array_equal(b["reward"], np.asarray(env.goal_reward(jnp.asarray(b["achieved"]), goal)))
    np.testing.assert_array_equal(b["metrics"]["success"], b["reward"])
    # The goal is the finished insertion, the same every step of every episode.
    np.testing.assert_allclose(goal, np.broadcast_to([DEPTH, 0, 0, 0, 0, 0], goal.shape), atol=1e-7)
    np.testing.assert_allclose(env.inserted_goal, [DEPTH, 0, 0, 0, 0, 0], atol=1e-7)
    # ψ(s') is the tip and orient_scale times the axis less the hole's, as the observation shows them.
    psi = _psi(env, b["obs"])
    np.testing.assert_allclose(b["achieved"][ROWS["expert"]], psi[ROWS["expert"]], atol=1e-6)
    assert b["reward"][ROWS["expert"]].sum() > 0


def test_a_relabelled_goal_gets_the_reward_the_task_gives_it(env):
    """A goal taken from the episode's own states (HER's future goals, HinDRL's demonstration states): the
    task given that goal computes the reward the relabeller does, and the observation differs only in its
    goal entries."""
    b = batch()
    rows = ROWS["expert"][:6]
    last = _rows(b["last"], rows)
    # Per episode: its 10th state (still on the approach: reward 0 at the end) and its last (reward 1).
    goals = np.stack([b["achieved"][rows, 9], b["achieved"][rows, -1]], 1)  # [rows, 2, g]
    retarget = jax.jit(jax.vmap(jax.vmap(env.retarget, in_axes=(None, 0))))
    moved = jax.device_get(retarget(last, jnp.asarray(goals)))
    np.testing.assert_allclose(moved.obs[..., -env.goal_size :], goals, atol=1e-7)
    achieved = b["achieved"][rows, -1][:, None]
    np.testing.assert_array_equal(moved.reward, env.goal_reward(jnp.asarray(achieved), jnp.asarray(goals)))
    np.testing.assert_array_equal(moved.reward, np.broadcast_to([0.0, 1.0], moved.reward.shape))
    g = env.goal_size
    state_part = moved.obs[..., :-g]
    np.testing.assert_array_equal(state_part, np.broadcast_to(last.obs[:, None, :-g], state_part.shape))


def test_the_demonstrations_are_expert_episodes_that_end_inserted(env):
    """GoalTask.demonstrations (what DPGfD replays and HinDRL draws its goals from): [episodes, horizon, ...]
    of the task's own expert, ψ(s') of each step the task's achieved goal, ending at the goal."""
    demos = jax.device_get(jax.jit(env.demonstrations, static_argnums=1)(jax.random.PRNGKey(2), 2))
    h, g = env.horizon, env.goal_size
    assert demos["observation"].shape == demos["next_observation"].shape == (2, h, env.observation_size)
    assert demos["action"].shape == (2, h, 8) and demos["achieved_goal"].shape == (2, h, g)
    assert demos["reward"].shape == demos["done"].shape == demos["goal_reward_weight"].shape == (2, h)
    np.testing.assert_array_equal(demos["observation"][:, 1:], demos["next_observation"][:, :-1])
    nxt = demos["next_observation"]
    np.testing.assert_allclose(demos["achieved_goal"], _psi(env, nxt), atol=1e-6)
    np.testing.assert_array_equal(demos["reward"], env.goal_reward(demos["achieved_goal"], nxt[..., -g:]))
    assert np.all(demos["reward"][:, -1] == 1) and np.all(demos["done"] == 0)
    assert np.all(demos["goal_reward_weight"] == 1) and np.all(np.abs(demos["action"]) <= 1)
    assert env.demonstrator() == envs.make_expert(NAME, env)


def test_a_physics_fault_ends_the_episode_and_keeps_the_observation_finite():
    b = batch()
    row = ROWS["fault"]
    assert b["done"][row, 0] == 1 and b["metrics"]["nan_resets"][row, 0] == 1
    assert np.all(np.isfinite(b["obs"][row, 0])) and b["reward"][row, 0] == 0


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("horizon", 0, "horizon 0: must be > 0"),
        ("force_limit", -1.0, "force_limit -1: must be > 0"),
        ("yaw_range", 1.0, "yaw_range 1: must be in [0, 0.5]"),
        ("start_range", 0.2, "start_range 0.2: must be in [0, 0.1]"),
        ("separation", 0.1, "separation 0.1: must leave the tip at least 0.05 m outside the mouth"),
        ("goal_epsilon", 0.02, "goal_epsilon 0.02: must be below half the hole's depth"),
        ("max_speed", "fast", "max_speed 'fast': must be a number"),
    ],
)
def test_bad_config_values_are_refused_by_name(field, value, message):
    with pytest.raises(ValueError) as e:
        envs.make(NAME, **{field: value})
    assert message in str(e.value)


def test_the_action_the_goal_and_the_observation(env):
    """[v_peg, v_socket, ω_peg, ω_socket] (8); a six-entry goal at the observation's end; the clearance a
    few millimetres."""
    assert envs.default_config(NAME) == BimanualInsertionConfig()
    assert (env.action_size, env.goal_size, env.observation_size) == (8, 6, 40)
    assert 0.001 <= CLEARANCE <= 0.005
    assert env.goal_epsilon == env.config.goal_epsilon < DEPTH / 2


def test_only_a_peg_inside_the_hole_and_lined_up_is_at_the_goal(env):
    """Where the walls let the tip go near the bottom's centre without being in the hole: behind the bottom
    with the peg turned around (its axis flipped), or beside the outer wall; and a seated peg 0.07 rad off."""
    goal = env.inserted_goal
    x = jnp.array([1.0, 0.0, 0.0])
    at = lambda tip, axis: float(env.goal_reward(env.encode(jnp.asarray(tip), jnp.asarray(axis)), goal))
    assert at([DEPTH, 0.0, 0.0], x) == 1 and at([DEPTH, CLEARANCE, -CLEARANCE], x) == 1
    assert at([DEPTH + 0.005, 0.0, 0.0], -x) == 0  # turned around, pressed on the bottom's back face
    assert at([DEPTH, 0.0275, 0.0], x) == 0  # beside the outer wall (its face 17.5 mm off, the peg's half side)
    assert at([DEPTH, 0.0, 0.0], [np.cos(0.07), np.sin(0.07), 0.0]) == 0  # seated, 0.07 rad off


@pytest.mark.slow  # three programs with MJX physics (the demonstrations, the SAC updates, the evaluation)
def test_sac_with_hindrl_goals_trains_on_the_task(tmp_path):
    """A tiny `--algo sac --relabel hindrl` run through rlfd.training: the task's demonstrations are drawn
    (all of them inserted), the replay relabelled with their states, and the run evaluates."""
    import json

    from rlfd.config import TrainConfig, resolve, validate
    from rlfd.training import train

    config = TrainConfig(
        env=NAME,
        algo="sac",
        relabel="hindrl",
        demo_ratio=0.25,
        bc_weight=1.0,
        num_envs=8,
        num_minibatches=1,
        num_timesteps=8 * 100,
        batch_size=16,
        replay_size=1600,
        grad_updates_per_step=1,
        num_evals=1,
        eval_episodes=4,
        num_demos=2,
        policy_hidden=(16,),
        value_hidden=(16,),
        out=str(tmp_path / "run"),
    )
    validate(config)
    results = train(resolve(config), progress=False)
    record = json.loads((tmp_path / "run" / "results.json").read_text())
    assert record["prior"]["demo_transitions"] == 2 * 100 and record["prior"]["demo_successes"] == 2
    assert record["config"]["episode_length"] == 100 and record["env_steps"] == 800
    assert 0.0 <= results["success_rate"][0] <= 1.0
