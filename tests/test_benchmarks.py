"""Smoke test: every benchmark in benchmarks/ runs end to end at a tiny size in a subprocess and writes
its JSON and PNG. The numbers' values are noise on a loaded 2-core CPU, so they are not compared with
targets; each record must hold what its plot and report read, its derived numbers must follow from its
own fields, and its times must fit in the run's."""

import json
import os
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY_TRAIN = ["--num-envs", "8", "--num-minibatches", "2", "--unroll-length", "4", "--episode-length", "8"]

CASES = {
    # raw only: the env and train columns build the run's prior (an expert rollout to compile), too slow here.
    "scaling": (
        ["--env", "lrot", "--columns", "raw", "--num-envs", "4", "--control-steps", "1", "--repeats", "1"],
        "scaling_lrot_num_envs",
    ),
    "cpu_physics": (
        [
            "--num-envs",
            "4",
            "--physics-steps",
            "4",
            "--control-steps",
            "1",
            "--rounds",
            "1",
            "--no-env-step",
            "--no-why",
        ],
        "cpu_physics",
    ),
    "profile_iteration": (["--num-envs", "4", "--physics", "c", "--rounds", "1"], "profile_iteration"),
    "compile_time": (["--num-envs", "4", "--physics", "c", "--no-pieces"], "compile_time"),
    # The C backend keeps the compiles small; the sweep part reuses run_ours / run_brax and is left out.
    "brax_driver": (
        [
            "--part",
            "single",
            *TINY_TRAIN,
            "--num-timesteps",
            "64",
            "--num-evals",
            "2",
            "--eval-episodes",
            "4",
            "--physics",
            "c",
        ],
        "brax_driver_single",
    ),
    "brax_sac_driver": (
        ["--num-envs", "4", "--grad-updates-per-step", "1", "--num-timesteps", "640", "--num-evals", "2"]
        + ["--eval-episodes", "4", "--replay-size", "1024", "--batch-size", "16"],
        "brax_sac_driver",
    ),
    "residual_ceiling": (["--episodes", "8", "--policies", "prior", "oracle", "exploration"], "residual_ceiling"),
    "arm_throughput": (["--num-envs", "1", "--control-steps", "1", "--rounds", "1"], "arm_throughput"),
}


# These each compile a whole training loop (brax_driver two: Brax's and ours) only to time it, or
# (residual_ceiling) the prior's expert rollout and fit, or (arm_throughput) the arm's MJX step, minutes on
# XLA's CPU backend: `pytest -m slow` runs them.
SLOW = {"compile_time", "profile_iteration", "brax_driver", "brax_sac_driver", "residual_ceiling", "arm_throughput"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in CASES])
def test_benchmark_runs_and_writes_outputs(name, tmp_path):
    args, stem = CASES[name]
    cmd = [sys.executable, str(ROOT / "benchmarks" / f"{name}.py"), *args, "--out", str(tmp_path)]
    started = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=dict(os.environ))
    wall = time.perf_counter() - started
    assert p.returncode == 0, p.stderr[-3000:]
    record = json.loads((tmp_path / f"{stem}.json").read_text())
    assert (tmp_path / f"{stem}.png").stat().st_size > 0
    assert record["machine"]["device"]
    # The numbers are noise on a loaded CPU, but they must agree with each other and with the run.
    if name == "scaling":
        _check_scaling(record, wall)
    if name == "cpu_physics":
        _check_cpu_physics(record, wall)
    if name == "brax_driver":
        _check_brax_driver(record["single"], record["args"], wall)
    if name == "arm_throughput":
        (row,) = record["rows"]
        p = row["physics_steps_per_s"]
        assert row["env_steps_per_s"]["arm"] * record["substeps"]["arm"] == pytest.approx(p["env_arm"])
        assert row["arm_over_floating"]["env"] == pytest.approx(p["env_arm"] / p["env_floating"])
        assert all(0 < v for v in p.values())
    if name == "residual_ceiling":
        policies = record["policies"]
        assert set(policies) == {"prior", "oracle", "exploration"}
        assert policies["oracle"]["success_rate"] == 1.0  # told the true hole, the residual seats every peg
        # Zero-mean noise does not correct the estimate's error: it seats fewer than the exact correction.
        assert policies["exploration"]["success_rate"] < policies["oracle"]["success_rate"]
    if name == "brax_sac_driver":
        ours, brax = record["ours"], record["brax"]
        assert ours["env_steps"] == brax["env_steps"] == 640  # the same budget on both sides
        assert record["ratio_env_steps_per_s"] == pytest.approx(ours["env_steps_per_s"] / brax["env_steps_per_s"])
        assert 0 <= ours["final_success"] <= 1 and 0 <= brax["final_success"] <= 1


def _check_scaling(record: dict, wall: float) -> None:
    import envs

    (row,) = record["rows"]
    # The one row asked for (raw column only), for lrot's substeps.
    n_sub = envs.make("lrot").n_substeps
    assert (row["env"], row["num_envs"], row["seeds"], row["n_substeps"]) == ("lrot", 4, 1, n_sub)
    assert set(row) == {
        "env",
        "num_envs",
        "seeds",
        "n_substeps",
        "raw_physics_steps_per_s",
        "raw_compile_s",
        "peak_memory_bytes",
    }
    # Compiled, then called twice (a warm-up and the 1 repeat), each call 4 envs x 1 control step x n_sub
    # physics steps: all within the process's wall time.
    call_s = 4 * n_sub / row["raw_physics_steps_per_s"]
    assert 0 < row["raw_compile_s"] + 2 * call_s < wall


def _check_cpu_physics(record: dict, wall: float) -> None:
    (row,) = record["raw"]
    steps = 4 * 4  # envs x physics steps per timed call
    for physics in ("c", "mjx"):
        t = row["timings"][physics]
        assert len(t["times_s"]) == 1 and t["median_s"] == t["times_s"][0]  # one round
        assert row[f"{physics}_physics_steps_per_s"] == pytest.approx(steps / t["median_s"], rel=1e-9)
        assert 0 < t["first_call_s"] + t["median_s"] < wall
    assert row["c_over_mjx"] == pytest.approx(row["c_physics_steps_per_s"] / row["mjx_physics_steps_per_s"], rel=1e-9)
    # MJX's first call holds its compile: longer than its timed call, which C's (no compile) need not be.
    assert row["timings"]["mjx"]["first_call_s"] > row["timings"]["mjx"]["median_s"]
    assert record["env_train"] == [] and "why" not in record  # --no-env-step --no-why


def _check_brax_driver(single: dict, args: dict, wall: float) -> None:
    ours, brax, targets = single["ours"], single["brax"], single["targets"]
    episodes, chunks = args["eval_episodes"], args["num_evals"]
    assert ours["env_steps"] == brax["env_steps"] == args["num_timesteps"] == 64
    # Success rates are whole numbers of the evaluation episodes; ours after each chunk is its seed's.
    for rate in ours["final_success"] + brax["final_success"] + ours["train_eval_success"]:
        assert rate * episodes == round(rate * episodes), rate
    assert ours["train_eval_success"] == [float(np.mean(e)) for e in ours["train_eval_success_per_seed"]]
    assert len(ours["chunk_s"]) == len(ours["train_s"]) == chunks
    # Ours: the steady rates are a chunk's env steps over the chunks after the first (training alone, and
    # with its evaluation); the evaluation is the rest of each chunk; the first evaluation follows the compile.
    steps_per_chunk = ours["env_steps"] // chunks
    assert ours["env_steps_per_s"] == pytest.approx(steps_per_chunk * (chunks - 1) / sum(ours["train_s"][1:]))
    assert ours["env_steps_per_s_with_eval"] == pytest.approx(steps_per_chunk * (chunks - 1) / sum(ours["chunk_s"][1:]))
    assert ours["eval_s"] == pytest.approx([c - t for c, t in zip(ours["chunk_s"], ours["train_s"])])
    assert all(e > 0 for e in ours["eval_s"])  # so training alone is the faster rate
    assert ours["time_to_first_eval_s"] == pytest.approx(ours["compile_s"] + ours["chunk_s"][0])
    assert ours["compile_s"] + sum(ours["chunk_s"]) <= ours["wall_s"] + 1e-6
    # Brax: its rate is the median of its epochs' after the first; its compile is counted both ways, its
    # epoch alone and with its evaluator (the same work as ours), the first epoch less a steady one.
    assert brax["env_steps_per_s"] == pytest.approx(float(np.median(brax["sps_per_epoch"][1:])))
    assert brax["compile_estimate_s"] == pytest.approx(brax["epoch_s"][0] - float(np.median(brax["epoch_s"][1:])))
    assert brax["compile_with_evaluator_estimate_s"] == pytest.approx(
        brax["compile_estimate_s"] + brax["evaluator_compile_estimate_s"]
    )
    assert brax["evaluator_compile_estimate_s"] > 0
    assert brax["time_to_initial_eval_s"] < brax["time_to_first_eval_s"] <= brax["wall_s"]
    assert ours["wall_s"] + brax["wall_s"] < wall
    # JAX's own compile events: our three programs (each over_seeds' `single`) and Brax's epoch and
    # evaluator. Each side's total is its trace, lower and XLA seconds; the XLA seconds hold every compile
    # listed; compiled in turn (no threads on a CPU), the events fit in the side's wall time.
    assert ours["compile_threads"] is False
    for side in (ours, brax):
        events = side["compile_events"]
        assert events["total_s"] == pytest.approx(events["trace_s"] + events["lower_s"] + events["xla_compile_s"])
        assert events["xla_compile_s"] >= sum(s for _, s in events["xla_compiles"]) - 1e-6
        assert events["total_s"] <= side["wall_s"]
    assert [n for n, _ in ours["compile_events"]["xla_compiles"]].count("jit(single)") == 3
    assert any("generate_eval_unroll" in n for n, _ in brax["compile_events"]["xla_compiles"])
    # The targets are the ratios and differences of those numbers.
    expected = {
        "env_steps_per_s_ratio (>= 0.95)": ours["env_steps_per_s"] / brax["env_steps_per_s"],
        "env_steps_per_s_ratio_with_eval": ours["env_steps_per_s_with_eval"] / brax["env_steps_per_s_with_eval"],
        "success_ours_minus_brax (>= 0)": ours["final_success"][0] - brax["final_success"][0],
        "compile_ratio (<= 0.5)": ours["compile_s"] / brax["compile_estimate_s"],
        "compile_ratio_with_brax_evaluator (<= 0.5)": ours["compile_s"] / brax["compile_with_evaluator_estimate_s"],
        "compile_ratio_to_brax_compile_events (<= 0.5)": ours["compile_s"] / brax["compile_events"]["total_s"],
        "time_to_first_eval_ratio": ours["time_to_first_eval_s"] / brax["time_to_first_eval_s"],
    }
    assert targets == pytest.approx(expected)


def test_task_suite_reads_the_ppo_column_from_a_stopped_run(tmp_path):
    import task_suite

    rows = [
        {"seed": s, "chunk": c, "env_steps": 512 * (c + 1), "eval_success": v}
        for c, values in enumerate([(0.1, 0.3), (1.0, 0.5)])
        for s, v in zip((0, 1), values)
    ]
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    row = task_suite.ppo_rows((f"lrot={metrics}",))["lrot"]
    assert row["ppo_mean"] == pytest.approx(0.75) and row["ppo_std"] == pytest.approx(0.25)
    assert row["ppo_seeds"] == 2 and row["ppo_env_steps"] == 1024  # the last chunk, not the first
    with pytest.raises(SystemExit, match="ENV=PATH"):
        task_suite.ppo_rows((str(metrics),))


@pytest.mark.xdist_group("tiny_run")  # on the worker that trains the shared run
def test_strategies_grid_takes_a_cell_from_a_train_py_run_finished_or_stopped(tiny_run, tmp_path):
    """`strategies.py --runs ENV:CONFIG=DIR`: a finished run gives its results.json, a run stopped before
    results.json gives its last chunk in metrics.jsonl (the card named with @), and both join the table."""
    import shutil

    import strategies

    results = json.loads((tiny_run / "results.json").read_text())
    finished = strategies.row_from_run("peg_insertion", "linear_additive", tiny_run)
    assert finished["per_seed"] == pytest.approx(results["success_rate"])
    assert finished["device"] == results["device"] and finished["compile_time_s"] == results["compile_time_s"]
    # The curve starts at 0 env steps from the base alone (results.json's row), then the 3 evaluations.
    assert finished["curve"]["env_steps"][0] == 0 and len(finished["curve"]["env_steps"]) == 4
    assert finished["curve"]["success"][0] == pytest.approx(results["base_success_rate"])
    assert all(len(s) == 2 for s in finished["curve"]["success"])
    assert finished["curve"]["env_steps"] == sorted(finished["curve"]["env_steps"])

    stopped_dir = tmp_path / "stopped"
    stopped_dir.mkdir()
    shutil.copy(tiny_run / "metrics.jsonl", stopped_dir / "metrics.jsonl")  # no results.json: cut off
    rows = strategies.main(
        strategies.Args(runs=(f"peg_insertion:linear_additive={stopped_dir}@H200",), out=str(tmp_path / "grid"))
    )
    assert rows[0]["per_seed"] == pytest.approx(results["success_rate"])  # the last chunk is the last eval
    assert rows[0]["device"] == "H200" and rows[0]["compile_time_s"] is None
    assert rows[0]["curve"]["env_steps"] == finished["curve"]["env_steps"][1:]  # no base row without results.json
    table = (tmp_path / "grid" / "table.md").read_text()
    assert "| peg_insertion | linear_additive |" in table and "| H200 |" in table
    assert (tmp_path / "grid" / "curves.png").stat().st_size > 0
    with pytest.raises(SystemExit, match="CONFIG one of refined_mlp"):
        strategies.parse_run(f"peg_insertion:linear={stopped_dir}")
    with pytest.raises(SystemExit, match="no metrics.jsonl"):
        strategies.row_from_run("peg_insertion", "linear_additive", tmp_path / "grid")


def test_task_suite_merges_tables_measured_apart_with_their_episodes_and_devices(tmp_path):
    import task_suite

    def table(path, episodes, device, rows):
        path.write_text(json.dumps({"episodes": episodes, "device": device, "skipped": {}, "envs": rows}))
        return str(path)

    row = lambda expert: {"episode_length": 50, "expert": expert, "random": 0.0, "dmp_only": 0.4}  # noqa: E731
    a = table(tmp_path / "a.json", 1000, "cuda:0", {"peg_insertion": row(0.9), "gear_insertion": row(1.0)})
    b = table(tmp_path / "b.json", 100, "cpu:0", {"peg_insertion": {**row(1.0), "ppo_mean": 0.1}})
    learning = tmp_path / "table.json"  # benchmarks/learning.py's table: the full-pose PPO row is the column
    learning.write_text(
        json.dumps(
            [
                {
                    "corrections": "none",
                    "policy": "DMP alone",
                    "success_mean": 0.4,
                    "success_std": 0.0,
                    "per_seed": [0.4],
                },
                {
                    "corrections": "full_pose",
                    "policy": "PPO",
                    "success_mean": 0.97,
                    "success_std": 0.03,
                    "per_seed": [0.94, 1.0],
                    "env_steps_per_seed": 5120000,
                    "device": "gpu:NVIDIA H100 80GB HBM3",
                },
            ]
        )
    )
    out = task_suite.main(
        task_suite.Args(
            merge=(a, b), ppo_results=(f"peg_insertion={learning}",), out=str(tmp_path / "new" / "all.json")
        )
    )  # its directory made where it is missing
    assert list(out["envs"]) == ["gear_insertion", "peg_insertion"]  # the registry's order
    peg = out["envs"]["peg_insertion"]
    assert peg["expert"] == 1.0 and peg["episodes"] == 100 and peg["device"] == "cpu:0"  # the later table wins
    assert peg["ppo_mean"] == 0.97 and peg["ppo_seeds"] == 2  # a stale PPO cell in a part is not kept
    assert "ppo_mean" not in out["envs"]["gear_insertion"] and out["envs"]["gear_insertion"]["episodes"] == 1000
    md = (tmp_path / "new" / "all.md").read_text()
    assert "| 97.0% ± 3.0 (2) | 5.12M, H100 | 100, cpu:0 |" in md and "| not run |" in md
    assert all(line.count("|") == md.splitlines()[2].count("|") for line in md.splitlines()[2:] if line)
    # A merged table merges again, keeping its rows' episodes, devices and PPO cells and its sources.
    c = table(tmp_path / "c.json", 500, "cpu:0", {"gear_insertion": row(0.8)})
    again = task_suite.merge((str(tmp_path / "new" / "all.json"), c), {})
    assert again["merged_from"] == [a, b, c]
    assert again["envs"]["peg_insertion"] == out["envs"]["peg_insertion"]
    assert again["envs"]["gear_insertion"]["expert"] == 0.8 and again["envs"]["gear_insertion"]["episodes"] == 500
    with pytest.raises(SystemExit, match="no such file"):
        task_suite.merge((str(tmp_path / "missing.json"),), {})


def test_compile_time_refuses_unknown_xla_variants_and_runs_none_without_default(tmp_path):
    import compile_time

    for bad, hint in [
        (("default", "gpu_autotune_9"), "unknown: \\['gpu_autotune_9'\\]"),
        (("gpu_autotune_0",), "must include 'default'"),
    ]:
        with pytest.raises(SystemExit, match=hint):
            compile_time.main(compile_time.Args(xla_variants=bad, out=str(tmp_path)))
    assert not any(tmp_path.iterdir())  # refused before anything was compiled or written


def test_sweep_success_difference_and_its_standard_error():
    """The sweep's success target: ours less Brax's over the seeds, with Welch's standard error."""
    import brax_driver

    d = brax_driver.success_difference([1.0, 0.0], [0.5, 0.5])
    assert d["success_mean_ours_minus_brax (>= 0)"] == 0.0
    assert d["success_difference_standard_error"] == pytest.approx(0.5)  # sqrt(0.5 / 2 + 0 / 2)
    assert d["welch_p_value"] == pytest.approx(1.0)
    assert brax_driver.success_difference([0.9], [0.8])["success_difference_standard_error"] is None


def test_welch_difference_uses_each_groups_own_spread():
    """common.welch: the standard error sums each group's variance over its size, and p is Welch's
    (t on the Welch-Satterthwaite degrees of freedom), not Student's pooled test."""
    import common
    from scipy import stats

    a, b = [0.2, 0.4, 0.9, 0.7, 0.8], [0.5, 0.55, 0.6]
    va, vb = np.var(a, ddof=1) / 5, np.var(b, ddof=1) / 3
    t = (np.mean(a) - np.mean(b)) / np.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / 4 + vb**2 / 2)
    w = common.welch(a, b)
    assert w["difference"] == pytest.approx(np.mean(a) - np.mean(b))
    assert w["standard_error"] == pytest.approx(np.sqrt(va + vb))
    assert w["p_value"] == pytest.approx(2 * stats.t.sf(abs(t), df))
    assert w["p_value"] != pytest.approx(stats.ttest_ind(a, b).pvalue, rel=1e-3)  # the pooled test differs
    assert common.welch([0.5], [0.1, 0.2])["p_value"] is None


@pytest.mark.xdist_group("tiny_run")  # on the worker that trains the shared run
def test_compare_runs_sets_each_run_against_the_first(tiny_run, tmp_path):
    """compare_runs.py on train.py output folders: the label is the config that differs, the difference
    is over seeds with Welch's standard error, at the last evaluation every run reached (a stopped run
    names its config through its checkpoint); runs of another task are refused."""
    import shutil

    import compare_runs

    results = json.loads((tiny_run / "results.json").read_text())
    rows = [json.loads(line) for line in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    other = tmp_path / "empty"
    other.mkdir()
    # The same run relabelled and 0.25 better at every evaluation.
    (other / "metrics.jsonl").write_text(
        "".join(json.dumps({**r, "eval_success": r["eval_success"] + 0.25}) + "\n" for r in rows)
    )
    changed = {**results, "config": {**results["config"], "normalizer_start": "empty", "out": "elsewhere"}}
    (other / "results.json").write_text(json.dumps(changed))
    record = compare_runs.compare((str(tiny_run), str(other)))
    first, second = record["runs"]
    assert record["chunk"] == 2 and record["env_steps"] == results["env_steps"]
    assert first["label"] == "reference" and second["label"] == "normalizer_start=empty"  # `out` is not a setting
    assert first["success"] == pytest.approx(results["success_rate"])  # the final evaluation is results.json's
    assert len(first["curve_success"]) == 2 and len(first["curve_success"][0]) == 3
    assert second["minus_reference"]["difference"] == pytest.approx(0.25)
    assert second["minus_reference"]["standard_error"] == pytest.approx(
        np.sqrt(2 * np.var(results["success_rate"], ddof=1) / 2)
    )
    compare_runs.main(
        compare_runs.Args(runs=(str(tiny_run), str(other)), out=str(tmp_path / "out"), labels=("prior", "empty"))
    )
    written = json.loads((tmp_path / "out" / "compare_runs.json").read_text())
    assert [r["label"] for r in written["runs"]] == ["prior", "empty"]
    assert (tmp_path / "out" / "compare_runs.png").stat().st_size > 10_000

    # Stopped after its second evaluation: no results.json; the config comes from its checkpoint.
    stopped = tmp_path / "stopped"
    stopped.mkdir()
    (stopped / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows if r["chunk"] < 2))
    shutil.copytree(tiny_run / "checkpoints", stopped / "checkpoints")
    record = compare_runs.compare((str(other), str(stopped)))
    assert record["chunk"] == 1 and not record["runs"][1]["finished"]
    at_1 = [r["eval_success"] for r in rows if r["chunk"] == 1]
    assert record["runs"][1]["success"] == pytest.approx(at_1)
    assert record["runs"][1]["minus_reference"]["difference"] == pytest.approx(-0.25)
    assert record["runs"][1]["label"] == "normalizer_start=prior"
    shutil.rmtree(stopped / "checkpoints")  # train.py's config.json names it as well
    shutil.copy(tiny_run / "config.json", stopped / "config.json")
    assert compare_runs.compare((str(other), str(stopped)))["runs"][1]["label"] == "normalizer_start=prior"
    (stopped / "config.json").unlink()
    with pytest.raises(SystemExit, match="no results.json, config.json or readable checkpoint"):
        compare_runs.compare((str(other), str(stopped)))

    (other / "results.json").write_text(json.dumps({**changed, "config": {**changed["config"], "env": "lrot"}}))
    with pytest.raises(SystemExit, match="has env='lrot' but .* has 'peg_insertion': only runs of one task"):
        compare_runs.compare((str(tiny_run), str(other)))
    with pytest.raises(SystemExit, match="no metrics.jsonl"):
        compare_runs.compare((str(tiny_run), str(tmp_path / "out")))
    with pytest.raises(SystemExit, match="at least two runs"):
        compare_runs.compare((str(tiny_run),))
    with pytest.raises(SystemExit, match="--labels has 1 names for 2 runs"):
        compare_runs.compare((str(tiny_run), str(tiny_run)), ("a",))


def _sweep_record(seed: int, ours: list[float] | None, brax: list[float], **args) -> dict:
    """A sweep's record as brax_driver's --part sweep writes it (the fields --part pool reads); `ours`
    None: a Brax-only sweep (--sweep-drivers brax)."""
    setting = dict(
        part="sweep",
        num_envs=2048,
        num_minibatches=16,
        unroll_length=20,
        episode_length=50,
        eval_episodes=256,
        num_evals=3,
        physics="mjx",
        fast_compile=False,
        num_timesteps=640_000,
        sweep_timesteps=3_000_000,
        seed=seed,
        fixed_starts=False,
        ours_normalizer="prior",
    )
    return {
        "args": {**setting, **args},
        "sweep": {
            "ours": None
            if ours is None
            else {"final_success": ours, "seed_list": [seed + i for i in range(len(ours))]},
            "brax_runs": [{"final_success": [b], "seed": seed + i} for i, b in enumerate(brax)],
        },
    }


def test_pooled_sweeps_group_ours_by_setting_and_refuse_a_seed_twice(tmp_path):
    """--part pool: Brax's runs pool over every sweep, ours by reset mode and normaliser start; a seed
    counted twice, or sweeps of different settings, are refused."""
    import brax_driver

    def write(name, record):
        (tmp_path / name).write_text(json.dumps(record))
        return str(tmp_path / name)

    a = write("a.json", _sweep_record(0, [0.8, 0.6], [0.9, 0.7]))
    b = write("b.json", _sweep_record(2, [1.0, 0.6], [0.8]))
    c = write("c.json", _sweep_record(0, [0.9, 0.7], [], ours_normalizer="empty", fixed_starts=True))
    brax_only = write("brax_only.json", _sweep_record(5, None, [0.4]))
    record = brax_driver.part_pool((a, b, c, brax_only))
    groups = record["groups"]
    assert groups["ours"] == {"seeds": [0, 1, 2, 3], "success": [0.8, 0.6, 1.0, 0.6], "mean": pytest.approx(0.75)}
    assert groups["brax"]["seeds"] == [0, 1, 2, 5] and groups["brax"]["mean"] == pytest.approx(0.7)
    assert groups["ours_fixed_starts_empty_normalizer"]["seeds"] == [0, 1]
    assert record["targets"]["ours"]["success_mean_ours_minus_brax (>= 0)"] == pytest.approx(0.05)
    assert record["targets"]["ours_fixed_starts_empty_normalizer"][
        "success_mean_ours_fixed_starts_empty_normalizer_minus_brax (>= 0)"
    ] == pytest.approx(0.1)
    brax_driver.plot_pool(record, tmp_path / "pool.png")
    assert (tmp_path / "pool.png").stat().st_size > 10_000
    with pytest.raises(SystemExit, match="seed 0 of ours appears twice"):
        brax_driver.part_pool((a, a))
    other = write("d.json", _sweep_record(4, [0.5], [0.5], num_envs=1024))
    with pytest.raises(SystemExit, match="only sweeps of one setting pool"):
        brax_driver.part_pool((a, other))


@pytest.mark.slow  # three programs with MJX physics (the demonstrations, the SAC updates, the evaluation)
def test_hindrl_sweep_writes_its_table_and_curves(tmp_path):
    """`hindrl.py` at a tiny size, HinDRL alone on the goal-conditioned reach: each seed's success, its
    curve against env steps and episodes, and the table row with its standard error."""
    import hindrl

    args = hindrl.Args(
        methods=("hindrl",),
        seeds=2,
        num_envs=8,
        unroll_length=4,
        num_timesteps=64,
        batch_size=16,
        replay_size=64,
        num_evals=2,
        eval_episodes=4,
        num_demos=(2,),
        out=str(tmp_path),
    )
    (row,) = hindrl.main(args)
    assert row["env"] == "reach_waypoints" and row["method"] == "hindrl" and len(row["per_seed"]) == 2
    assert row["curve"]["env_steps"] == [32, 64] and row["curve"]["episodes"] == [0, 0]
    assert row["success_mean"] == np.mean(row["per_seed"])
    results = json.loads((tmp_path / "reach_waypoints" / "hindrl" / "results.json").read_text())
    assert results["prior"]["demo_transitions"] == 2 * 80  # two demonstrations of the 80-step horizon
    table = (tmp_path / "table.md").read_text()
    assert "| reach_waypoints | hindrl |" in table and "| 92.6% |" in table
    assert (tmp_path / "curves.png").stat().st_size > 0


def test_hindrl_bc_cell_clones_the_demonstrations(tmp_path):
    """hindrl.py's BC row: per seed an MLP fit to the same expert episode the learners get (one: it trains
    and validates on itself), its training loss falling well below where it started, evaluated on fresh
    episodes; one results.json and a table row with the seed's BC number."""
    import hindrl

    args = hindrl.Args(methods=("bc",), seeds=2, eval_episodes=4, num_demos=(1,), bc_epochs=40, out=str(tmp_path))
    (row,) = hindrl.main(args)
    assert row["num_demos"] == 1 and len(row["per_seed"]) == 2 and row["env_steps"] == 0
    results = json.loads((tmp_path / "reach_waypoints" / "bc" / "results.json").read_text())
    assert results["config"]["num_demos"] == 1 and results["success_rate"] == row["per_seed"]
    assert results["demo_successes"] == 1
    for fit in results["fits"]:
        assert fit["train_demos"] == fit["val_demos"] == [0]
        assert fit["final_train_loss"] < 0.3 * fit["first_train_loss"]
    table = (tmp_path / "table.md").read_text()
    assert "| reach_waypoints | bc | 1 |" in table and "| 82.0% |" in table


def test_rlfd_transfer_shifts_the_task_defaults_and_refuses_bad_arguments_before_writing(tmp_path):
    """benchmarks/rlfd_transfer.py: a shift is the task's default times its factors (whatever the policy was
    trained with), the shifted config is one the task accepts, and a bad argument exits before OUT exists."""
    import rlfd_transfer

    import envs

    assert rlfd_transfer.shifted_config("peg_insertion", "nominal") == ()
    gear = envs.make("gear_insertion").config
    both = {
        k: float(v) for k, v in (item.split("=") for item in rlfd_transfer.shifted_config("gear_insertion", "both_x2"))
    }
    assert both == pytest.approx(
        {
            "estimate_xy_error": 2 * gear.estimate_xy_error,
            "estimate_yaw_error": 2 * gear.estimate_yaw_error,
            "hole_xy_range": 2 * gear.hole_xy_range,
        },
        rel=1e-5,
    )
    assert envs.make("gear_insertion", **both).config.hole_xy_range == pytest.approx(2 * gear.hole_xy_range)
    out = tmp_path / "out"
    cases = [
        ({"table": "4.7"}, "--source ''"),
        ({"table": "4.7", "source": str(tmp_path), "rows": ("full", "two_shot")}, "--rows two_shot: valid: full"),
        ({"table": "4.7", "source": str(tmp_path), "targets": ("gear",)}, "--targets gear: valid:"),
        ({"table": "robustness"}, "needs --policies"),
        ({"table": "robustness", "policies": (f"a={tmp_path}",)}, "not a run directory"),
        ({"table": "robustness", "policies": (str(tmp_path),)}, "expected NAME=PATH"),
        ({"table": "4.7", "source": str(tmp_path), "seeds": 0}, "must be >= 1"),
    ]
    for fields, message in cases:
        with pytest.raises(SystemExit, match=message):
            rlfd_transfer.main(rlfd_transfer.Args(**fields, out=str(out)))
    import rlfd_tables  # its --table 4.7 / robustness / all: the same checks before a source is trained

    for fields, message in [
        ({"table": "robustness", "policies": (f"a={tmp_path}",)}, f"a={tmp_path}: not a run directory"),
        ({"table": "all", "source": str(tmp_path / "none")}, "none: not a run directory"),
        ({"table": "all", "rows": ("linear_wobble",)}, "--rows linear_wobble: valid:"),
        ({"table": "all", "variants": ("medium",)}, "--variants medium: valid:"),
    ]:
        with pytest.raises(SystemExit, match=message):
            rlfd_tables.main(rlfd_tables.Args(**fields, out=str(out)))
    assert not out.exists()


def test_rlfd_transfer_table_4_7_reads_the_fully_trained_rows_from_their_records(tmp_path):
    """Table 4.7's π_targ rows come from the runs' own results.json: every seed, the prior beside it, the
    episodes their env steps make; table.md puts the document's real-robot number beside ours."""
    import rlfd_transfer

    rows = rlfd_transfer.main(rlfd_transfer.Args(table="4.7", source=str(tmp_path), rows=("full",), out=str(tmp_path)))
    assert [r["target"] for r in rows] == ["gear_insertion", "rj45_insertion"]
    for r in rows:
        record = json.loads((rlfd_transfer.H100_RUNS[r["target"]] / "results.json").read_text())
        assert r["success_per_seed"] == pytest.approx(record["success_rate"])
        assert r["prior_mean"] == pytest.approx(np.mean(record["base_success_rate"]))
        assert r["episodes_per_seed"] == record["env_steps"] // record["config"]["episode_length"]
    table = (tmp_path / "table.md").read_text()
    assert "| gear_insertion | π_targ (full training) | 100.0% ± 0.0 (0.0)" in table and "| 92.2% |" in table
    assert (tmp_path / "table.png").stat().st_size > 0 and json.loads((tmp_path / "table.json").read_text())["rows"]


def test_table_4_1_residual_row_is_a_run_train_py_accepts_and_its_command_is_that_run(tmp_path):
    """benchmarks/rlfd_tables.py's residual row: at the 700-episode budget its config passes train.py's
    checks, and the command it prints parses to that config."""
    import shlex

    import rlfd_tables

    from rlfd.cli import parse_train_config
    from rlfd.config import resolve, validate

    args = rlfd_tables.Args(residual_timesteps=35000)
    for variant in rlfd_tables.VARIANTS:
        config = rlfd_tables.residual_config(args, variant, tmp_path / variant)
        validate(resolve(config))
        assert config.num_timesteps == 35000 and config.corrections == "translation" and config.algo == "sac"
        assert config.env_config[-1] == f"physics={args.physics}"  # the searches' physics, not a default
        argv = shlex.split(rlfd_tables.residual_command(args, variant, tmp_path / variant))[2:]
        assert parse_train_config(argv) == config


def test_quick_takes_the_reduced_sizes_but_keeps_those_given():
    """`rlfd_tables.py --quick`: sizes left at their defaults become QUICK's; one given on the command line
    keeps its value; without --quick nothing changes."""
    import rlfd_tables
    import rlfd_transfer
    import tyro

    quick = rlfd_tables.with_quick(tyro.cli(rlfd_tables.Args, args=["--quick", "--seeds", "5"]))
    assert quick.seeds == 5
    assert quick.episodes == rlfd_tables.QUICK["episodes"] < rlfd_tables.Args().episodes
    assert quick.eval_episodes == rlfd_tables.QUICK["eval_episodes"] < rlfd_tables.Args().eval_episodes
    assert rlfd_tables.with_quick(rlfd_tables.Args()) == rlfd_tables.Args()
    assert set(rlfd_tables.TRANSFER_QUICK["shifts"]) < set(rlfd_transfer.SHIFTS)
