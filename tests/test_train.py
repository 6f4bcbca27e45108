"""train.py end to end on the real peg task with a tiny budget, its determinism, and its user errors."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import TINY

import envs
from rlfd import cli, training

# These read the shared tiny run: one xdist worker runs them all, so it is trained once.
pytestmark = pytest.mark.xdist_group("tiny_run")

ROOT = Path(__file__).resolve().parents[1]


def test_writes_valid_results(tiny_run):
    r = json.loads((tiny_run / "results.json").read_text())
    for key in [
        "env",
        "config",
        "seeds",
        "success_rate",
        "success_rate_mean",
        "success_rate_std",
        "base_success_rate",
        "env_steps",
        "wall_time_s",
        "compile_time_s",
        "env_steps_per_s",
        "device",
    ]:
        assert key in r, key
    assert r["env"] == "peg_insertion" and r["seeds"] == [0, 1]
    assert r["config"]["env_config"] == ["physics=c"]  # train.py's backend on one CPU device, recorded
    import importlib.metadata

    assert r["versions"]["mujoco"] == importlib.metadata.version("mujoco") and r["versions"]["brax"]
    episodes = r["eval_episodes"]
    assert r["success_rate_se"] == [round((p * (1 - p) / episodes) ** 0.5, 4) for p in r["success_rate"]]
    assert len(r["success_rate"]) == 2 and len(r["base_success_rate"]) == 2
    # The prior's every evaluation metric beside its success: the forces a residual is compared with.
    assert r["base_metrics"]["success"] == r["base_success_rate"]
    assert {"mean_contact_force", "peak_contact_force", "return"} <= set(r["base_metrics"])
    assert all(len(v) == 2 for v in r["base_metrics"].values())
    assert r["config"]["num_envs"] == 16
    assert json.loads((tiny_run / "config.json").read_text()) == r["config"]  # written before training began
    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 6 and {row["seed"] for row in rows} == {0, 1}
    assert rows[0]["total_loss"] != rows[1]["total_loss"]  # the two seeds are different runs
    # (The same seed gives the same numbers: the kill-and-resume test in test_reliability.py reruns this
    # run from scratch in another process and must end bitwise on these rows.)
    assert (tiny_run / "learning_curve.png").stat().st_size > 10_000
    assert any((tiny_run / "checkpoints").iterdir())


def test_reported_numbers_agree_with_each_other_and_the_metrics(tiny_run):
    """results.json's success is the last evaluation in metrics.jsonl, a count of the evaluation episodes;
    its summaries, steps and rates follow from its own fields; the exported policy is the best seed's."""
    r = json.loads((tiny_run / "results.json").read_text())
    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    episodes, chunks = r["eval_episodes"], r["config"]["num_evals"]
    assert episodes == 8 and chunks == 3
    last = {row["seed"]: row for row in rows if row["chunk"] == chunks - 1}
    assert r["success_rate"] == [last[s]["eval_success"] for s in r["seeds"]]
    assert r["success_rate_mean"] == pytest.approx(sum(r["success_rate"]) / 2)
    assert r["success_rate_std"] == pytest.approx(abs(r["success_rate"][0] - r["success_rate"][1]) / 2)
    # Every evaluation's success rate is a whole number of its episodes.
    for rate in r["success_rate"] + r["base_success_rate"] + [row["eval_success"] for row in rows]:
        assert rate * episodes == pytest.approx(round(rate * episodes), abs=1e-6), rate
    # Each chunk adds the same env steps, up to the run's total; the rates divide what was trained by the time.
    assert [row["env_steps"] for row in rows] == [r["env_steps"] * (row["chunk"] + 1) // chunks for row in rows]
    assert r["env_steps"] == 480 and r["env_steps_total"] == 480 * 2
    assert r["env_steps_per_s"] == pytest.approx(r["env_steps_total"] / r["train_time_s"], rel=0.01)
    assert r["physics_steps_per_s"] == pytest.approx(20 * r["env_steps_per_s"], rel=1e-3)  # peg: 20 substeps
    # The wall time holds the compile and the training; the compile holds its programs' lowering and compile.
    assert r["wall_time_s"] >= r["compile_time_s"] + r["train_time_s"]
    assert r["compile_time_s"] >= r["compile_timings"]["total_s"] - 0.01
    policy = json.loads((tiny_run / "policy" / "policy.json").read_text())
    best = max(range(2), key=lambda j: (r["success_rate"][j], -j))  # ties: the first
    assert r["policy"]["seed"] == policy["seed"] == r["seeds"][best]
    assert policy["success_rate"] == r["success_rate"][best] and policy["eval_episodes"] == episodes


@pytest.mark.parametrize(
    "args, message",
    [
        (["--env", "pegg"], "--env 'pegg' is not a task; valid: "),
        (["--env", "lrot", "--base", "mlp"], "use --strategy refined together with --base mlp"),
        (
            ["--env", "lrot", "--base", "pid"],
            "invalid choice 'pid' for argument '--base'. Expected one of ('', 'none', 'linear', 'dmp', 'msvf', 'mlp')",
        ),
        (
            ["--base", "msvf"],
            "--base 'msvf' is not a base policy for peg_insertion (target_pose actions); valid: none, dmp",
        ),
        (
            ["--env", "lrot", "--strategy", "stacked"],
            "invalid choice 'stacked' for argument '--strategy'. Expected one of ('additive', 'combined', 'refined')",
        ),
        (
            ["--algo", "a2c"],
            "invalid choice 'a2c' for argument '--algo'. Expected one of ('ppo', 'sac', 'dqn', 'dpgfd')",
        ),
        (["--algo", "dqn"], "--algo dqn: peg_insertion takes continuous actions here, and DQN picks one of a discrete"),
        (
            ["--env", "friction_finger", "--env-config", "observation=goal_conditioned", "goal=pose"],
            "goal 'pose': the goal-conditioned observation (hindsight relabelling) takes position goals",
        ),
        (
            ["--algo", "sac", "--env", "box_insertion_2d", "--base", "mlp", "--strategy", "refined"],
            "--algo sac with --strategy refined (PPO fine-tunes the cloned MLP): SAC trains a continuous residual",
        ),
        (["--algo", "sac", "--tau", "0"], "--tau 0.0 must be in (0, 1]"),
        (["--algo", "sac", "--replay-size", "0"], "--replay-size 0 must be a positive integer"),
        (["--env", "lrot", "--env-config", "horizon"], "--env-config 'horizon': write NAME=VALUE"),
        (
            ["--env-config", "physics=gpu", "--out", "/tmp/rlfd-test-bad-physics"],
            "--env-config: physics 'gpu': must be one of 'mjx', 'c'",
        ),
        # --env-config values each task's config refuses (envs.validate_config), named with what is valid.
        (["--env-config", "start_height="], "--env-config start_height=: expected 2 comma-separated values, got 0"),
        (["--env-config", "start_height=0.1"], "e.g. start_height=0.07,0.11"),
        (["--env-config", "start_height=0.2,0.1"], "start_height (0.2, 0.1): the low end must not be above the high"),
        (["--env-config", "n_substeps=0"], "--env-config: n_substeps 0: must be > 0 (default 20)"),
        (["--env-config", "stiffness_pos=-400"], "--env-config: stiffness_pos -400: must be > 0"),
        (["--env-config", "damping_ratio=nan"], "--env-config: damping_ratio nan: must be finite"),
        (["--env", "gear_insertion", "--env-config", "start_height=0.005,0.1"], "the low end must be at least 0.008"),
        (["--env", "rj45_insertion", "--env-config", "hole_yaw_range=4"], "hole_yaw_range 4: must be in [0, 3.14159]"),
        (["--env", "box_insertion_2d", "--base", "linear", "--env-config", "horizon=-1"], "horizon -1: must be > 0"),
        (["--env", "box_insertion_2d", "--env-config", "w_pos=1,1"], "w_pos=1,1: expected 3 comma-separated values"),
        (["--env", "box_insertion_2d", "--env-config", "w_rot=1,-1,1"], "w_rot (1, -1, 1): must be >= 0"),
        (["--env", "cube_insertion_3d", "--env-config", "funnel_alpha=0"], "funnel_alpha 0: must be > 0"),
        (["--env", "cube_insertion_3d", "--env-config", "start_height=0.03,0.1"], "low end must be at least 0.034641"),
        (["--env", "lrot", "--env-config", "start_tilt_range=2"], "start_tilt_range 2: must be in [0, 1.5708]"),
        (["--env", "lrot", "--env-config", "insert_height_margin=0.02"], "insert_height_margin 0.02: must be in [0"),
        (["--env", "lrot", "--env-config", "absorbing_reward=-3"], "absorbing_reward -3: must be >= 0"),
        (["--env", "friction_finger", "--env-config", "goal=orientation"], "goal 'orientation': must be one of"),
        (
            ["--env", "friction_finger", "--env-config", "mu_low=0.05,2"],
            "mu_low (0.05, 2): both ends must be in [0, 1]",
        ),
        (["--env", "friction_finger", "--env-config", "horizon=200"], "failure_reward -100: must be at most -horizon"),
        (["--env", "friction_finger", "--env-config", "joint_range=0,3"], "joint_range (0, 3): both ends must be in"),
        (["--env", "lrot", "--dense-reward"], "--dense-reward: lrot has one reward, already dense"),
        (
            ["--corrections", "rotation"],
            "invalid choice 'rotation' for argument '--corrections'. Expected one of ('translation', 'full_pose')",
        ),
        (
            ["--normalizer-start", "zero"],
            "invalid choice 'zero' for argument '--normalizer-start'. Expected one of ('prior', 'empty')",
        ),
        (["--env", "lrot", "--corrections", "translation"], "--corrections translation: only the pose tasks"),
        (["--env", "box_insertion_2d", "--demo-duration", "1.0"], "--demo-duration 1.0: only a pose task's DMP"),
        (["--num-envs", "99999999999999999999"], "--num-envs 99999999999999999999 is too large: at most 1,048,576"),
        (["--seeds", "100000"], "--seeds 100000 is too large: at most 1,024"),
        (["--num-envs", "1048576", "--seeds", "8"], "envs is more than one run fits"),
        (["--num-envs", "100", "--num-minibatches", "8"], "--num-envs 100 must be divisible by --num-minibatches 8"),
        (["--num-envs", "0"], "--num-envs 0 must be a positive integer"),
        (["--learning-rate", "-1"], "--learning-rate -1.0 must be in (0.0, 1.0]"),
        (["--num-timesteps", "10"], "--num-timesteps 10 is below one update per evaluation"),
        (["--resume", "/nonexistent/run"], "--resume /nonexistent/run: no checkpoints/ with a saved chunk in it"),
        (["--reward-scaling", "nan"], "--reward-scaling nan must be a finite number"),
        (["--num-envs", "abc"], "Error parsing --num-envs: invalid literal for int() with base 10: 'abc'"),
        (["--num-evals"], "Missing value for argument '--num-evals'"),
        (["--fooo", "3"], "Unrecognized options: --fooo"),
        (["--resume", ""], "--resume '': give the directory of the run to continue"),
        (["--out", "/proc/version"], "--out /proc/version is a file, not a directory"),
        (["--out", "/proc/version/x"], "--out /proc/version/x: /proc/version is a file, so nothing can be created"),
        (["--demo", "/nonexistent/demo.npz"], "demo file /nonexistent/demo.npz does not exist"),
        (["--base", "none", "--demo", "d.npz"], "--demo d.npz is only used by --base dmp"),
        (["eval"], "Missing from train.py eval: --checkpoint STR"),
        (["eval", "--checkpoint", "/nonexistent/run"], "--checkpoint /nonexistent/run does not exist"),
        (["eval", "--checkpoint", ".", "--video", "out.avi"], "--video out.avi: the file must end in .mp4 or .gif"),
        (["eval", "--checkpoint", ".", "--episodes", "0"], "--episodes 0 must be a positive integer"),
        (["irl", "--cost", "foo"], "invalid choice 'foo' for argument '--cost'"),
        (["irl", "--starts", "2"], "--starts 2: give 0 (the demonstration's), 1 (unseen) or both"),
        (["irl", "--outer-steps", "0"], "--outer-steps 0 must be a positive integer"),
        (["irl", "--video", "out.avi"], "--video out.avi: the file must end in .mp4 or .gif"),
        (["irl", "--env-config", "horizon=0"], "--env-config: horizon 0: must be > 0"),
        (["irl", "--out", "/proc/version"], "--out /proc/version is a file, not a directory"),
    ],
)
def test_bad_flags_exit_2_with_one_line(args, message, capsys):
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_every_task_default_config_validates_and_make_refuses_a_bad_one():
    """The registered tasks' defaults pass their own rules; the library refuses what the CLI does."""
    for name in envs.names():
        envs.validate_config(envs.default_config(name))
    with pytest.raises(ValueError, match=r"start_height \(0.2, 0.1\): the low end must not be above"):
        envs.make("peg_insertion", start_height=(0.2, 0.1))
    with pytest.raises(ValueError, match=r"start_height \(\): must be a tuple of 2 numbers"):
        envs.make("lrot", start_height=())
    with pytest.raises(ValueError, match="n_substeps 2.5: must be an integer"):
        envs.make("friction_finger", n_substeps=2.5)


def test_bad_flag_from_the_shell_exits_2_before_compiling(tmp_path):
    p = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "--env", "nope"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert "error: --env 'nope' is not a task" in p.stderr and "Traceback" not in p.stderr


def _rows(path):
    return [json.loads(line) for line in (path / "metrics.jsonl").read_text().splitlines()]


def test_resume_past_a_damaged_last_checkpoint_gives_the_same_numbers(tiny_run, tmp_path, capsys):
    """A run whose newest checkpoint (chunk 3) is damaged, as a kill during its write could leave it,
    resumes from the one before, says so, and trains to the uninterrupted run's numbers."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    for f in (run / "checkpoints" / "3").rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    (run / "results.json").unlink()
    capsys.readouterr()
    assert cli.main(["--resume", str(run)]) == 0
    err = capsys.readouterr().err
    assert "checkpoint 3" in err and "unreadable" in err
    assert len(_rows(run)) == len(_rows(tiny_run)) == 6
    assert _rows(run) == [{**r, "wall_time_s": a["wall_time_s"]} for r, a in zip(_rows(tiny_run), _rows(run))]
    done = json.loads((run / "results.json").read_text())
    assert done["success_rate"] == json.loads((tiny_run / "results.json").read_text())["success_rate"]
    assert done["resumed_from_chunk"] == 2


def test_a_bad_flag_is_named_even_where_the_default_out_holds_a_run(tmp_path, capsys):
    """A user whose last `python train.py` left runs/latest sees the bad flag's own error, not the guard's."""
    (tmp_path / "runs" / "latest" / "checkpoints").mkdir(parents=True)
    assert cli.main(["--num-envs", "100"]) == 2
    err = capsys.readouterr().err
    assert "--num-envs 100 must be divisible by --num-minibatches 8" in err and "already holds a run" not in err


def test_refuses_to_overwrite_a_run(tiny_run, capsys):
    assert cli.main(TINY + ["--out", str(tiny_run)]) == 2
    assert "already holds a run; continue it with --resume" in capsys.readouterr().err


def test_programs_compiled_in_parallel_threads_train_the_same_numbers(tiny_run, tmp_path, monkeypatch):
    """On an accelerator train.py compiles its three programs in parallel threads, each with its XLA
    options (here --fast-compile's GPU options, which a CPU compile ignores); they are the same programs,
    so the run trains to the sequentially compiled run's numbers."""
    import functools

    options = training.program_compiler_options("gpu", fast_compile=True)
    monkeypatch.setattr(
        training,
        "compile_programs",
        functools.partial(training.compile_programs, threads=True, compiler_options=options),
    )
    out = tmp_path / "threads"
    assert cli.main(TINY + ["--out", str(out), "--seeds", "2", "--tensorboard"]) == 0
    r = json.loads((out / "results.json").read_text())
    assert r["compile_threads"] is True and r["compiler_options"] == options
    assert json.loads((tiny_run / "results.json").read_text())["compile_threads"] is False  # this CPU's default
    assert _rows(out) == [{**a, "wall_time_s": b["wall_time_s"]} for a, b in zip(_rows(tiny_run), _rows(out))]


def test_xla_options_per_program_by_backend_and_a_bad_program_name_is_refused():
    """On a GPU the evaluation and init compile without autotuning and Triton GEMMs, the updates with XLA's
    defaults (their speed is the training throughput) unless --fast-compile; a CPU gets none."""
    assert training.program_compiler_options("cpu", fast_compile=True) == {}
    default = training.program_compiler_options("gpu", fast_compile=False)
    assert "train_updates" not in default and default["evaluate"]["xla_gpu_autotune_level"] == 0
    fast = training.program_compiler_options("gpu", fast_compile=True)
    assert set(fast) == set(training.PROGRAMS) and fast["train_updates"]["xla_gpu_enable_triton_gemm"] is False
    with pytest.raises(ValueError, match=r"\['evalute'\]: no such program; valid: \['train_updates'"):
        training.compile_programs(None, 1, None, None, compiler_options={"evalute": {}})


def test_gpu_extras_resolve_and_the_constraints_fit_the_bounds():
    """`pip install -e '.[cuda12]'` names an extra JAX provides (a metadata check: CI has no GPU), and
    constraints.txt pins versions inside pyproject's bounds, mujoco and mujoco-mjx of one release."""
    import importlib.metadata
    import tomllib

    from packaging.requirements import Requirement

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    jax_extras = set(importlib.metadata.metadata("jax").get_all("Provides-Extra"))
    for extra in ("cuda12", "cuda13"):
        (req,) = [Requirement(r) for r in project["optional-dependencies"][extra]]
        assert req.name == "jax" and req.extras == {extra} and extra in jax_extras
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            req = Requirement(line)
            pins[req.name] = next(iter(req.specifier)).version
    for dep in map(Requirement, project["dependencies"]):
        if dep.name in pins:
            assert dep.specifier.contains(pins[dep.name]), (dep, pins[dep.name])
    assert pins["mujoco"] == pins["mujoco-mjx"]
    assert {"jax", "mujoco", "mujoco-mjx", "brax", "tyro"} <= set(pins)


def test_config_file_starts_a_new_run_from_a_saved_config_with_flags_overriding(tiny_run, tmp_path, capsys):
    saved = json.loads((tiny_run / "config.json").read_text())
    config = cli.parse_train_config(["--config", str(tiny_run / "results.json"), "--num-evals", "1", "--seed", "7"])
    assert config.num_envs == saved["num_envs"] == 16 and config.episode_length == saved["episode_length"] == 20
    assert config.num_evals == 1 and config.seed == 7
    assert config.out == "runs/latest" and config.resume == ""  # never the saved run's directory
    (tmp_path / "bad.json").write_text(json.dumps({**saved, "num_envz": 3}))
    assert cli.main(["--config", str(tmp_path / "bad.json")]) == 2
    assert "--config " + str(tmp_path / "bad.json") + ": unknown settings ['num_envz']" in capsys.readouterr().err
    assert cli.main(["--config", str(tmp_path / "missing.json")]) == 2
    assert "not a readable JSON file" in capsys.readouterr().err


def test_wandb_offline_logs_every_seed_of_every_chunk(tmp_path):
    """The W&B logger in offline mode (no account, no network): the run's config and each seed's metrics
    land in OUT/wandb/, and a resumed run continues the same W&B run."""
    from rlfd.config import TrainConfig, resolve
    from rlfd.results import WandbLogger

    config = resolve(TrainConfig(wandb_project="rlfd-test", wandb_mode="offline", seeds=2))
    rows = [
        {"seed": s, "chunk": c, "env_steps": 100 * (c + 1), "eval_success": 0.1 * c + s, "total_loss": 1.0}
        for c in range(2)
        for s in (0, 1)
    ]
    logger = WandbLogger(config, tmp_path, "peg test")
    for c in range(2):
        logger.log([r for r in rows if r["chunk"] == c])
    logger.finish({"success_rate_mean": 0.5})
    logger.finish()  # a second finish does nothing
    run_id = (tmp_path / "wandb" / "run_id").read_text()
    (log,) = list((tmp_path / "wandb").glob(f"offline-run-*-{run_id}/run-{run_id}.wandb"))
    keys = (b"seed_0/eval/eval_success", b"seed_1/ppo/total_loss", b"num_envs", b"success_rate_mean")
    import time

    deadline = time.time() + 60  # W&B's service process may still be writing its log after finish()
    while not all(k in log.read_bytes() for k in keys) and time.time() < deadline:
        time.sleep(0.2)
    data = log.read_bytes()
    for key in keys:
        assert key in data, key
    WandbLogger(config, tmp_path, "peg test").finish()
    assert (tmp_path / "wandb" / "run_id").read_text() == run_id  # resumed: the same run


def test_the_default_physics_is_c_on_one_cpu_device_and_mjx_elsewhere():
    from rlfd.config import TrainConfig, with_default_physics

    peg = TrainConfig()
    assert with_default_physics(peg, "cpu", 1).env_config == ("physics=c",)
    assert with_default_physics(peg, "cpu", 2).env_config == ("physics=mjx",)  # one host callback per batch
    assert with_default_physics(peg, "gpu", 1).env_config == ("physics=mjx",)
    chosen = TrainConfig(env_config=("physics=mjx", "n_substeps=10"))
    assert with_default_physics(chosen, "cpu", 1) == chosen  # the user's choice stands
    lrot = TrainConfig(env="lrot")
    assert with_default_physics(lrot, "cpu", 1) == lrot  # a task without a C backend


def test_every_flag_has_help_and_every_choice_flag_lists_its_choices(capsys):
    """train.py --help is the flag reference: each TrainConfig field has its docstring, and the fields with a
    fixed set of values show them (each task's own bases are a subset of --base's)."""
    import ast
    import inspect
    import typing

    from rlfd import config as config_lib

    body = ast.parse(inspect.getsource(config_lib.TrainConfig)).body[0].body
    fields = {node.target.id: i for i, node in enumerate(body) if isinstance(node, ast.AnnAssign)}
    undocumented = [
        name
        for name, i in fields.items()
        if not (i + 1 < len(body) and isinstance(body[i + 1], ast.Expr) and isinstance(body[i + 1].value.value, str))
    ]
    assert not undocumented
    assert {b for bases in config_lib.BASES.values() for b in bases} <= set(typing.get_args(config_lib.Base))
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--help"])
    assert exit_.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    for choices in ("{,none,linear,dmp,msvf,mlp}", "{additive,combined,refined}", "{translation,full_pose}"):
        assert choices in out
