"""The user's side of a finished run: the exported policy, `train.py eval` with a video, TensorBoard
logs, and the errors a user meets (bad demo files, missing GL libraries, malformed assets)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.base import AssetError, load_model
from rlfd import cli
from rlfd.agents.ppo import PPO
from rlfd.checkpoint import Checkpointer
from rlfd.policy import PolicyError, load_policy
from rlfd.priors.demos import DemoError, load_demo

# These read the shared tiny run: one xdist worker runs them all, so it is trained once.
pytestmark = pytest.mark.xdist_group("tiny_run")

ROOT = Path(__file__).resolve().parents[1]


def _evaluator(env, policy):
    """`train.py eval`'s evaluation of an exported policy, written as it is there: one program per
    zero_residual flag, the same compile (JAX's persistent cache) wherever it runs on the same shapes."""
    from rlfd import evaluation

    length = policy.config.episode_length
    return jax.jit(lambda keys, zero: evaluation.evaluate(env, policy.act, keys, length, zero), static_argnums=1)


def test_exported_policy_acts_exactly_as_the_trained_state(tiny_run):
    results = json.loads((tiny_run / "results.json").read_text())
    policy = load_policy(tiny_run)
    assert policy.metadata["seed"] == results["policy"]["seed"]
    env = policy.make_env()
    ppo = PPO(policy.config, env)
    like = jax.eval_shape(jax.vmap(ppo.init), jnp.stack([jax.random.PRNGKey(s) for s in results["seeds"]]))
    state, _ = Checkpointer(tiny_run / "checkpoints").restore(like)
    best = results["seeds"].index(policy.metadata["seed"])
    trained = ppo.make_policy(
        (jax.tree.map(lambda x: x[best], state.normalizer), jax.tree.map(lambda x: x[best], state.params.policy)),
        deterministic=True,
    )
    obs = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(7), 5)).obs
    expected, _ = trained(obs, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(policy.act(obs)), np.asarray(expected))
    assert np.any(np.asarray(expected) != 0)  # trained: not the zero residual of initialisation

    # On the seed's own evaluation episodes, the exported policy scores what its run recorded for it, and
    # its prior alone what the run's prior row did.
    # (As a host array: the restored key is committed to its device, which would compile another program.)
    keys = np.asarray(jax.random.split(state.eval_key[best], results["eval_episodes"]))
    evaluate = _evaluator(env, policy)
    residual, prior = jax.device_get(evaluate(keys, False)), jax.device_get(evaluate(keys, True))
    last = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()][-2:][best]
    assert last["seed"] == policy.metadata["seed"] and last["chunk"] == policy.config.num_evals - 1
    assert float(residual["success"]) == policy.metadata["success_rate"] == last["eval_success"]
    for k, v in residual.items():
        np.testing.assert_allclose(float(v), last[f"eval_{k}"], rtol=1e-4, atol=1e-6, err_msg=k)
    assert float(prior["success"]) == results["base_success_rate"][best]


def test_eval_command_evaluates_and_writes_a_video(tiny_run, tmp_path, capsys):
    import imageio.v3 as iio

    video, out = tmp_path / "rollout.mp4", tmp_path / "eval.json"
    args = [
        "eval",
        "--checkpoint",
        str(tiny_run),
        "--episodes",
        "8",
        "--video",
        str(video),
        "--video-episodes",
        "2",
        "--width",
        "160",
        "--height",
        "120",
        "--out",
        str(out),
    ]
    assert cli.main(args) == 0
    printed = capsys.readouterr().out
    r = json.loads(out.read_text())
    se = (r["success_rate"] * (1 - r["success_rate"]) / 8) ** 0.5
    assert r["success_rate_se"] == round(se, 4)
    assert (
        f"success {r['success_rate']:.3f} +- {se:.3f} (standard error; prior alone {r['base_success_rate']:.3f}) "
        f"over 8 episodes" in printed
    )
    assert r["episodes"] == 8 and r["seed"] == 1000  # the default --seed picks the episodes
    assert r["success_rate"] == r["metrics"]["success"] and r["base_success_rate"] == r["base_metrics"]["success"]
    # The numbers are the exported policy's, and its prior's, on the episodes of that seed.
    policy = load_policy(tiny_run)
    evaluate = _evaluator(policy.make_env(), policy)
    keys = jax.random.split(jax.random.PRNGKey(1000), 8)
    residual, prior = jax.device_get(evaluate(keys, False)), jax.device_get(evaluate(keys, True))
    assert r["metrics"] == {k: float(v) for k, v in residual.items()}
    assert r["base_metrics"] == {k: float(v) for k, v in prior.items()}
    frames = iio.imread(video)
    hold = round(0.5 / 0.05)
    assert frames.shape == (2 * (20 + 1 + hold), 120, 160, 3) == (r["video"]["frames"], 120, 160, 3)
    assert np.abs(frames[0].astype(int) - frames[15].astype(int)).mean() > 1.0  # the peg moves
    assert (tmp_path / "rollout.png").stat().st_size > 1000


def test_tensorboard_logs_every_chunk_of_every_seed(tiny_run):
    for seed in (0, 1):
        files = list((tiny_run / "tensorboard" / f"seed_{seed}").glob("events.out.tfevents.*"))
        assert len(files) == 1
        data = files[0].read_bytes()
        assert data.count(b"eval/eval_success") == 3 and data.count(b"ppo/total_loss") == 3


def test_missing_gl_library_names_the_debian_package(tiny_run):
    """OSMesa is not installed on the test machine; if it is, this test checks nothing and is skipped."""
    try:
        import ctypes.util

        if ctypes.util.find_library("OSMesa"):
            pytest.skip("libOSMesa is installed here")
    except Exception:
        pass
    p = subprocess.run(
        [sys.executable, "train.py", "eval", "--checkpoint", str(tiny_run), "--video", "/tmp/never.mp4"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MUJOCO_GL": "osmesa"},
    )
    assert p.returncode == 2, p.stderr[-2000:]
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "MUJOCO_GL=osmesa failed" in last and "libosmesa6" in last
    assert "Traceback" not in p.stderr


def _write_demo(path, **overrides):
    t = np.linspace(0, 2, 41)
    demo = {"times": t, "positions": np.stack([t, t, t], 1) * 0.01, "quaternions": np.tile([1.0, 0, 0, 0], (41, 1))}
    demo.update(overrides)
    np.savez(path, **{k: v for k, v in demo.items() if v is not None})
    return path


def test_demo_files_are_checked_and_named(tmp_path):
    good = load_demo(_write_demo(tmp_path / "good.npz"))
    assert good["positions"].shape == (41, 3)
    cases = [
        (dict(quaternions=None), "lacks ['quaternions']"),
        (dict(positions=np.zeros((41, 2))), "need times (T,), positions (T, 3), quaternions (T, 4)"),
        (dict(times=np.r_[np.linspace(0, 2, 40), [1.0]]), "times must increase strictly (row 40)"),
        (dict(quaternions=np.tile([2.0, 0, 0, 0], (41, 1))), "quaternions must be unit"),
        (dict(positions=np.full((41, 3), np.nan)), "positions holds NaN or Inf"),
    ]
    for i, (override, message) in enumerate(cases):
        path = _write_demo(tmp_path / f"bad{i}.npz", **override)
        with pytest.raises(DemoError, match=None) as e:
            load_demo(path)
        assert message in str(e.value) and str(path) in str(e.value)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    with pytest.raises(DemoError, match="is not an .npz archive"):
        load_demo(garbage)
    text = tmp_path / "demo.txt"
    text.write_text("0.0 0.1 0.2\n")
    with pytest.raises(DemoError, match="is not an .npz archive") as e:
        load_demo(text)
    assert "pickle" not in str(e.value)
    (tmp_path / "x.npz").mkdir()
    with pytest.raises(DemoError, match="x.npz is a directory"):
        load_demo(tmp_path / "x.npz")


def test_malformed_asset_names_the_file(tmp_path):
    bad = tmp_path / "broken.xml"
    bad.write_text("<mujoco><worldbody><geom type='box'/></worldbody>")  # unclosed
    with pytest.raises(AssetError, match=f"malformed XML asset {bad}"):
        load_model(bad)
    with pytest.raises(AssetError, match="XML asset not found"):
        load_model(tmp_path / "missing.xml")


def test_policy_directory_errors(tmp_path):
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(tmp_path / "nope")
    with pytest.raises(PolicyError, match="holds no exported policy"):
        load_policy(tmp_path)


def _copy_policy(tiny_run, tmp_path):
    import shutil

    policy = tmp_path / "policy"
    shutil.copytree(tiny_run / "policy", policy)
    return policy


def _rewrite(policy, name, data: bytes):
    """Replaces one exported file and its checksum, as a deliberate edit (not damage) would."""
    import hashlib

    (policy / name).write_bytes(data)
    sums = json.loads((policy / "checksums.json").read_text())
    sums["sha256"][name] = hashlib.sha256(data).hexdigest()
    (policy / "checksums.json").write_text(json.dumps(sums))


def test_damaged_or_non_finite_weights_are_refused_naming_the_file(tiny_run, tmp_path, capsys):
    """200 bytes overwritten inside params.msgpack: the checksum refuses it (it would evaluate to 0% with a
    NaN weight otherwise); a NaN weight behind a matching checksum is refused by the finite check."""
    import flax.serialization

    policy = _copy_policy(tiny_run, tmp_path)
    params = (policy / "params.msgpack").read_bytes()
    damaged = params[:500] + bytes(200) + params[700:]
    (policy / "params.msgpack").write_bytes(damaged)
    assert cli.main(["eval", "--checkpoint", str(policy)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{policy / 'params.msgpack'} does not match its checksum in checksums.json" in err
    assert len(err.splitlines()) == 1

    tree = flax.serialization.msgpack_restore(params)
    node = tree["policy"]["params"]
    while isinstance(node[sorted(node)[0]], dict):
        node = node[sorted(node)[0]]
    node[sorted(node)[0]] = np.full_like(node[sorted(node)[0]], np.nan)
    _rewrite(policy, "params.msgpack", flax.serialization.msgpack_serialize(tree))
    with pytest.raises(PolicyError, match="parameter array\\(s\\) hold NaN or Inf"):
        load_policy(policy)

    (policy / "checksums.json").unlink()
    with pytest.raises(PolicyError, match="lacks checksums.json"):
        load_policy(policy)


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("policy.json", b'{"format_version": 1}', "lacks ['config', 'observation_size', 'action_size']"),
        ("policy.json", b"[]", "holds a list, not the record an export writes"),
        ("policy.json", b"{", "is not valid JSON"),
        ("params.msgpack", b"\x05", "params.msgpack is unreadable or does not match policy.json"),
    ],
)
def test_malformed_exports_give_one_line(tiny_run, tmp_path, capsys, name, content, message):
    policy = _copy_policy(tiny_run, tmp_path)
    _rewrite(policy, name, content)
    assert cli.main(["eval", "--checkpoint", str(policy)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_a_policy_of_an_unknown_task_or_a_bad_env_config_is_named(tiny_run, tmp_path, capsys):
    policy = _copy_policy(tiny_run, tmp_path)
    meta = json.loads((policy / "policy.json").read_text())
    meta["config"]["env"] = "peg_insertion_v9"
    _rewrite(policy, "policy.json", json.dumps(meta).encode())
    assert cli.main(["eval", "--checkpoint", str(policy)]) == 2
    assert "trained on task 'peg_insertion_v9', which is not registered here" in capsys.readouterr().err
    assert cli.main(["eval", "--checkpoint", str(tiny_run), "--env-config", "estimate_xy_errr=0.004"]) == 2
    assert "--env-config estimate_xy_errr: peg_insertion has no such setting" in capsys.readouterr().err


def test_eval_from_a_checkpoint_of_any_seed_and_chunk(tiny_run, tmp_path, capsys):
    """The newest checkpoint of the exported seed is the exported policy: both evaluate alike on the same
    episodes; another seed and an earlier chunk evaluate too, and a chunk not kept is named."""
    exported = json.loads((tiny_run / "policy" / "policy.json").read_text())["seed"]
    flags = ["--episodes", "6", "--seed", "3"]
    assert cli.main(["eval", "--checkpoint", str(tiny_run), *flags, "--out", str(tmp_path / "a.json")]) == 0
    assert (
        cli.main(
            ["eval", "--checkpoint", str(tiny_run), *flags, "--chunk", "3", "--run-seed", str(exported)]
            + ["--out", str(tmp_path / "b.json")]
        )
        == 0
    )
    a, b = (json.loads((tmp_path / f"{n}.json").read_text()) for n in "ab")
    assert b["source"].endswith("checkpoints/3") and b["run_seed"] == exported
    assert a["metrics"] == b["metrics"] and a["success_rate"] == b["success_rate"]
    assert cli.main(["eval", "--checkpoint", str(tiny_run), "--chunk", "1"]) == 2
    assert "--chunk 1: " in capsys.readouterr().err  # a run keeps its last two checkpoints
    assert cli.main(["eval", "--checkpoint", str(tiny_run), "--run-seed", "5"]) == 2
    err = capsys.readouterr().err
    assert "--run-seed 5: " in err and "trained seeds [0, 1]" in err


def test_init_from_starts_ppo_on_another_task_from_an_exported_policy(tiny_run, tiny_args):
    """--init-from: peg's exported policy moved to gear (the same observation layout) starts PPO's state
    with that policy's parameters and normaliser, acting bitwise as the export does on gear's observations;
    the run records where it started from."""
    from rlfd.config import resolve
    from rlfd.experiment import build

    config = resolve(cli.parse_train_config([*tiny_args, "--env", "gear_insertion", "--init-from", str(tiny_run)]))
    experiment = build(config)
    assert experiment.prior_record["init_from"] == str(tiny_run)
    ppo = PPO(config, experiment.env, initial_policy=experiment.initial_policy)
    state = jax.jit(ppo.init)(jax.random.PRNGKey(3))
    obs = jax.vmap(experiment.env.reset)(jax.random.split(jax.random.PRNGKey(7), 5)).obs
    started, _ = ppo.make_policy((state.normalizer, state.params.policy), deterministic=True)(
        obs, jax.random.PRNGKey(0)
    )
    np.testing.assert_array_equal(np.asarray(started), np.asarray(load_policy(tiny_run).act(obs)))
    assert np.any(np.asarray(started) != 0)  # the trained residual, not a fresh one


def test_init_from_refuses_what_it_cannot_start_from(tiny_run, tiny_args, tmp_path, capsys):
    """A missing export, another learner, another layout: exit 2 with both sides named, nothing written."""
    out = tmp_path / "run"
    cases = [
        (["--init-from", str(tmp_path / "none")], f"--init-from {tmp_path / 'none'} does not exist"),
        (
            ["--init-from", str(tiny_run), "--algo", "sac"],
            "starts PPO's policy from an exported one; not with --algo sac",
        ),
        (["--init-from", str(tiny_run), "--policy-hidden", "32", "32"], "hidden layers [256, 256]; this run's"),
        (["--init-from", str(tiny_run), "--env", "box_insertion_2d", "--base", "linear"], "(box_insertion_2d) 19, 6,"),
    ]
    for flags, message in cases:
        assert cli.main([*tiny_args, *flags, "--out", str(out)]) == 2, flags
        assert message in capsys.readouterr().err, flags
        assert not out.exists()


def test_eval_on_another_task_is_zero_shot_transfer(tiny_run, tmp_path, capsys):
    """`train.py eval --env gear_insertion`: peg's residual as it is on gear, over gear's own DMP (fit to
    gear's expert); a task of another layout, or no task, is refused naming it (exit 2)."""
    out = tmp_path / "gear.json"
    assert (
        cli.main(
            ["eval", "--checkpoint", str(tiny_run), "--env", "gear_insertion", "--episodes", "4", "--out", str(out)]
        )
        == 0
    )
    record = json.loads(out.read_text())
    assert (record["env"], record["trained_on"], record["episodes"]) == ("gear_insertion", "peg_insertion", 4)
    assert 0 <= record["success_rate"] <= 1 and 0 <= record["base_success_rate"] <= 1
    assert record["metrics"]["mean_distance"] > 0
    assert cli.main(["eval", "--checkpoint", str(tiny_run), "--env", "friction_finger", "--out", str(out)]) == 2
    assert "--env friction_finger: its observation / action sizes are" in capsys.readouterr().err
    assert cli.main(["eval", "--checkpoint", str(tiny_run), "--env", "gear", "--out", str(out)]) == 2
    assert "--env 'gear' is not a task; valid:" in capsys.readouterr().err
