"""Training spread over devices (rlfd/sharding.py): the mesh rule and its one-line errors; a 4-seed sweep
over 4 simulated CPU devices gives each seed's single-device numbers, and its sharded checkpoint restores
bitwise onto one device; two processes over loopback (jax.distributed) train two seeds on a 2 x 2 mesh.

The multi-device cases run in subprocesses: this process's jax already has its one CPU device."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY

from rlfd import cli

ROOT = Path(__file__).resolve().parents[1]


def _env(local_devices: int) -> dict:
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'tests'}"}
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={local_devices}".strip()
    return env


# ---------------------------------------------------------------------------------------- the rule, the errors
def test_mesh_rule():
    from rlfd.sharding import mesh_shape

    assert mesh_shape(4, 1) == (1, 4)  # one seed: its envs over every device
    assert mesh_shape(4, 2) == (2, 2)
    assert mesh_shape(4, 4) == (4, 1) and mesh_shape(4, 8) == (4, 1)  # a seed (or more) per device
    assert mesh_shape(4, 3) == (1, 4)  # seeds that do not divide: each seed's envs over all
    assert mesh_shape(1, 5) == (1, 1)


def test_device_errors_name_the_value_and_what_is_valid():
    from rlfd.config import ConfigError, TrainConfig
    from rlfd.sharding import validate_devices

    ok = TrainConfig(num_envs=16, num_minibatches=4)
    validate_devices(ok, available=4)
    validate_devices(TrainConfig(num_envs=16, num_minibatches=8, seeds=4), available=4)  # 4 x 1: any batch
    cases = [
        (TrainConfig(devices=8), 4, 1, "--devices 8: only 4 available; valid: 1 to 4, or 0 for all"),
        (TrainConfig(num_envs=6, num_minibatches=1), 4, 1, "--num-envs 6 does not split over the 4 devices"),
        (
            TrainConfig(num_envs=16, num_minibatches=8),
            4,
            1,
            "--num-envs 16 / --num-minibatches 8 = 2 envs per minibatch do not split over the 4 devices",
        ),
        (TrainConfig(devices=2), 4, 2, "--devices 2: with 2 processes a run uses every process's devices"),
    ]
    for config, available, processes, message in cases:
        with pytest.raises(ConfigError, match="^" + message.replace("(", r"\(").replace(")", r"\)")) as e:
            validate_devices(config, available, processes)
        assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--devices", "2"], "error: --devices 2: only 1 available; valid: 1 to 1, or 0 for all"),
        (["--devices", "-1"], "error: --devices -1 must be >= 0 (0: all devices)"),
        (
            ["--num-processes", "2"],
            "error: --coordinator '': with --num-processes 2 give process 0's address as HOST:PORT",
        ),
        (
            ["--num-processes", "2", "--process-id", "2", "--coordinator", "h:1"],
            "error: --process-id 2 / --num-processes 2",
        ),
    ],
)
def test_bad_device_flags_exit_2_with_one_line(args, message, tmp_path, capsys):
    assert cli.main(TINY + args + ["--out", str(tmp_path / "run")]) == cli.EXIT_USER_ERROR
    err = capsys.readouterr().err.strip()
    assert err.startswith(message) and len(err.splitlines()) == 1, err
    assert not (tmp_path / "run").exists()  # stopped before anything ran


# ----------------------------------------------------- a sweep over 4 simulated devices against each seed alone
def _four_device_child(out_path: str, env_name: str) -> None:
    """In a process with 4 CPU devices: init and one PPO update of 4 seeds, one per device, against each
    seed alone on 1 device; and of one seed with its envs over the 4 devices against it on 1 device.
    `env_name` "point_reach" (no physics to compile: seconds) or a registered task (minutes)."""
    import dataclasses

    import jax
    from point_reach import PointReach

    from rlfd import sharding
    from rlfd.agents.ppo import PPO
    from rlfd.config import TrainConfig, resolve
    from rlfd.experiment import build
    from rlfd.training import over_seeds

    assert jax.device_count() == 4
    config = TrainConfig(
        num_envs=16,
        num_minibatches=4,
        unroll_length=10,
        episode_length=20,
        num_timesteps=480,
        num_evals=3,
        eval_episodes=8,
    )
    if env_name == "point_reach":
        env = PointReach()
    else:
        config = dataclasses.replace(config, env=env_name)
    config = resolve(config)
    if env_name != "point_reach":
        env = build(config).env

    def programs(n_devices, n_seeds):
        mesh = sharding.make_mesh(n_devices, n_seeds)
        ppo = PPO(config, env, mesh)
        keys = sharding.put(
            np.stack([np.asarray(jax.random.PRNGKey(s)) for s in range(n_seeds)]), sharding.seed_sharding(mesh)
        )
        # The run's start (init, the prior's evaluation seeding the normaliser) as one program; one
        # function object, so it is traced once.
        init_fn = over_seeds(ppo.start, n_seeds, "seed")
        shardings = sharding.train_state_shardings(jax.eval_shape(init_fn, keys), mesh)
        init = jax.jit(init_fn, out_shardings=shardings)
        update = jax.jit(
            over_seeds(ppo.update, n_seeds, "seed"),
            in_shardings=(shardings,),
            out_shardings=(shardings, sharding.replicated(mesh)),
        )
        return mesh, init, update, keys

    def leaves(tree):
        return [np.asarray(x) for x in jax.tree.leaves(jax.device_get(tree))]

    def bitwise(a, b):
        return all(np.array_equal(x, y) for x, y in zip(leaves(a), leaves(b)))

    def max_rel(a, b):  # largest difference per leaf, relative to the leaf's scale
        return max(
            float(np.max(np.abs(x.astype(np.float64) - y) / (np.max(np.abs(x)) + 1e-12)))
            for x, y in zip(leaves(a), leaves(b))
            if x.size and np.issubdtype(x.dtype, np.floating)
        )

    _, init_1, update_1, _ = programs(1, 1)
    # One seed's envs over the 4 devices (gradients and statistics averaged across them) against 1 device.
    env_mesh, init_env, update_env, env_keys = programs(4, 1)
    (env_next, env_metrics) = update_env(init_env(env_keys))
    (one_next, one_metrics) = update_1(init_1(np.asarray(jax.random.PRNGKey(0))[None]))
    env_sharded = {
        "mesh": dict(env_mesh.shape),
        "obs_sharding": list(env_next.env_state.obs.sharding.spec),
        "params_max_rel": max_rel(one_next.params, env_next.params),
        "env_state_max_rel": max_rel(one_next.env_state, env_next.env_state),
        "metrics": {
            k: [float(np.asarray(one_metrics[k])[0]), float(np.asarray(env_metrics[k])[0])] for k in one_metrics
        },
    }
    mesh, init_sweep, update_sweep, keys = programs(4, 4)
    sweep = init_sweep(keys)
    (sweep_next, sweep_metrics) = update_sweep(sweep)
    seeds = []
    for seed in range(4):
        alone = init_1(np.asarray(jax.random.PRNGKey(seed))[None])
        (alone_next, alone_metrics) = update_1(alone)
        pick = lambda tree: jax.tree.map(lambda x: x[seed : seed + 1], jax.device_get(tree))  # noqa: E731
        seeds.append(
            {
                "init_max_rel": max_rel(alone, pick(sweep)),
                "env_state_bitwise": bitwise(alone_next.env_state, pick(sweep_next.env_state)),
                "params_max_rel": max_rel(alone_next.params, pick(sweep_next.params)),
                "metrics": {
                    k: [float(np.asarray(alone_metrics[k])[0]), float(np.asarray(sweep_metrics[k])[seed])]
                    for k in alone_metrics
                },
            }
        )
    # The sweep's state, saved sharded over the 4 devices, restores bitwise onto one device.
    import tempfile

    from rlfd.checkpoint import Checkpointer

    one = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    with tempfile.TemporaryDirectory() as directory:
        checkpointer = Checkpointer(directory)
        checkpointer.save(1, sweep_next, {"chunk": 0})
        like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=one), sweep_next)
        restored, metadata = checkpointer.restore(like)
        checkpointer.close()
    restore = {
        "bitwise": bitwise(restored, sweep_next),
        "metadata": metadata,
        "one_device": all(len(x.sharding.device_set) == 1 for x in jax.tree.leaves(restored)),
    }
    Path(out_path).write_text(
        json.dumps(
            {
                "mesh": dict(mesh.shape),
                "seeds": seeds,
                "restore": restore,
                "env_sharded": env_sharded,
                "env_state_sharding": list(sweep.env_state.obs.sharding.spec),
            }
        )
    )


@pytest.mark.parametrize(
    "env_name",
    [
        "point_reach",  # the sharding rules on a small pytree, in seconds
        # The same on peg's MJX state (every leaf of mjx.Data split over seeds), 5 minutes of compile on 2
        # cores; peg's envs split over devices stay in the default run (test_two_seeds_over_two_processes).
        pytest.param("peg_insertion", marks=pytest.mark.slow),
    ],
)
def test_four_seeds_over_4_devices_match_each_seed_alone(env_name, tmp_path):
    """... one seed's envs over the 4 devices match that seed on one device up to float sums, and the
    sweep's checkpoint, saved sharded over 4 devices, restores bitwise onto 1."""
    out = tmp_path / "four_devices.json"
    env = _env(4)
    # Both sides compile in the child with the same flags; unoptimised, they compile about a third faster.
    env["XLA_FLAGS"] += " --xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
    child = f"import test_sharding; test_sharding._four_device_child({str(out)!r}, {env_name!r})"
    p = subprocess.run([sys.executable, "-c", child], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["mesh"] == {"seed": 4, "env": 1} and r["env_state_sharding"] == ["seed", "env"]
    for seed in r["seeds"]:
        # The start: equal up to the rounding of the prior's observation means, which a vmapped reduction
        # orders differently (bitwise on peg, 1 ulp of one mean on point_reach); the envs' states bitwise.
        assert seed["init_max_rel"] < 1e-6 and seed["env_state_bitwise"], seed
        assert seed["params_max_rel"] < 1e-3, seed  # vmapped vs unbatched kernels: float rounding only
        for name in ("total_loss", "policy_loss", "v_loss", "entropy_loss", "kl_mean"):
            a, b = seed["metrics"][name]
            assert b == pytest.approx(a, rel=1e-4, abs=1e-9), (name, a, b)
    losses = [s["metrics"]["total_loss"][1] for s in r["seeds"]]
    assert len(set(losses)) == 4  # four different runs
    assert r["restore"] == {"bitwise": True, "metadata": {"chunk": 0}, "one_device": True}
    # One seed's envs split over 4 devices: the unsharded run's numbers up to the order of float sums.
    e = r["env_sharded"]
    assert e["mesh"] == {"seed": 1, "env": 4} and e["obs_sharding"] == ["seed", "env"], e
    # Measured on this 2-core CPU: env states equal (the unroll starts from the same parameters), parameters
    # within 2.2e-5 of their scale, the total loss within 1.7e-5 relative.
    assert e["env_state_max_rel"] < 1e-6 and e["params_max_rel"] < 2e-4, e
    for name in ("total_loss", "policy_loss", "v_loss", "entropy_loss", "kl_mean"):
        a, b = e["metrics"][name]
        assert b == pytest.approx(a, rel=2e-4, abs=1e-8), (name, a, b)


# ----------------------------------------------------------------- two processes over loopback
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rows(path):
    return [json.loads(line) for line in (path / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize(
    "task",
    [
        # The sharding rules and the processes' collectives on a small state, in seconds.
        ["--import", "point_reach_task", "--env", "point_reach"],
        # The same on peg's MJX state: two minutes of compile in each process on 2 cores.
        pytest.param(["--base", "none"], marks=pytest.mark.slow, id="peg_insertion"),
    ],
    ids=lambda task: task[-1] if task[0] == "--import" else None,
)
def test_two_seeds_over_two_processes(task, tmp_path):
    """`train.py --seeds 2 --coordinator 127.0.0.1:PORT --num-processes 2 --process-id I`, 2 CPU devices
    each: the task's state split over a 2 x 2 mesh (seeds x envs) spanning both processes (jax.distributed,
    gloo collectives). Both processes finish with the same numbers and only process 0 writes. (A sharded
    checkpoint restoring onto another device count: test_four_seeds_over_4_devices_match_each_seed_alone.)"""
    out = tmp_path / "two"
    address = f"127.0.0.1:{_free_port()}"
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "train.py",
                *TINY,
                *task,  # peg: no DMP to fit in each process, the sharded MJX state is what this checks
                "--out",
                str(out),
                "--seeds",
                "2",
                "--coordinator",
                address,
                "--num-processes",
                "2",
                "--process-id",
                str(i),
            ],
            cwd=ROOT,
            env=_env(2),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    try:
        outputs = [p.communicate(timeout=1800) for p in procs]  # compiles take minutes on a busy CPU
    finally:
        for p in procs:
            p.kill()
    for p, (_, stderr) in zip(procs, outputs):
        assert p.returncode == 0, stderr[-3000:]
    lines = [stdout.strip().splitlines()[-1] for stdout, _ in outputs]
    strip = lambda line: line.split("; ")[0]  # noqa: E731 (the rest has each process's own timings)
    assert lines[0].startswith("success ") and strip(lines[0]) == strip(lines[1]), lines

    done = json.loads((out / "results.json").read_text())
    assert done["processes"] == 2 and done["devices"] == 4 and done["mesh"] == {"seed": 2, "env": 2}
    rows = _rows(out)
    assert [(r["chunk"], r["seed"]) for r in rows] == [(c, s) for c in range(3) for s in (0, 1)]  # one writer
    assert all(np.isfinite(r["total_loss"]) for r in rows)
    assert (out / "policy" / "params.msgpack").is_file()

    assert (out / "checkpoints" / "3").is_dir()  # saved by both processes, each its own shards
