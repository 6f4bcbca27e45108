"""The placing task: its expert places the capsule from both deterministic starts and from random ones,
its keypoints are the bodies' points in world coordinates, its reward is its named terms, and a bad config
is named. The episodes come from tests/placing_helpers.py."""

import mujoco
import numpy as np
import pytest
from placing_helpers import NAME, ROWS, batch, env

import envs
from envs.placing import KEYPOINTS, RADIUS

pytestmark = pytest.mark.xdist_group(NAME)  # with test_envs.py's checks of the task: one worker builds its batch


def test_the_expert_places_the_object_from_both_starts():
    b = batch()
    e = env()
    goal = np.asarray(e.goal_pose())
    for row in ROWS["starts"]:
        pose = b["pose"][row]
        assert b["metrics"]["success"][row, -1] == 1
        assert np.linalg.norm(pose[-1, :2] - goal[:2]) < e.config.place_tolerance
        assert abs(pose[-1, 2] - RADIUS) < 0.002  # resting on the table
        # A transport-and-lower motion: it is carried clear of the table for the first third of the episode.
        assert pose[: e.horizon // 3, 2].min() > RADIUS + 0.04
    # The two starts are the config's, and distinct.
    np.testing.assert_allclose(b["first"].data.qpos[ROWS["starts"][0]], e.config.demo_start, atol=1e-6)
    np.testing.assert_allclose(b["first"].data.qpos[ROWS["starts"][1]], e.config.test_start, atol=1e-6)
    # Random actions do not place it.
    assert b["metrics"]["success"][ROWS["random"], -1].sum() == 0


def test_keypoints_have_their_shape_and_follow_the_bodies():
    """keypoints(state) [K, 3] are the capsule's ends and the palm's centre: the points MuJoCo's own
    kinematics puts at those body-frame offsets, at every step of an expert and a random episode."""
    b = batch()
    e = env()
    assert b["keypoints"].shape == (len(b["keys"]), e.horizon, 3, 3)
    m = e.mj_model
    d = mujoco.MjData(m)
    obj, hand = m.body("object").id, m.body("hand").id
    for row in (ROWS["starts"][0], ROWS["random"][0]):
        for t in (0, e.horizon // 2, e.horizon - 1):
            d.qpos[:] = b["pose"][row, t]
            mujoco.mj_kinematics(m, d)
            ends = d.xpos[obj] + KEYPOINTS[:2] @ d.xmat[obj].reshape(3, 3).T
            palm = d.xpos[hand] + d.xmat[hand].reshape(3, 3) @ KEYPOINTS[2]
            np.testing.assert_allclose(b["keypoints"][row, t], np.vstack([ends, palm]), atol=1e-5)
    # The goal keypoints: the capsule resting at the placement.
    goal = np.asarray(e.goal_keypoints())
    assert goal.shape == (3, 3) and np.allclose(goal[:2, 2], RADIUS)
    np.testing.assert_allclose(b["keypoints"][ROWS["starts"][0], -1], goal, atol=0.004)


def test_the_reward_is_the_sum_of_its_terms():
    b = batch()
    terms = [k for k in b["metrics"] if k.startswith("reward_")]
    assert sorted(terms) == ["reward_keypoint_distance", "reward_placed"]
    ok = np.arange(len(b["keys"])) != ROWS["fault"]  # a faulty step's reward is 0
    np.testing.assert_allclose(b["reward"][ok], sum(b["metrics"][k] for k in terms)[ok], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(b["metrics"]["reward_placed"], b["metrics"]["success"])
    np.testing.assert_allclose(-b["metrics"]["reward_keypoint_distance"], b["metrics"]["keypoint_distance"], rtol=1e-6)


def test_a_fault_ends_the_episode_and_keeps_the_last_good_state():
    b = batch()
    row = ROWS["fault"]
    assert b["done"][row, 0] == 1 and b["metrics"]["nan_resets"][row, 0] == 1
    assert np.all(np.isfinite(b["obs"][row, 0]))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"horizon": 0}, "horizon 0: must be > 0"),
        ({"start_height": (0.0, 0.1)}, "start_height"),
        ({"demo_start": (0.0, 0.0, 0.01, 0.0)}, r"demo_start .* \(clear of the table\)"),
        ({"target": (0.5, 0.0)}, "target .* on the table"),
        ({"kv": 200.0}, "kv 200: .* stable"),
    ],
)
def test_a_bad_config_is_named(overrides, message):
    with pytest.raises(ValueError, match=message):
        envs.make(NAME, **overrides)


def test_start_refuses_an_unknown_index():
    with pytest.raises(ValueError, match="start index 2"):
        env().start(2)
