"""Several train.py runs of one task, compared over their seeds: did a flag help?

    python benchmarks/compare_runs.py runs/a runs/b [runs/c ...] --out DIR [--labels A B ...]

Each run is a train.py output folder, finished or stopped (metrics.jsonl, and results.json, or
config.json, or a checkpoint). The runs are compared at the last evaluation every one of them reached: a finished run's
final one, or where the slowest stopped. Every run after the first is set against the first: the
difference of the mean success over seeds, its standard error (Welch: each run's own spread) and Welch's
two-sided p. A run's label is, unless given, the config fields in which it differs from the first (for
example `normalizer_start=empty`). Writes compare_runs.json and compare_runs.png: every seed's success
with each run's mean and standard error, and each run's evaluation success against env steps (mean over
seeds, band ± one standard error).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import common  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402

# Config fields that say where or how a run was launched, not what it trained.
NOT_THE_SETTING = (
    "out",
    "resume",
    "coordinator",
    "num_processes",
    "process_id",
    "devices",
    "tensorboard",
    "seed",
    "seeds",
    "num_evals",
    "num_timesteps",
)
MUST_MATCH = ("env", "eval_episodes", "episode_length")


@dataclasses.dataclass(frozen=True)
class Args:
    runs: tyro.conf.Positional[tuple[str, ...]]
    """train.py output folders, finished or stopped (config.json or the newest checkpoint names the
    config); the first is the reference."""
    out: str = "benchmarks/results/compare_runs"
    labels: tuple[str, ...] = ()
    """one name per run (default: the config fields that differ from the first run's)."""


def load_run(path: Path) -> dict:
    """A run's per-seed evaluations, chunk by chunk (metrics.jsonl), and its config: results.json's for
    a finished run, else its newest checkpoint's."""
    metrics = path / "metrics.jsonl"
    if not metrics.is_file():
        raise SystemExit(f"{path}: no metrics.jsonl (not a train.py output folder)")
    rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    results_path = path / "results.json"
    if results_path.is_file():
        results = json.loads(results_path.read_text())
        config, device, base = results["config"], results.get("device", "?"), results["base_success_rate"]
    elif (path / "config.json").is_file():  # stopped: the config train.py wrote before training
        config, device, base = json.loads((path / "config.json").read_text()), "?", None
    else:  # stopped, written before config.json existed: the config its checkpoints carry
        from rlfd.checkpoint import Checkpointer

        try:
            with Checkpointer(path / "checkpoints") as checkpointer:
                config = checkpointer.latest_metadata()["config"]
        except FileNotFoundError:
            raise SystemExit(f"{path}: no results.json, config.json or readable checkpoint") from None
        device, base = "?", None
    seeds = sorted({r["seed"] for r in rows})
    by_chunk: dict[int, dict[int, dict]] = {}
    for r in rows:
        by_chunk.setdefault(r["chunk"], {})[r["seed"]] = r
    complete = sorted(c for c, seen in by_chunk.items() if len(seen) == len(seeds))
    if not complete:
        raise SystemExit(f"{path}: no evaluation that every seed reached yet")
    return {
        "path": str(path),
        "config": config,
        "seeds": seeds,
        "finished": results_path.is_file(),
        "chunks": {c: by_chunk[c] for c in complete},
        "base_success": base,
        "device": device,
    }


def default_label(run: dict, reference: dict) -> str:
    differs = [
        f"{k}={v}" for k, v in run["config"].items() if k not in NOT_THE_SETTING and reference["config"].get(k) != v
    ]
    return ", ".join(differs) or "as the first"


def compare(paths: tuple[str, ...], labels: tuple[str, ...] = ()) -> dict:
    """Each run's per-seed success at the last evaluation every run reached (a finished run's is its
    final one), set against the first run's; refused where the runs' tasks, evaluations or env steps
    at that evaluation differ."""
    if len(paths) < 2:
        raise SystemExit(f"compare_runs needs at least two runs, got {len(paths)}: {list(paths)}")
    if labels and len(labels) != len(paths):
        raise SystemExit(f"--labels has {len(labels)} names for {len(paths)} runs: give one per run")
    runs = [load_run(Path(p)) for p in paths]
    reference = runs[0]
    for run in runs[1:]:
        for key in MUST_MATCH:
            if run["config"].get(key) != reference["config"].get(key):
                raise SystemExit(
                    f"{run['path']} has {key}={run['config'].get(key)!r} but {reference['path']} has "
                    f"{reference['config'].get(key)!r}: only runs of one task and evaluation compare"
                )
    chunk = min(max(run["chunks"]) for run in runs)
    steps = {run["path"]: next(iter(run["chunks"][chunk].values()))["env_steps"] for run in runs}
    if len(set(steps.values())) > 1:
        raise SystemExit(
            f"the runs reach different env steps at evaluation {chunk}: {steps}; compare runs of "
            f"one batch and evaluation schedule"
        )
    names = list(labels) or ["reference"] + [default_label(r, reference) for r in runs[1:]]
    record = {
        "reference": reference["path"],
        "env": reference["config"]["env"],
        "chunk": chunk,
        "env_steps": steps[reference["path"]],
        "devices": sorted({r["device"] for r in runs}),
        "runs": [],
    }
    for name, run in zip(names, runs):
        at = run["chunks"][chunk]
        success = np.asarray([at[s]["eval_success"] for s in run["seeds"]])
        curve_chunks = [c for c in run["chunks"] if c <= chunk]
        entry = {
            "label": name,
            "path": run["path"],
            "finished": run["finished"],
            "seeds": run["seeds"],
            "success": success.tolist(),
            "mean": float(success.mean()),
            "median": float(np.median(success)),
            "standard_error": float(success.std(ddof=1) / np.sqrt(success.size)) if success.size > 1 else None,
            "base_success_mean": None if run["base_success"] is None else float(np.mean(run["base_success"])),
            "curve_env_steps": [next(iter(run["chunks"][c].values()))["env_steps"] for c in curve_chunks],
            "curve_success": [[run["chunks"][c][s]["eval_success"] for c in curve_chunks] for s in run["seeds"]],
        }
        if run is not reference:
            entry["minus_reference"] = common.welch(
                entry["success"], [reference["chunks"][chunk][s]["eval_success"] for s in reference["seeds"]]
            )
        record["runs"].append(entry)
    return record


def plot(record: dict, path: Path) -> None:
    plt = common.pyplot()
    fig, (ax_seeds, ax_curve) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [1, 1.4]})
    rng = np.random.default_rng(0)
    for i, run in enumerate(record["runs"]):
        y = np.asarray(run["success"])
        ax_seeds.scatter(i + rng.uniform(-0.12, 0.12, y.size), y, s=20, alpha=0.6, color=f"C{i}")
        ax_seeds.errorbar(i + 0.25, run["mean"], yerr=run["standard_error"] or 0.0, fmt="o", color="k", capsize=4)
        text = f"{run['mean']:.3f} (n={y.size})"
        if "minus_reference" in run:
            d = run["minus_reference"]
            text += f"\n{d['difference']:+.3f}" + (
                f" ± {d['standard_error']:.3f}, p={d['p_value']:.2f}" if d["standard_error"] is not None else ""
            )
        ax_seeds.annotate(text, (i + 0.3, run["mean"]), fontsize=8, va="center")
        curves = np.asarray(run["curve_success"])
        n = curves.shape[0]  # seeds
        steps = np.asarray(run["curve_env_steps"][: curves.shape[1]])
        mean = curves.mean(0)
        se = curves.std(0, ddof=1) / np.sqrt(n) if n > 1 else np.zeros_like(mean)
        ax_curve.plot(steps, mean, marker="o", ms=3, color=f"C{i}", label=f"{run['label']} (n={n})")
        ax_curve.fill_between(steps, mean - se, mean + se, color=f"C{i}", alpha=0.2)
    base = record["runs"][0]["base_success_mean"]
    if base is not None:  # a stopped run has no results.json, so no row of its base alone
        ax_curve.axhline(base, color="k", ls="--", label="prior alone")
    ax_seeds.set_xticks(range(len(record["runs"])), [r["label"].replace(", ", "\n") for r in record["runs"]])
    ax_seeds.set_xlim(-0.5, len(record["runs"]) - 0.1)
    ax_seeds.set_ylabel("evaluation success per seed")
    ax_seeds.set_title("each seed, and the mean ± standard error")
    ax_curve.set_xlabel("env steps per seed")
    ax_curve.set_ylabel("evaluation success")
    ax_curve.set_title("mean over seeds ± standard error")
    ax_curve.legend(fontsize=8)
    devices = [d for d in record["devices"] if d != "?"]  # a stopped run has no results.json to name it
    fig.suptitle(
        f"{record['env']}, success at {record['env_steps'] / 1e6:.2f}M env steps per seed"
        + (f", {', '.join(devices)}" if devices else "")
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: Args) -> None:
    record = compare(args.runs, args.labels)
    print(f"{record['env']}: success at evaluation {record['chunk']} ({record['env_steps']:,} env steps per seed)")
    for run in record["runs"]:
        line = (
            f"{run['label']}: {run['mean']:.3f} mean, {run['median']:.3f} median over {len(run['seeds'])} seeds"
            f"{'' if run['finished'] else ' (stopped)'}"
        )
        if "minus_reference" in run:
            d = run["minus_reference"]
            line += f"; minus reference {d['difference']:+.3f}"
            if d["standard_error"] is not None:
                line += f" ± {d['standard_error']:.3f} (Welch p = {d['p_value']:.2f})"
        print(line)
    out = Path(args.out)
    common.write_json(out, "compare_runs", record)
    plot(record, out / "compare_runs.png")
    print(f"wrote {out / 'compare_runs'}.json and .png")


if __name__ == "__main__":
    main(common.cli(Args))
