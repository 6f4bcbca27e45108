"""What a run leaves behind: results.json, metrics.jsonl and learning_curve.png."""

from __future__ import annotations

import json
import os
import pathlib
import tempfile
from typing import Any

import numpy as np


def write_json_atomic(path: pathlib.Path, obj: Any) -> None:
    """Writes to a temporary file and renames it, so a crash never leaves half a file."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2)
    os.replace(tmp, path)


def append_jsonl(path: pathlib.Path, rows: list[dict]) -> None:
    with open(path, "a") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")


def read_jsonl(path: pathlib.Path) -> list[dict]:
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def plot_learning_curves(rows: list[dict], base_success: list[float], path: pathlib.Path, title: str) -> None:
    """Evaluation success (mean and min-max band over seeds) against env steps and wall time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = sorted({r["seed"] for r in rows})
    by_seed = {s: [r for r in rows if r["seed"] == s] for s in seeds}
    n = min(len(v) for v in by_seed.values())
    steps = np.array([r["env_steps"] for r in by_seed[seeds[0]][:n]])
    wall = np.array([r["wall_time_s"] for r in by_seed[seeds[0]][:n]])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for key, label, color in [("eval_success", "residual (deterministic eval)", "C0"),
                              ("train_success", "training episodes (stochastic)", "C1")]:
        values = np.array([[r[key] for r in by_seed[s][:n]] for s in seeds])
        mean = values.mean(0)
        for ax, x in zip(axes, [steps, wall]):
            ax.plot(x, mean, color=color, label=label, marker="o", ms=3)
            if len(seeds) > 1:
                ax.fill_between(x, values.min(0), values.max(0), color=color, alpha=0.2)
    for ax, xlabel in zip(axes, ["env steps (per seed)", "wall time incl. compile (s)"]):
        ax.axhline(float(np.mean(base_success)), color="k", ls="--", label="prior alone")
        ax.set_xlabel(xlabel)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate")
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle(f"{title} ({len(seeds)} seed{'s' if len(seeds) > 1 else ''}; band: min-max)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
