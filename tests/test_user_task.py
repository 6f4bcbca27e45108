"""A researcher's own task, from outside the repository: a module beside where train.py runs registers it
(--import), an installed package declares it (entry-point group rlfd.envs), and its policy is evaluated."""

import importlib.metadata
import json
import subprocess
import sys
from pathlib import Path

import pytest

import envs
from rlfd import cli

ROOT = Path(__file__).resolve().parents[1]

# A 16 mm square peg into a 17 mm square hole (0.5 mm clearance per side), 25 mm deep: the peg task's
# scene (envs/assets/peg_insertion.xml) with the user's own sizes.
USER_XML = """<mujoco model="user_peg">
  <option timestep="0.0025" iterations="2" ls_iterations="4" cone="pyramidal"
          solver="Newton" integrator="implicitfast">
    <flag eulerdamp="disable" warmstart="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="0.4 0.005 0.0001"
          solref="0.005 1" solimp="0.95 0.99 0.0005"/>
  </default>
  <worldbody>
    <body name="hole" mocap="true">
      <geom name="wall_px" type="box" size="0.01475 0.04 0.0125" pos="0.02325 0 -0.0125"/>
      <geom name="wall_nx" type="box" size="0.01475 0.04 0.0125" pos="-0.02325 0 -0.0125"/>
      <geom name="wall_py" type="box" size="0.0085 0.01475 0.0125" pos="0 0.02325 -0.0125"/>
      <geom name="wall_ny" type="box" size="0.0085 0.01475 0.0125" pos="0 -0.02325 -0.0125"/>
      <geom name="bottom" type="plane" size="0.04 0.04 0.01" pos="0 0 -0.025"/>
    </body>
    <body name="peg" pos="0 0 0.1">
      <freejoint name="peg"/>
      <inertial pos="0 0 0" mass="1.0" diaginertia="0.004 0.004 0.004"/>
      <geom name="peg" type="box" size="0.008 0.008 0.025"/>
    </body>
  </worldbody>
  <contact>
    <pair geom1="peg" geom2="wall_px"/>
    <pair geom1="peg" geom2="wall_nx"/>
    <pair geom1="peg" geom2="wall_py"/>
    <pair geom1="peg" geom2="wall_ny"/>
    <pair geom1="peg" geom2="bottom"/>
  </contact>
</mujoco>
"""

USER_MODULE = '''
"""The user's task: a smaller square peg, its XML beside this file."""

import dataclasses
import pathlib

import envs
from envs.insertion import InsertionConfig, InsertionEnv, WaypointExpert


@dataclasses.dataclass(frozen=True)
class UserPegConfig(InsertionConfig):
    success_tolerance: float = 0.004


def default_config() -> UserPegConfig:
    return UserPegConfig()


class UserPeg(InsertionEnv):
    xml = "user_peg.xml"
    assets = pathlib.Path(__file__).parent
    part = "peg"
    goal_height = 0.0  # peg bottom (25 mm below its centre) on the hole's bottom
    yaw_symmetry = 4

    def __init__(self, config: UserPegConfig | None = None):
        super().__init__(config or default_config())


@dataclasses.dataclass(frozen=True)
class UserPegExpert(WaypointExpert):
    descent_time: tuple[float, float] = (0.7, 0.9)


envs.register("user_peg", UserPeg, default_config, UserPegExpert)
'''

TINY = [
    "--num-envs",
    "16",
    "--num-minibatches",
    "2",
    "--unroll-length",
    "4",
    "--num-timesteps",
    "64",
    "--num-evals",
    "1",
    "--eval-episodes",
    "4",
    "--episode-length",
    "10",
]


def _train_py(args, cwd):
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )


def test_a_task_from_a_module_in_the_working_directory_trains_and_evaluates(tmp_path, monkeypatch, capsys):
    (tmp_path / "user_peg.xml").write_text(USER_XML)
    (tmp_path / "user_peg_task.py").write_text(USER_MODULE)
    p = _train_py(["--import", "user_peg_task", "--env", "user_peg", *TINY, "--out", "run"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    run = tmp_path / "run"
    # The module is recorded where the run and its policy are found again.
    assert json.loads((run / "config.json").read_text())["imports"] == ["user_peg_task"]
    policy = json.loads((run / "policy" / "policy.json").read_text())
    assert policy["config"]["imports"] == ["user_peg_task"] and policy["config"]["env"] == "user_peg"

    p = _train_py(["eval", "--checkpoint", "run", "--episodes", "4"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    result = json.loads((run / "policy" / "eval.json").read_text())
    assert result["env"] == "user_peg" and result["episodes"] == 4

    # From a directory without the module, the policy names it in one line.
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.setattr(sys, "path", list(sys.path))
    assert cli.main(["eval", "--checkpoint", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert "user_peg_task: cannot import it (ModuleNotFoundError" in err and len(err.splitlines()) == 1


def test_an_unimportable_module_exits_2_with_one_line(monkeypatch, capsys):
    monkeypatch.setattr(sys, "path", list(sys.path))
    assert cli.main(["--import", "no_such_user_tasks", "--env", "user_peg"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --import no_such_user_tasks: cannot import it (ModuleNotFoundError: No module")
    assert len(err.splitlines()) == 1


def test_a_task_without_an_expert_asks_for_a_demonstration(monkeypatch, capsys):
    from envs import peg_insertion as p

    monkeypatch.setattr(envs, "_REGISTRY", dict(envs._REGISTRY))
    envs.register("no_expert_peg", p.PegInsertion, p.default_config, None)
    assert cli.main(["--env", "no_expert_peg"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no_expert_peg has no scripted expert to record demonstrations from; give a demonstration with --demo" in err


def _installed(monkeypatch, *entry_points):
    """As if installed packages declared `entry_points` (name, value) in the group rlfd.envs, not yet loaded."""
    eps = [importlib.metadata.EntryPoint(name, value, envs.ENTRY_POINT_GROUP) for name, value in entry_points]
    monkeypatch.setattr(
        importlib.metadata, "entry_points", lambda group=None: eps if group == envs.ENTRY_POINT_GROUP else []
    )
    monkeypatch.setattr(envs, "_entry_points_loaded", False)


def test_entry_points_are_loaded_once_when_a_name_is_looked_up_and_a_broken_one_is_named(tmp_path, monkeypatch, capsys):
    (tmp_path / "user_ep_tasks.py").write_text(
        "import envs\n"
        "from envs import peg_insertion as p\n"
        "calls = []\n"
        "def register():\n"
        "    calls.append(1)\n"
        "    envs.register('ep_peg', p.PegInsertion, p.default_config, p.PegInsertionExpert)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(envs, "_REGISTRY", dict(envs._REGISTRY))
    _installed(monkeypatch, ("ep_peg", "user_ep_tasks:register"))
    assert envs.action_kind("ep_peg") == "target_pose"  # an unknown name loads the group
    assert "ep_peg" in envs.names() and "peg_insertion" in envs.names()
    assert sys.modules["user_ep_tasks"].calls == [1]  # once

    _installed(monkeypatch, ("bad_peg", "no_such_plugin.tasks:register"))
    with pytest.raises(envs.EntryPointError, match=r"entry point bad_peg = 'no_such_plugin.tasks:register' \(group"):
        envs.names()
    assert cli.main(["--env", "peg_insertion"]) == 2
    err = capsys.readouterr().err.strip()
    assert "entry point bad_peg" in err and "ModuleNotFoundError" in err and len(err.splitlines()) == 1
