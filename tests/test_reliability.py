"""A run killed with SIGKILL resumes to the uninterrupted run's numbers; a NaN loss stops the run
naming the update and keeps the last good checkpoint."""

import json
import os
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

    assert cli.main(["--resume", str(out)]) == 0
    done = json.loads((out / "results.json").read_text())
    reference = json.loads((tiny_run / "results.json").read_text())
    assert done["resumed_from_chunk"] >= 1
    assert _rows(out) == _rows(tiny_run)  # bitwise: every loss, success and metric of every chunk
    assert done["success_rate"] == reference["success_rate"]
    assert done["base_success_rate"] == reference["base_success_rate"]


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
