"""Time from launch to success: N seeds of one train.py config, each a fresh `python train.py` process,
one after another, timed from the moment it is started (interpreter, imports, the prior, tracing and
compile included) to its first evaluation at or above a success threshold.

    python benchmarks/time_to_success.py --seeds 5 --first-seed 1000 --threshold 0.95 --out DIR \\
        --warm-launches 1 -- --num-envs 2048 --num-minibatches 16 --num-timesteps 6000000 --num-evals 12

Everything after `--` goes to train.py as it is (one seed per launch: the script adds `--seed S --out`).
Per launch it reports the seconds from launch to the first evaluation at or above the threshold (the
moment that evaluation's row appeared in metrics.jsonl, polled every 50 ms), that row's env steps and
success and its own `wall_time_s` (train.py's clock, which starts after the imports), the compile time
(results.json; for a launch stopped at the threshold, ~ the seconds from config.json to metrics.jsonl:
the compile and the prior's evaluation), the seconds to config.json (written once the prior and the env
are built, just before compiling), the final success and the whole process's wall time.

The persistent compilation cache (`--cache`): `fresh` (default) gives every seed's launch an empty cache
directory of its own, so each compiles from scratch, as a first launch does; `shared` gives every launch
one directory (`--cache-dir`, default train.py's own), so a launch after the first of a config loads its
programs; `off` passes `--no-compile-cache`. `--warm-launches K` then launches the first seed K more
times with the cache its launch filled, straight after it: the cache-warm time to success.

The machine is recorded (common.machine). The 1-minute load average per core is checked before anything
starts: above `--max-load-per-core` the script refuses (exit 2) unless `--allow-loaded`, which runs and
flags the record. Every launch records the load it started under (which includes the launch before it).
Writes time_to_success.json (after every launch, so a cut-off run keeps what it finished) and
time_to_success.png (each launch's evaluation success against seconds after launch) to --out; the runs
and caches go under --work (default OUT/launches).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Literal

# This process touches the device only to record it (common.machine): on a GPU it must not take the memory
# the train.py processes it starts will preallocate. They get the environment as it was.
CHILD_ENV = dict(os.environ)
os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"

import common  # noqa: E402
import tyro  # noqa: E402

POLL_S = 0.05
# train.py flags the script sets itself for every launch.
OWN_FLAGS = ("--seed", "--seeds", "--out", "--resume", "--compile-cache", "--no-compile-cache")


@dataclasses.dataclass(frozen=True)
class Args:
    train_args: tyro.conf.Positional[tuple[str, ...]] = ()
    """train.py's flags, after `--` (not --seed, --seeds, --out, --resume or the compile cache's)."""
    seeds: int = 5
    """Launches, one seed each, one after another."""
    first_seed: int = 1000
    """The first launch's seed; then first_seed + 1, ..."""
    threshold: float = 0.95
    """Evaluation success (mean over the evaluation episodes) that counts as reached."""
    out: str = "benchmarks/results/time_to_success"
    """time_to_success.json and .png go here."""
    work: str = ""
    """The launches' run directories and caches ("": OUT/launches); emptied of earlier launches first."""
    cache: Literal["fresh", "shared", "off"] = "fresh"
    """fresh: an empty persistent compilation cache per seed; shared: one for every launch (--cache-dir);
    off: train.py --no-compile-cache."""
    cache_dir: str = ""
    """The shared cache ("": train.py's own, JAX_COMPILATION_CACHE_DIR or ~/.cache/rlfd/jax); kept."""
    warm_launches: int = 0
    """After the seeds, launches of the first seed again with the cache its launch filled."""
    stop_at_threshold: bool = False
    """End each launch at its first evaluation at or above the threshold (its final success and compile
    time are then not measured): saves the rest of the run's time."""
    launch_timeout_s: float = 0.0
    """End a launch still running after this many seconds (0: none)."""
    target_s: float = 60.0
    """Launch-to-threshold target for the seeds' launches, reported as met or not."""
    warm_target_s: float = 30.0
    """The same for the warm launches."""
    max_load_per_core: float = 1.5
    """Refuse to start above this 1-minute load average per core."""
    allow_loaded: bool = False
    """Run even above --max-load-per-core, and flag the record."""


def load_per_core() -> float:
    return os.getloadavg()[0] / (os.cpu_count() or 1)


def reaches(row: dict, threshold: float) -> bool:
    """The row's evaluation success is at or above `threshold` (a float32 mean: 0.95 is 0.9499999881)."""
    return row["eval_success"] >= threshold - 1e-6


def read_rows(path: Path) -> list[dict]:
    """metrics.jsonl's complete lines (a line still being written is left for the next poll)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    return [json.loads(line) for line in text.split("\n")[:-1] if line.strip()]


def poll(
    args: Args, proc: subprocess.Popen, run_dir: Path, t0: float, seen: dict, rows: list, detected: list
) -> str | None:
    """Watches a launch until it ends (None), or ends it at the threshold or its timeout (the reason):
    `seen` gets the seconds after launch each output file appeared, `rows` metrics.jsonl's rows and
    `detected` the seconds after launch each row was first read."""
    while True:
        done = proc.poll() is not None
        now = time.monotonic() - t0
        for name in ("config.json", "metrics.jsonl"):
            if name not in seen and (run_dir / name).exists():
                seen[name] = now
        if "metrics.jsonl" in seen:
            new = read_rows(run_dir / "metrics.jsonl")[len(rows) :]
            rows += new
            detected += [now] * len(new)
        if done:
            return None
        stop = (
            "threshold"
            if args.stop_at_threshold and any(reaches(r, args.threshold) for r in rows)
            else "timeout"
            if args.launch_timeout_s and now > args.launch_timeout_s
            else None
        )
        if stop:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            return stop
        time.sleep(POLL_S)


def launch(args: Args, seed: int, run_dir: Path, cache_dir: Path | None, label: str) -> dict:
    """One train.py process, timed from its start: the record of its evaluations and of reaching the threshold."""
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    env = dict(CHILD_ENV)
    flags = ["--no-compile-cache"] if args.cache == "off" else []
    if cache_dir is not None:
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache_dir)
    cmd = [
        sys.executable,
        str(common.ROOT / "train.py"),
        *args.train_args,
        *flags,
        "--seed",
        str(seed),
        "--out",
        str(run_dir),
    ]
    load = round(load_per_core(), 2)
    log = run_dir.parent / f"{run_dir.name}.log"
    seen: dict[str, float] = {}  # file -> seconds after launch it was first seen
    detected: list[float] = []  # metrics.jsonl row i -> seconds after launch it was first read
    rows: list[dict] = []
    with open(log, "w") as log_file:
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, cwd=common.ROOT, env=env, stdout=log_file, stderr=subprocess.STDOUT)
        try:
            stopped = poll(args, proc, run_dir, t0, seen, rows, detected)
        finally:  # this script stopped (a signal, an error): its launch goes with it
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        process_wall = time.monotonic() - t0
    results_path = run_dir / "results.json"
    results = json.loads(results_path.read_text()) if results_path.is_file() and not stopped else None
    error = None
    if results is None and not stopped:
        error = log.read_text()[-2000:]
        print(f"{label}: train.py exited with status {proc.returncode}; its log ends:\n{error}", file=sys.stderr)
    hit = next((i for i, r in enumerate(rows) if reaches(r, args.threshold)), None)
    curve = [
        {
            "chunk": r["chunk"],
            "env_steps": r["env_steps"],
            "eval_success": r["eval_success"],
            "wall_time_s": r["wall_time_s"],
            "seen_s": round(t, 3),
        }
        for r, t in zip(rows, detected, strict=True)
    ]
    record = {
        "label": label,
        "seed": seed,
        "command": cmd,
        "cache_dir": str(cache_dir) if cache_dir else None,
        "load_per_core_at_launch": load,
        "loaded": load > args.max_load_per_core,
        "stopped": stopped,
        "returncode": proc.returncode,
        "error": error,
        "launch_to_threshold_s": round(detected[hit], 2) if hit is not None else None,
        "threshold_wall_time_s": rows[hit]["wall_time_s"] if hit is not None else None,
        "env_steps_at_threshold": rows[hit]["env_steps"] if hit is not None else None,
        "success_at_threshold": rows[hit]["eval_success"] if hit is not None else None,
        "evaluation_at_threshold": hit,
        "launch_to_config_s": round(seen["config.json"], 2) if "config.json" in seen else None,
        "launch_to_first_evaluation_s": round(detected[0], 2) if detected else None,
        # Seconds from config.json (written just before compiling) to metrics.jsonl (written after the prior's
        # evaluation): the compile and that evaluation, for a launch stopped before results.json.
        "compile_and_prior_evaluation_s": round(seen["metrics.jsonl"] - seen["config.json"], 2)
        if {"config.json", "metrics.jsonl"} <= seen.keys()
        else None,
        "compile_time_s": results["compile_time_s"] if results else None,
        "compile_cache": results.get("compile_cache") if results else None,
        "final_success": results["success_rate"][0] if results else None,
        "final_env_steps": results["env_steps"] if results else None,
        "wall_time_s": results["wall_time_s"] if results else None,
        "process_wall_s": round(process_wall, 2),
        "device": results["device"] if results else None,
        "evaluations": curve,
    }
    return record


def summary(launches: list[dict], target: float) -> dict:
    times = [r["launch_to_threshold_s"] for r in launches]
    reached = [t for t in times if t is not None]
    return {
        "launches": len(launches),
        "reached": len(reached),
        "launch_to_threshold_s": times,
        "median_s": statistics.median(reached) if reached else None,
        "max_s": max(reached) if reached else None,
        "target_s": target,
        "all_within_target": bool(launches) and len(reached) == len(launches) and max(reached) <= target,
        "compile_time_s": [r["compile_time_s"] for r in launches],
        "final_success": [r["final_success"] for r in launches],
    }


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def compile_column(r: dict) -> str:
    """results.json's compile time, or for a stopped launch ~ the compile and the prior's evaluation."""
    if r["compile_time_s"] is not None:
        return f"{r['compile_time_s']:.1f}"
    return "-" if r["compile_and_prior_evaluation_s"] is None else f"~{r['compile_and_prior_evaluation_s']:.1f}"


def table(record: dict) -> str:
    lines = [
        f"{'launch':<12} {'to threshold':>12} {'env steps':>10} {'success':>8} {'to config':>9} "
        f"{'compile':>8} {'final':>7} {'wall':>7} {'cache hits/writes':>18} {'load/core':>9}",
    ]
    for r in record["launches"]:
        cache = r["compile_cache"]
        c = (f"{cache['hits']}/{cache['writes']}" if cache and cache.get("on") else "off") if cache else "-"
        lines.append(
            f"{r['label']:<12} {_fmt(r['launch_to_threshold_s'], '.1f'):>12} "
            f"{_fmt(r['env_steps_at_threshold'], ','):>10} {_fmt(r['success_at_threshold'], '.3f'):>8} "
            f"{_fmt(r['launch_to_config_s'], '.1f'):>9} {compile_column(r):>8} "
            f"{_fmt(r['final_success'], '.3f'):>7} {_fmt(r['process_wall_s'], '.1f'):>7} {c:>18} "
            f"{r['load_per_core_at_launch']:>8.2f}{'!' if r['loaded'] else ' '}"
        )
    for name in ("seeds", "warm"):
        s = record["summary"].get(name)
        if s and s["launches"]:
            lines.append(
                f"{name}: reached {s['reached']}/{s['launches']}, median {_fmt(s['median_s'], '.1f')} s, "
                f"max {_fmt(s['max_s'], '.1f')} s; all within {s['target_s']:.0f} s: {s['all_within_target']}"
            )
    return "\n".join(lines)


def plot(record: dict, path: Path) -> None:
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for r in record["launches"]:
        e = r["evaluations"]
        ax.plot(
            [x["seen_s"] for x in e],
            [x["eval_success"] for x in e],
            marker=".",
            linestyle="--" if r["label"].startswith("warm") else "-",
            label=r["label"],
        )
    ax.axhline(record["args"]["threshold"], color="k", linewidth=0.8)
    ax.set_xlabel("seconds after launch")
    ax.set_ylabel("evaluation success")
    ax.legend(fontsize=7)
    ax.set_title(
        f"{record['machine']['device']}: {' '.join(record['args']['train_args']) or 'train.py defaults'}", fontsize=8
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: Args) -> dict:
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a `timeout` around this script ends its launch too
    own = [a for a in args.train_args if a.split("=")[0] in OWN_FLAGS]
    if own:
        raise SystemExit(f"error: {' '.join(own)}: time_to_success.py sets these itself (--first-seed, --cache)")
    if args.seeds < 1 or args.warm_launches < 0:
        raise SystemExit("error: --seeds must be >= 1 and --warm-launches >= 0")
    load = load_per_core()
    if load > args.max_load_per_core and not args.allow_loaded:
        print(
            f"error: load average {os.getloadavg()[0]:.2f} over {os.cpu_count()} cores is {load:.2f} per core, "
            f"above --max-load-per-core {args.max_load_per_core}: timings would measure the other jobs "
            f"(--allow-loaded runs anyway and flags the record)",
            file=sys.stderr,
        )
        raise SystemExit(2)
    out = Path(args.out)
    work = Path(args.work) if args.work else out / "launches"
    if work.exists():
        shutil.rmtree(work)
    record = {
        "args": dataclasses.asdict(args),
        "machine": common.machine(),
        "loaded_at_start": load > args.max_load_per_core,
        "load_per_core_at_start": round(load, 2),
        "launches": [],
        "summary": {},
    }
    if args.cache == "shared":
        from rlfd.compile_cache import default_dir

        shared = Path(args.cache_dir or CHILD_ENV.get("JAX_COMPILATION_CACHE_DIR") or default_dir())
    # The warm launches straight after the first seed's (which fills their cache), so that a run cut off
    # at a time limit has both kinds.
    seeds = [(f"seed_{args.first_seed + i}", args.first_seed + i) for i in range(args.seeds)]
    plan = seeds[:1] + [(f"warm_{k}", args.first_seed) for k in range(args.warm_launches)] + seeds[1:]
    first_cache = None
    for label, seed in plan:
        if args.cache == "off":
            cache = None
        elif args.cache == "shared":
            cache = shared
        elif label.startswith("warm"):
            cache = first_cache
        else:
            cache = (work / "jax_cache" / label).resolve()
        first_cache = first_cache or cache
        r = launch(args, seed, (work / label).resolve(), cache, label)
        record["launches"].append(r)
        record["summary"] = {
            "seeds": summary([x for x in record["launches"] if x["label"].startswith("seed")], args.target_s),
            "warm": summary([x for x in record["launches"] if x["label"].startswith("warm")], args.warm_target_s),
        }
        record["machine_after"] = {"load_average_1min": round(os.getloadavg()[0], 2)}
        common.write_json(out, "time_to_success", record)
        print(
            f"{label}: threshold {_fmt(r['launch_to_threshold_s'], '.1f')} s after launch "
            f"({_fmt(r['env_steps_at_threshold'], ',')} env steps), compile {compile_column(r)} s, "
            f"final {_fmt(r['final_success'], '.3f')}, process {r['process_wall_s']:.1f} s",
            flush=True,
        )
    plot(record, out / "time_to_success.png")
    print(table(record))
    print(f"wrote {out / 'time_to_success'}.json and .png")
    return record


if __name__ == "__main__":
    main(common.cli(Args))
