"""The arm (envs/assets/panda_arm.xml), the arm tasks' models built from it and the floating tasks' XMLs
(envs/insertion_arm.arm_task_model), and its operational-space impedance law (envs/arm.py).

The kinematics against a direct evaluation of Franka's DH table (numpy, MuJoCo's C engine), the limits
against the specifications, each task's model against the arm's file and its floating task's (plain
MuJoCo, no JAX), and the controller on one compiled program, called for a few 1.5 s runs from the nominal
posture: holding the pose, a position step, a yaw step, and a target it cannot reach with stiff gains
(torques at their limits, a joint driven into its range's end).
"""

import jax
import jax.numpy as jnp
import jaxlie
import mujoco
import numpy as np
import pytest

from envs import arm
from envs import base as envs_base
from envs.base import AssetError, mjx
from envs.gear_insertion_arm import GearInsertionArm
from envs.insertion_arm import ARM_XML, arm_task_model
from envs.peg_insertion_arm import POSTURE, PegInsertionArm
from envs.rj45_insertion_arm import RJ45InsertionArm

ARM_TASKS = (PegInsertionArm, GearInsertionArm, RJ45InsertionArm)


def task_model(task=PegInsertionArm) -> mujoco.MjModel:
    """The arm task's model, as the task builds it."""
    return arm_task_model(task.assets / task.xml, task.part, task.held_geom, task.held_mass)


# Franka's modified DH table (a, d, alpha) of joints 1-7, then the flange.
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
]
FLANGE = 0.107
BASE = np.array([-0.5, 0.0, -0.0255])  # the arm's base frame in the world (the hole's frame)
RANGES = [(-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698)]
RANGES += [(-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973)]
TORQUES = [87, 87, 87, 87, 12, 12, 12]
DT, STEPS = 0.0025, 600  # 1.5 s of physics


def dh_flange(q: np.ndarray) -> np.ndarray:
    """The flange's 4 x 4 pose in the base frame: RotX(alpha) TransX(a) TransZ(d) RotZ(q) per joint."""

    def rot(axis, angle):
        c, s = np.cos(angle), np.sin(angle)
        r = np.eye(4)
        i, j = {"x": (1, 2), "z": (0, 1)}[axis]
        r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
        return r

    def move(x, z):
        t = np.eye(4)
        t[0, 3], t[2, 3] = x, z
        return t

    pose = np.eye(4)
    for (a, d, alpha), qi in zip(DH, q):
        pose = pose @ rot("x", alpha) @ move(a, d) @ rot("z", qi)
    return pose @ move(0.0, FLANGE)


@pytest.mark.parametrize("q", [np.zeros(7), np.array([0.3, -0.5, 0.8, -2.0, -1.1, 1.9, 0.4])], ids=["zero", "bent"])
def test_kinematics_match_the_dh_table(q):
    m = task_model()
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    hand = m.body("hand").id
    flange = dh_flange(q)
    np.testing.assert_allclose(d.xpos[hand] - BASE, flange[:3, 3], atol=1e-6)
    # The hand is the flange turned -pi/4 about its z.
    c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
    np.testing.assert_allclose(
        d.xmat[hand].reshape(3, 3), flange[:3, :3] @ [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-6
    )
    if not q.any():  # the well-known zero pose: flange 0.088 m forward, 0.926 m up, pointing down
        np.testing.assert_allclose(flange[:3, 3], [0.088, 0.0, 0.926], atol=1e-9)
        np.testing.assert_allclose(flange[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)


def test_limits_are_the_specifications():
    m = task_model()
    assert m.nv == m.nu == 7 and all(m.jnt_limited) and all(m.actuator_ctrllimited)
    np.testing.assert_allclose(m.jnt_range, RANGES)
    np.testing.assert_allclose(m.actuator_ctrlrange, np.stack([-np.array(TORQUES), TORQUES], axis=1))
    np.testing.assert_allclose(
        m.body_mass[m.body("link1").id : m.body("hand").id + 1], [4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74, 0.73 + 0.1]
    )  # the hand holds the 0.1 kg peg
    # Only the peg collides, and only through the explicit pairs with the hole.
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    peg = m.geom("peg").id
    assert m.npair == 5 and all(peg in pair for pair in zip(m.pair_geom1, m.pair_geom2))


def receptacle_geoms(m: mujoco.MjModel) -> np.ndarray:
    """The geoms of the model's one mocap body (the receptacle)."""
    assert m.nmocap == 1
    return np.flatnonzero(m.geom_bodyid == np.flatnonzero(m.body_mocapid >= 0)[0])


def pair_geom_names(m: mujoco.MjModel) -> list[set[str]]:
    """Each contact pair's two geoms (the compiler orders a pair's geoms by their bodies)."""
    return [{m.geom(int(a)).name, m.geom(int(b)).name} for a, b in zip(m.pair_geom1, m.pair_geom2)]


@pytest.mark.parametrize("task", ARM_TASKS, ids=lambda t: t.__name__)
def test_each_task_carries_the_arm_of_its_file(task):
    """Bodies, joints, masses, inertias, damping, armature, limits and motors are panda_arm.xml's; the held
    part adds its mass to the hand and no joint."""
    m, a = task_model(task), mujoco.MjModel.from_xml_path(str(ARM_XML))
    assert m.nq == m.nv == m.nu == m.njnt == 7 and all(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
    links = [f"link{i}" for i in range(1, 8)]
    ids, arm_ids = ([x.body(n).id for n in [*links, "hand"]] for x in (m, a))
    for field in ("body_pos", "body_quat"):
        np.testing.assert_array_equal(getattr(m, field)[ids], getattr(a, field)[arm_ids], err_msg=field)
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat"):
        np.testing.assert_array_equal(getattr(m, field)[ids[:-1]], getattr(a, field)[arm_ids[:-1]], err_msg=field)
    hand = m.body("hand").id
    assert m.body_mass[hand] == pytest.approx(a.body_mass[a.body("hand").id] + task.held_mass, rel=1e-12)
    for field in ("jnt_range", "jnt_solref", "dof_damping", "dof_armature", "actuator_ctrlrange", "actuator_gear"):
        np.testing.assert_array_equal(getattr(m, field), getattr(a, field), err_msg=field)
    assert [m.actuator(i).name for i in range(m.nu)] == [f"joint{i}" for i in range(1, 8)]
    # The part's frame is the arm's mount, on the hand beside the TCP.
    for site, arm_site in ((task.part, "mount"), ("tcp", "tcp")):
        assert m.site_bodyid[m.site(site).id] == hand
        np.testing.assert_array_equal(m.site(site).pos, a.site(arm_site).pos)
        np.testing.assert_array_equal(m.site(site).quat, a.site(arm_site).quat)
    # Nothing of the arm collides.
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()


@pytest.mark.parametrize("task", ARM_TASKS, ids=lambda t: t.__name__)
def test_the_receptacle_pairs_and_option_are_the_floating_tasks(task):
    m, f = task_model(task), mujoco.MjModel.from_xml_path(str(task.assets / task.xml))
    mine, theirs = receptacle_geoms(m), receptacle_geoms(f)
    assert [m.geom(int(i)).name for i in mine] == [f.geom(int(i)).name for i in theirs]
    for field in ("geom_type", "geom_size", "geom_pos", "geom_quat", "geom_condim", "geom_friction", "geom_solref"):
        np.testing.assert_array_equal(getattr(m, field)[mine], getattr(f, field)[theirs], err_msg=field)
    assert m.npair == f.npair > 0 and pair_geom_names(m) == pair_geom_names(f)
    for field in ("pair_dim", "pair_friction", "pair_solref", "pair_solreffriction", "pair_solimp", "pair_margin"):
        np.testing.assert_array_equal(getattr(m, field), getattr(f, field), err_msg=field)
    for field in ("timestep", "iterations", "ls_iterations", "solver", "cone", "integrator", "disableflags"):
        assert getattr(m.opt, field) == getattr(f.opt, field), field


@pytest.mark.parametrize("task", ARM_TASKS, ids=lambda t: t.__name__)
def test_the_built_task_solves_with_the_floating_tasks_iterations_or_the_arms_more(task):
    """The gear and the plug jammed askew need 8 Newton iterations on the arm (4 let the arm be flung: the
    classes' comments); the peg keeps its file's. Every other option is the file's."""
    built, f = task().mj_model, mujoco.MjModel.from_xml_path(str(task.assets / task.xml))
    expected = {PegInsertionArm: f.opt.iterations, GearInsertionArm: 8, RJ45InsertionArm: 8}[task]
    assert built.opt.iterations == expected >= f.opt.iterations
    for field in ("timestep", "ls_iterations", "solver", "cone", "integrator", "disableflags"):
        assert getattr(built.opt, field) == getattr(f.opt, field), field


@pytest.mark.parametrize("task", ARM_TASKS, ids=lambda t: t.__name__)
def test_the_part_is_geoms_of_the_hand_at_its_frame(task):
    """No body and no free joint of its own: the floating part's geoms, placed in the part's frame (the site)
    as they are in the floating body's."""
    m, f = task_model(task), mujoco.MjModel.from_xml_path(str(task.assets / task.xml))
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, task.part) == -1
    assert mujoco.mjtJoint.mjJNT_FREE not in m.jnt_type
    theirs = np.flatnonzero(f.geom_bodyid == f.body(task.part).id)
    mine = np.flatnonzero(m.geom_bodyid == m.body("hand").id)[-len(theirs) :]  # after the hand's own
    assert [m.geom(int(i)).name for i in mine] == [f.geom(int(i)).name for i in theirs]
    for field in ("geom_type", "geom_size"):
        np.testing.assert_array_equal(getattr(m, field)[mine], getattr(f, field)[theirs], err_msg=field)
    materials = [[x.material(int(i)).name for i in x.geom_matid[g]] for x, g in ((m, mine), (f, theirs))]
    assert materials[0] == materials[1]
    d = mujoco.MjData(m)
    d.qpos[:] = POSTURE
    mujoco.mj_kinematics(m, d)
    site = m.site(task.part).id
    frame = d.site_xmat[site].reshape(3, 3)
    np.testing.assert_allclose((d.geom_xpos[mine] - d.site_xpos[site]) @ frame, f.geom_pos[theirs], atol=1e-12)
    rotations = np.zeros((len(theirs), 9))
    for row, quat in zip(rotations, f.geom_quat[theirs]):
        mujoco.mju_quat2Mat(row, quat)
    relative = frame.T @ d.geom_xmat[mine].reshape(-1, 3, 3)
    np.testing.assert_allclose(relative, rotations.reshape(-1, 3, 3), atol=1e-12)


def test_a_part_or_mount_that_is_not_there_names_the_file(tmp_path):
    peg = PegInsertionArm.assets / PegInsertionArm.xml
    with pytest.raises(AssetError, match=r"peg_insertion.xml: the part must be a body 'nope'"):
        arm_task_model(peg, "nope", "peg", 0.1)
    with pytest.raises(AssetError, match=r"peg_insertion.xml: .* a geom 'web'"):
        arm_task_model(peg, "peg", "web", 0.1)
    elsewhere = tmp_path / "arm.xml"
    elsewhere.write_text(ARM_XML.read_text().replace('name="mount"', 'name="elsewhere"'))
    with pytest.raises(AssetError, match=rf"{elsewhere}: the arm must have a site 'mount'"):
        arm_task_model(peg, "peg", "peg", 0.1, elsewhere)
    with pytest.raises(AssetError, match="XML asset not found"):
        arm_task_model(tmp_path / "missing.xml", "peg", "peg", 0.1)


# The runs: (target position offset from the start, target yaw offset, stiffness scale), all from POSTURE.
RUNS = {
    "hold": ([0.0, 0.0, 0.0], 0.0, 1.0),
    "step": ([0.02, 0.0, -0.02], 0.0, 1.0),
    "yaw": ([0.0, 0.0, 0.0], 0.3, 1.0),
    "unreachable": ([0.15, 0.1, 0.1], -2.5, 50.0),  # q7 would have to pass its limit
}


@pytest.fixture(scope="module")
def runs():
    """Per run: the peg's position and yaw, the applied torques and the joint angles at every physics step."""
    m = task_model()
    model = mjx.put_model(m)
    data0 = mjx.make_data(model).replace(qpos=jnp.asarray(POSTURE))
    ee = arm.EndEffector.of(m, "peg")
    start_pos, start_rot = arm.part_pose(mjx.kinematics(model, data0), ee)
    posture, limit = jnp.asarray(POSTURE), jnp.asarray(m.actuator_ctrlrange[:, 1], jnp.float32)
    gains = arm.OperationalSpaceGains()

    def run(offset, yaw, stiffness):
        target_pos, target_rot = start_pos + offset, jaxlie.SO3.from_z_radians(yaw) @ start_rot

        def control(d):
            torque, _, _ = arm.operational_space_torque(
                model, d, ee, target_pos, target_rot, posture, limit, gains, stiffness
            )
            return torque, None

        def substep(d, _):
            d, _ = arm.controlled_step(model, d, control)
            pos, rot = arm.part_pose(d, ee)
            return d, (pos, rot.wxyz, d.ctrl, d.qfrc_actuator, d.qpos)

        _, out = jax.lax.scan(substep, data0, None, length=STEPS)
        return out

    # One compiled program, called per run, not vmapped: XLA's CPU backend with its fusion emitters (the
    # default) runs this arm's batched step orders of magnitude slower (docs/performance.md §3.6).
    run = jax.jit(run)
    outs = [run(jnp.asarray(o, jnp.float32), jnp.float32(y), jnp.float32(k)) for o, y, k in RUNS.values()]
    pos, quat, ctrl, qfrc, qpos = (np.stack(x) for x in zip(*jax.device_get(outs)))
    # The kinematics lag one step (they are the step's start): drop the first sample.
    out = {}
    for i, name in enumerate(RUNS):
        target = np.asarray(start_pos) + np.asarray(RUNS[name][0])
        yaw = 2 * np.arctan2(quat[i, 1:, 3], quat[i, 1:, 0]) - 2 * np.arctan2(start_rot.wxyz[3], start_rot.wxyz[0])
        out[name] = {
            "error": np.linalg.norm(pos[i, 1:] - target, axis=-1),
            "yaw_error": np.abs((yaw - RUNS[name][1] + np.pi) % (2 * np.pi) - np.pi),
            "ctrl": ctrl[i],
            "qfrc": qfrc[i],
            "qpos": qpos[i],
        }
    return out


def at(seconds: float) -> int:
    return int(round(seconds / DT)) - 2  # the sample after `seconds` of physics (the first one dropped)


def test_holds_the_pose_against_gravity(runs):
    r = runs["hold"]
    assert r["error"].max() < 1e-3  # m, over 1.5 s
    assert r["yaw_error"].max() < 1e-3
    assert np.abs(r["ctrl"][:, 1]).max() > 10.0  # the shoulder is holding the arm up: gravity is compensated


def test_follows_a_step_within_its_bandwidth(runs):
    r = runs["step"]
    assert r["error"][0] > 0.025  # 28 mm away at the start
    assert r["error"][at(0.5)] < 0.01 and r["error"][at(1.0)] < 1.5e-3 and r["error"][at(1.5)] < 5e-4
    assert r["error"][at(0.5) :].max() < r["error"][0]  # no overshoot back beyond the start
    y = runs["yaw"]
    assert y["yaw_error"][0] > 0.29 and y["yaw_error"][at(1.0)] < 0.05 and y["yaw_error"][at(1.5)] < 0.01
    assert y["error"].max() < 2e-3  # turning the wrist barely moves the peg's origin


def test_torques_and_joints_stay_within_the_limits(runs):
    for name, r in runs.items():
        assert np.all(np.abs(r["ctrl"]) <= np.asarray(TORQUES) + 1e-4), name
        assert np.all(np.abs(r["qfrc"]) <= np.asarray(TORQUES) + 1e-3), name  # what the motors apply
        low, high = np.asarray(RANGES).T
        assert np.all(r["qpos"] > low - 0.01) and np.all(r["qpos"] < high + 0.01), name
    r = runs["unreachable"]
    # The law asks for more than the wrist can give: the clip is what keeps it inside.
    assert np.isclose(np.abs(r["ctrl"][:, 4:]).max(), 12.0) and np.isclose(np.abs(r["ctrl"][:, :4]).max(), 87.0)
    assert r["qpos"][:, 6].max() > RANGES[6][1] - 0.02  # q7 reaches the end of its range and stays there


def test_the_arm_tasks_train_on_longer_episodes_and_stiffer_gains():
    """train.py's presets for the arm: 60-step episodes (the floating tasks' 50) unless a length is given,
    and every part's task-space spring at 3000 N/m and 30 N m/rad (the floating part's 400 and 2)."""
    import envs
    from rlfd.config import TrainConfig, resolve

    for task, floating in zip(ARM_TASKS, ("peg_insertion", "gear_insertion", "rj45_insertion")):
        name = f"{floating}_arm"
        assert envs.task_class(name) is task
        assert resolve(TrainConfig(env=name)).episode_length == 60
        assert resolve(TrainConfig(env=name, episode_length=50)).episode_length == 50
        assert resolve(TrainConfig(env=floating)).episode_length == 50
        arm_gains = envs.default_config(name)
        assert (arm_gains.stiffness_pos, arm_gains.stiffness_rot) == (3000.0, 30.0)
        assert envs.default_config(floating).stiffness_pos == 400.0


def test_the_video_camera_frames_every_link_and_the_receptacle():
    """train.py eval --video on the arm looks from the task's `render_distance` at its `render_lookat`: every
    link, the hand and the receptacle are in the frame (hiding any of them changes the image), where the
    floating tasks' close-up of the hole shows the receptacle but not the arm's base (link1)."""
    from rlfd.render import import_mujoco_for_rendering, render_frames

    import_mujoco_for_rendering()
    m = task_model()
    data = mujoco.MjData(m)
    data.qpos[:] = POSTURE
    mujoco.mj_forward(m, data)
    frames = {"qpos": data.qpos[None].copy(), "mocap_pos": data.mocap_pos[None].copy()}
    frames["mocap_quat"] = data.mocap_quat[None].copy()
    views = {
        "task": (np.asarray(PegInsertionArm.render_lookat), PegInsertionArm.render_distance),
        "close-up": (None, envs_base.MjxEnv.render_distance),
    }

    def image(view, hidden=()):
        group = m.geom_group.copy()
        m.geom_group[list(hidden)] = 5  # a group the renderer's default options do not draw
        try:
            return render_frames(m, frames, 160, 120, *views[view])[0].astype(int)
        finally:
            m.geom_group[:] = group

    parts = {name: np.flatnonzero(m.geom_bodyid == m.body(name).id) for name in [f"link{i}" for i in range(1, 8)]}
    parts["hand"] = np.flatnonzero(m.geom_bodyid == m.body("hand").id)
    parts["receptacle"] = receptacle_geoms(m)
    shown = {view: image(view) for view in views}
    for view in views:
        for name, geoms in parts.items():
            assert len(geoms), name
            changed = (np.abs(image(view, geoms) - shown[view]).sum(-1) > 30).mean()
            if view == "task" or name == "receptacle":
                assert changed > 0.002, (view, name, changed)  # at 160 x 120: 0.4-2.2% of the pixels each
            elif name == "link1":
                assert changed < 0.001, (view, name, changed)  # at most a sliver of its shadow
