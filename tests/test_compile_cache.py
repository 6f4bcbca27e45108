"""train.py's persistent compilation cache (rlfd.compile_cache), and benchmarks/time_to_success.py on a
tiny run that loads its programs from that cache."""

import json
import os
import pathlib
import subprocess
import sys

import pytest
from conftest import TINY

ROOT = pathlib.Path(__file__).resolve().parents[1]


# Programs that compile in 0.1 s are written to the cache too: under the suite's XLA flags most of the tiny
# run's programs compile below train.py's 0.2 s floor (compile_cache.MIN_COMPILE_TIME_S). Not every program:
# the few that compile before train.py counts the cache's writes (compile_cache.enable) take milliseconds.
FAST_PROGRAMS_CACHED = {"JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.1"}


def without_cache_variable(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    return {**env, **FAST_PROGRAMS_CACHED, **extra}


def train_py(args, env) -> dict:
    p = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900
    )
    assert p.returncode == 0, p.stderr[-3000:]
    out = pathlib.Path(args[args.index("--out") + 1])
    return json.loads((out / "results.json").read_text())


def entries(directory: pathlib.Path) -> dict:
    """The cache's entries (JAX's LRU cache: one KEY-cache file each) and their contents' sizes."""
    return {p.name: p.stat().st_size for p in directory.glob("*-cache")}


def test_default_directory_follows_xdg_cache_home_then_home(monkeypatch, tmp_path):
    from rlfd import compile_cache

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.default_dir() == tmp_path / "xdg" / "rlfd" / "jax"
    monkeypatch.setenv("XDG_CACHE_HOME", "")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert compile_cache.default_dir() == tmp_path / ".cache" / "rlfd" / "jax"


PROBE = """
import json, sys
from rlfd import compile_cache, cli
from rlfd.config import TrainConfig
config = cli.parse(TrainConfig, sys.argv[1:], "train.py")
print(json.dumps(compile_cache.enable(config.compile_cache)))
"""


@pytest.mark.parametrize(
    "flags, variable, expect",
    [
        ([], None, "xdg"),  # the default: the user's cache directory
        ([], "given", "given"),  # JAX_COMPILATION_CACHE_DIR already set: kept
        (["--no-compile-cache"], "given", None),  # off, even where the environment names one
    ],
)
def test_the_flag_and_the_environment_choose_the_cache(flags, variable, expect, tmp_path):
    env = without_cache_variable(XDG_CACHE_HOME=str(tmp_path / "xdg"))
    if variable:
        env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / variable)
    p = subprocess.run(
        [sys.executable, "-c", PROBE, *flags], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300
    )
    assert p.returncode == 0, p.stderr[-3000:]
    record = json.loads(p.stdout.strip().splitlines()[-1])
    want = {"xdg": str(tmp_path / "xdg" / "rlfd" / "jax"), "given": str(tmp_path / "given"), None: None}[expect]
    assert record["on"] == (expect is not None) and record["dir"] == want
    assert (record["hits"], record["writes"]) == ((0, 0) if expect else (None, None))


@pytest.fixture(scope="module")
def cold_run(tmp_path_factory):
    """A tiny train.py run with the cache on by default, in an empty cache: (results, cache directory)."""
    tmp = tmp_path_factory.mktemp("cold")
    results = train_py(TINY + ["--out", str(tmp / "run")], without_cache_variable(XDG_CACHE_HOME=str(tmp / "xdg")))
    return results, tmp / "xdg" / "rlfd" / "jax"


@pytest.mark.xdist_group("compile_cache")
def test_a_second_launch_loads_the_programs_the_first_wrote(cold_run, tmp_path):
    first, cache = cold_run
    written = entries(cache)
    assert first["compile_cache"] == {"on": True, "dir": str(cache), "hits": 0, "writes": len(written)}
    # At least the prior's fit and the training updates (JAX writes no program with host callbacks).
    assert len(written) >= 2
    second = train_py(
        TINY + ["--out", str(tmp_path / "again")], without_cache_variable(XDG_CACHE_HOME=str(cache.parents[1]))
    )
    # Every program the first launch wrote is loaded, none of them compiled again; any new entry is a write.
    now = entries(cache)
    assert second["compile_cache"] == {
        "on": True,
        "dir": str(cache),
        "hits": len(written),
        "writes": len(now) - len(written),
    }
    assert {name: now.get(name) for name in written} == written  # those entries untouched
    assert second["success_rate"] == first["success_rate"]  # the same program, the same numbers


@pytest.mark.xdist_group("compile_cache")
def test_time_to_success_reports_what_the_run_logged(cold_run, tmp_path):
    """One seed of the tiny config, with the cold run's cache: the threshold row, the compile and the final
    success it reports are those of the run's own metrics.jsonl and results.json."""
    _, cache = cold_run
    out = tmp_path / "tts"
    cmd = [
        sys.executable,
        str(ROOT / "benchmarks" / "time_to_success.py"),
        "--seeds",
        "1",
        "--first-seed",
        "3",
        "--threshold",
        "0.0",
        "--cache",
        "shared",
        "--cache-dir",
        str(cache),
        "--allow-loaded",
        "--out",
        str(out),
        "--",
        *TINY,
    ]
    p = subprocess.run(
        cmd, cwd=ROOT, env={**os.environ, **FAST_PROGRAMS_CACHED}, capture_output=True, text=True, timeout=900
    )
    assert p.returncode == 0, p.stderr[-3000:]
    record = json.loads((out / "time_to_success.json").read_text())
    assert (out / "time_to_success.png").stat().st_size > 0
    assert record["machine"]["device"] and record["machine"]["load_average_1min"] >= 0
    (launch,) = record["launches"]
    run = out / "launches" / "seed_3"
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    results = json.loads((run / "results.json").read_text())
    assert results["seeds"] == [3] and launch["seed"] == 3
    # Threshold 0: the first evaluation reaches it.
    assert launch["evaluation_at_threshold"] == 0
    assert launch["env_steps_at_threshold"] == rows[0]["env_steps"]
    assert launch["success_at_threshold"] == rows[0]["eval_success"]
    assert launch["threshold_wall_time_s"] == rows[0]["wall_time_s"]
    # Launch-relative times include what train.py's own clock leaves out (the interpreter, the imports).
    assert rows[0]["wall_time_s"] < launch["launch_to_threshold_s"] <= launch["process_wall_s"]
    assert 0 < launch["launch_to_config_s"] < launch["launch_to_first_evaluation_s"] == launch["launch_to_threshold_s"]
    assert [e["eval_success"] for e in launch["evaluations"]] == [r["eval_success"] for r in rows]
    assert launch["compile_time_s"] == results["compile_time_s"]
    assert launch["final_success"] == results["success_rate"][0] == rows[-1]["eval_success"]
    assert launch["compile_cache"]["dir"] == str(cache) and launch["compile_cache"]["hits"] >= 2
    summary = record["summary"]["seeds"]
    assert summary["reached"] == 1 and summary["launch_to_threshold_s"] == [launch["launch_to_threshold_s"]]
    assert "seed_3" in p.stdout  # the table
