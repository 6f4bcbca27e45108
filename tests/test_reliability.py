"""A run killed with SIGKILL, or stopped by SIGTERM, resumes to the uninterrupted run's numbers; one
process writes a run; a resumed run keeps its config but may train longer; a NaN loss stops the run naming
the update and keeps the last good checkpoint."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest
from conftest import TINY

from rlfd import cli

# These read the shared tiny run: one xdist worker runs them all, so it is trained once.
pytestmark = pytest.mark.xdist_group("tiny_run")

ROOT = Path(__file__).resolve().parents[1]


def _rows(path):
    return [
        {k: v for k, v in json.loads(line).items() if k != "wall_time_s"}
        for line in (path / "metrics.jsonl").read_text().splitlines()
    ]


def test_kill_9_mid_run_then_resume_gives_the_uninterrupted_numbers(tiny_run, tmp_path):
    """The killed run also fits its prior to the reference run's saved demo.npz: the same prior."""
    out = tmp_path / "killed"
    cmd = [sys.executable, "train.py", *TINY, "--seeds", "2", "--demo", str(tiny_run / "demo.npz"), "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 600
    first = out / "checkpoints" / "1"  # orbax renames a finished checkpoint to its step number
    while not first.is_dir() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]  # killed, not finished
    assert not (out / "results.json").exists()
    assert (out / ".lock").read_text().strip() == str(proc.pid)  # its lock file stays: a stale lock

    assert cli.main(["--resume", str(out)]) == 0
    done = json.loads((out / "results.json").read_text())
    reference = json.loads((tiny_run / "results.json").read_text())
    assert done["resumed_from_chunk"] >= 1
    assert _rows(out) == _rows(tiny_run)  # bitwise: every loss, success and metric of every chunk
    assert done["success_rate"] == reference["success_rate"]
    assert done["base_success_rate"] == reference["base_success_rate"]


def _train_process(args, out):
    cmd = [sys.executable, "train.py", *args, "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'tests'}"}  # --import point_reach_task
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)


def _wait_for(path, proc, timeout=600):
    deadline = time.time() + timeout
    while not path.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)


def test_sigterm_mid_run_checkpoints_says_how_to_resume_and_resumes_to_the_same_numbers(tiny_run, tmp_path):
    """What a cloud scheduler sends before preempting: the chunk in flight finishes and is checkpointed,
    the process says how to continue and exits 143, and --resume trains to the uninterrupted run's numbers."""
    out = tmp_path / "preempted"
    proc = _train_process([*TINY, "--seeds", "2", "--demo", str(tiny_run / "demo.npz")], out)
    _wait_for(out / "checkpoints" / "1", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err[-2000:]
    stopped = (
        f"stopped by SIGTERM after chunk [12] of 3; its checkpoint is kept: "
        f"continue with `python train.py --resume {out}`"
    )
    assert re.search(stopped, err), err[-2000:]
    assert "Traceback" not in err and not (out / "results.json").exists()
    assert cli.main(["--resume", str(out)]) == 0
    assert _rows(out) == _rows(tiny_run)
    assert (
        json.loads((out / "results.json").read_text())["success_rate"]
        == json.loads((tiny_run / "results.json").read_text())["success_rate"]
    )


def test_sigterm_before_the_first_chunk_leaves_no_run_behind(tmp_path):
    out = tmp_path / "early"
    # A task with no physics to compile: the signal arrives while its programs compile (seconds).
    proc = _train_process([*TINY, "--seeds", "2", "--import", "point_reach_task", "--env", "point_reach"], out)
    _wait_for(out / "config.json", proc)  # written just before compiling
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err[-2000:]
    assert "stopped by SIGTERM before the first chunk finished; nothing was trained or kept" in err
    assert not out.exists()  # the directory this launch made is gone: no half-written run


def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys):
    out = tmp_path / "held"
    out.mkdir()
    holder = subprocess.Popen(  # holds the run's lock as a training process does
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
            "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, str(os.getpid()).encode()); print('held', flush=True); "
            "time.sleep(120)",
            str(out / ".lock"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        assert cli.main([*TINY, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert f"--out {out} is being written by another process (pid {holder.pid}" in err, err
        assert len(err.splitlines()) == 1
        assert sorted(p.name for p in out.iterdir()) == [".lock"]  # nothing written
    finally:
        holder.kill()
        holder.wait()


def test_resume_refuses_flags_that_change_the_run(tiny_run, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    before = sorted(p.name for p in run.rglob("*"))
    cases = [
        (
            ["--num-envs", "32", "--seed", "16"],
            "--num-envs 32 (the run has 16); --seed 16 (the run has 0) would change",
        ),
        (["--env", "gear_insertion"], "--env gear_insertion (the run has peg_insertion) would change the run"),
        (["--num-timesteps", "160"], "--num-timesteps 160 with --resume: the run trains 480 env steps per seed"),
    ]
    for args, message in cases:
        assert cli.main(["--resume", str(run), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    assert cli.main(["--resume", ""]) == 2
    assert "--resume '': give the directory of the run to continue" in capsys.readouterr().err
    assert sorted(p.name for p in run.rglob("*")) == before


def test_resume_with_more_timesteps_trains_longer_as_a_longer_run_would(tiny_run, tmp_path):
    """--num-timesteps may grow on --resume: the run trains more chunks of its own size, and every chunk is
    the one a run started with that budget trains (nothing compiled depends on the budget)."""
    import shutil

    run = tmp_path / "longer"
    shutil.copytree(tiny_run, run)
    assert cli.main(["--resume", str(run), "--num-timesteps", "600"]) == 0  # rounded up to whole chunks: 640
    longer = json.loads((run / "results.json").read_text())
    assert longer["config"]["num_timesteps"] == 640 and longer["config"]["num_evals"] == 4
    assert longer["resumed_from_chunk"] == 3 and longer["env_steps"] == 640
    fresh = tmp_path / "fresh"
    args = [*TINY, "--seeds", "2", "--demo", str(tiny_run / "demo.npz"), "--out", str(fresh)]
    args[args.index("--num-timesteps") + 1], args[args.index("--num-evals") + 1] = "640", "4"
    assert cli.main(args) == 0
    assert _rows(run) == _rows(fresh)
    assert longer["success_rate"] == json.loads((fresh / "results.json").read_text())["success_rate"]


def test_a_checkpoint_inside_a_chunk_resumes_to_the_uninterrupted_numbers(tiny_run, tmp_path):
    """--checkpoints-per-eval 2: each chunk's updates run in two parts with a checkpoint after each, so a run
    stopped inside a chunk resumes there (the chunk's first part's metrics come from the checkpoint) and
    ends on the uninterrupted run's numbers."""
    import shutil

    whole = tmp_path / "whole"
    args = [*TINY, "--checkpoints-per-eval", "2", "--seeds", "2", "--demo", str(tiny_run / "demo.npz")]
    assert cli.main([*args, "--out", str(whole)]) == 0
    done = json.loads((whole / "results.json").read_text())
    assert done["config"]["num_timesteps"] == 480 and done["env_steps"] == 960  # rounded up to whole parts
    assert sorted(int(p.name) for p in (whole / "checkpoints").iterdir() if p.name.isdigit()) == [5, 6]
    cut = tmp_path / "cut"
    shutil.copytree(whole, cut)
    shutil.rmtree(cut / "checkpoints" / "6")  # as if stopped after part 1 of chunk 3
    (cut / "results.json").unlink()
    assert cli.main(["--resume", str(cut)]) == 0
    resumed = json.loads((cut / "results.json").read_text())
    assert resumed["resumed_from_chunk"] == 2 and resumed["resumed_from_checkpoint"] == 5
    assert _rows(cut) == _rows(whole)  # bitwise, the resumed chunk's training metrics included
    assert resumed["success_rate"] == done["success_rate"]


def test_the_stop_line_names_the_part_of_a_chunk():
    from rlfd.run_dir import Interrupted

    assert "after part 1 of 2 of chunk 3 (of 3)" in str(Interrupted(signal.SIGTERM, 5, 3, Path("R"), 2))
    assert "after chunk 2 of 3;" in str(Interrupted(signal.SIGINT, 4, 3, Path("R"), 2))
    assert Interrupted(signal.SIGINT, 4, 3, Path("R"), 2).exit_status == 130


def test_nan_loss_stops_naming_the_update_and_keeps_the_last_good_checkpoint(tiny_args, tmp_path, monkeypatch, capsys):
    """Poison the policy's parameters from the 5th update on (of 3 chunks x 3 updates): chunk 0 is good
    and checkpointed, chunk 1 goes NaN at its 2nd update (update 5), and the run stops there."""
    import rlfd.agents.ppo

    class PoisonedPPO(rlfd.agents.ppo.PPO):
        def update(self, state):
            poison = state.env_steps >= 4 * self.config.env_steps_per_update
            params = jax.tree.map(lambda p: jnp.where(poison, jnp.nan, p), state.params)
            return super().update(state.replace(params=params))

    monkeypatch.setattr(rlfd.agents.ppo, "PPO", PoisonedPPO)
    out = tmp_path / "nan"
    args = list(tiny_args)
    args[args.index("--num-timesteps") + 1] = "1440"  # 3 updates per chunk
    code = cli.main(args + ["--out", str(out)])
    err = capsys.readouterr().err
    assert code == cli.EXIT_NAN
    assert "loss became NaN/Inf at update 5 of 9 (chunk 1, seeds [0])" in err, err
    assert f"the last good checkpoint (chunk 1) is kept in {out / 'checkpoints'}" in err
    assert sorted(p.name for p in (out / "checkpoints").iterdir() if p.name.isdigit()) == ["1"]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["chunk"] for r in rows] == [0]  # nothing of the bad chunk was logged
    assert not (out / "results.json").exists()


def test_metrics_log_cut_mid_line_by_a_kill_still_reads(tmp_path):
    from rlfd.results import append_jsonl, read_jsonl

    path = tmp_path / "metrics.jsonl"
    append_jsonl(path, [{"chunk": 0, "x": 1.5}, {"chunk": 1, "x": 2.5}])
    with open(path, "a") as f:
        f.write('{"chunk": 2, "x": 3')  # killed during the write
    assert read_jsonl(path) == [{"chunk": 0, "x": 1.5}, {"chunk": 1, "x": 2.5}]
    path.write_text('{"chunk": 0}\nnot json\n{"chunk": 2}\n')  # damage in the middle is not a kill: say so
    import pytest

    with pytest.raises(ValueError, match="line 2 is not JSON"):
        read_jsonl(path)


def test_a_checkpointer_closed_by_its_with_block_has_finished_its_write(tmp_path):
    from rlfd.checkpoint import Checkpointer

    state = {"w": jnp.arange(4.0), "empty": jnp.zeros((0, 3))}
    with Checkpointer(tmp_path / "checkpoints") as checkpointer:
        checkpointer.save(3, state, {"config": {"seed": 7}})  # asynchronous: the block's exit waits for it
    with Checkpointer(tmp_path / "checkpoints") as reader:
        assert reader.all_steps() == [3]
        assert reader.latest_metadata() == {"config": {"seed": 7}}
        restored, _ = reader.restore(state)
    assert restored["w"].tolist() == [0.0, 1.0, 2.0, 3.0] and restored["empty"].shape == (0, 3)
