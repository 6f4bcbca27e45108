"""What a run leaves behind: results.json, metrics.jsonl and learning_curve.png."""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import pathlib
import platform
import tempfile
import uuid
from typing import Any

import numpy as np

# The packages whose versions decide a run's numbers (constraints.txt pins those the published ones used).
VERSIONED = ("rlfd", "jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "orbax-checkpoint", "numpy")


def versions() -> dict[str, str | None]:
    """Python's and the installed versions of VERSIONED (None: not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def standard_error(rate: float, episodes: int) -> float:
    """The binomial standard error of a success rate measured on `episodes` independent episodes."""
    return math.sqrt(max(rate * (1.0 - rate), 0.0) / episodes) if episodes > 0 else float("nan")


def write_json_atomic(path: pathlib.Path, obj: Any) -> None:
    """Writes to a temporary file and renames it, so a crash never leaves half a file."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2)
    os.chmod(tmp, 0o644)  # mkstemp makes it private; results are for everyone to read
    os.replace(tmp, path)


def write_jsonl_atomic(path: pathlib.Path, rows: list[dict]) -> None:
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.writelines(json.dumps(row) + "\n" for row in rows)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def append_jsonl(path: pathlib.Path, rows: list[dict]) -> None:
    with open(path, "a") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")


def read_jsonl(path: pathlib.Path) -> list[dict]:
    """The rows of a jsonl file; a last line cut short (the process was killed mid-write) is dropped."""
    with open(path) as f:
        lines = [line for line in f.read().split("\n") if line.strip()]
    rows = []
    for i, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i < len(lines) - 1:
                raise ValueError(f"{path}: line {i + 1} is not JSON: {line[:80]!r}") from None
    return rows


def log_tensorboard(writers: dict, rows: list[dict]) -> None:
    """One scalar per metric and seed, against env steps (TensorBoard's x axis)."""
    skip = {"seed", "chunk", "env_steps"}
    for row in rows:
        writer = writers[row["seed"]]
        for k, v in row.items():
            if k not in skip:
                group = "eval" if k.startswith("eval_") else "train" if k.startswith("train_") else "ppo"
                writer.add_scalar(f"{group}/{k}", v, global_step=row["env_steps"])
        writer.flush()


class WandbLogger:
    """One Weights & Biases run for a training run: the config, then every chunk's rows as one step (x axis
    env_steps), each seed's metrics under `seed_S/{eval,train,ppo}/NAME`. The run's id is kept in
    OUT/wandb/run_id, so a resumed run continues the same W&B run."""

    def __init__(self, config, out: pathlib.Path, name: str):
        import dataclasses

        import wandb

        directory = pathlib.Path(out) / "wandb"
        directory.mkdir(parents=True, exist_ok=True)
        id_file = directory / "run_id"
        if not id_file.is_file():
            id_file.write_text(uuid.uuid4().hex[:12])
        self.run = wandb.init(
            project=config.wandb_project,
            mode=config.wandb_mode,
            dir=str(out),
            name=name,
            id=id_file.read_text().strip(),
            resume="allow",
            config=dataclasses.asdict(config),
        )

    def log(self, rows: list[dict]) -> None:
        skip = {"seed", "chunk", "env_steps"}
        values = {}
        for row in rows:
            for k, v in row.items():
                if k not in skip:
                    group = "eval" if k.startswith("eval_") else "train" if k.startswith("train_") else "ppo"
                    values[f"seed_{row['seed']}/{group}/{k}"] = v
        self.run.log({**values, "env_steps": max(r["env_steps"] for r in rows)}, step=rows[0]["chunk"])

    def finish(self, summary: dict | None = None, failed: bool = False) -> None:
        """Ends the W&B run (once; later calls do nothing), with `summary` as its final values."""
        if self.run is None:
            return
        if summary:
            self.run.summary.update(summary)
        self.run.finish(exit_code=1 if failed else 0)
        self.run = None


def plot_learning_curves(
    rows: list[dict],
    base_success: list[float],
    path: pathlib.Path,
    title: str,
    base_return: list[float] | None = None,
    policy_label: str = "residual",
    base_label: str = "prior alone",
) -> None:
    """Success rate (top) and evaluation return (bottom) against env steps (left) and wall time
    including compile (right): mean over seeds, band min-max, the prior alone dashed."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = sorted({r["seed"] for r in rows})
    by_seed = {s: [r for r in rows if r["seed"] == s] for s in seeds}
    n = min(len(v) for v in by_seed.values())
    steps = np.array([r["env_steps"] for r in by_seed[seeds[0]][:n]])
    wall = np.array([r["wall_time_s"] for r in by_seed[seeds[0]][:n]])
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex="col")
    panels = [
        (0, "eval_success", f"{policy_label} (deterministic eval)", "C0"),
        (0, "train_success", "training episodes (stochastic)", "C1"),
        (1, "eval_return", f"{policy_label} (deterministic eval)", "C0"),
    ]
    for row_i, key, label, color in panels:
        if key not in rows[0]:
            continue
        values = np.array([[r[key] for r in by_seed[s][:n]] for s in seeds])
        mean = values.mean(0)
        for ax, x in zip(axes[row_i], [steps, wall]):
            ax.plot(x, mean, color=color, label=label, marker="o", ms=3)
            if len(seeds) > 1:
                ax.fill_between(x, values.min(0), values.max(0), color=color, alpha=0.2)
    for ax in axes[0]:
        ax.axhline(float(np.mean(base_success)), color="k", ls="--", label=base_label)
        ax.set_ylim(-0.02, 1.02)
    if base_return is not None:
        for ax in axes[1]:
            ax.axhline(float(np.mean(base_return)), color="k", ls="--", label=base_label)
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    axes[1, 0].xaxis.set_major_formatter(matplotlib.ticker.EngFormatter())  # 200k, 5M: no overlapping digits
    axes[1, 0].set_xlabel("env steps (per seed)")
    axes[1, 1].set_xlabel("wall time incl. compile (s)")
    axes[0, 0].set_ylabel("success rate")
    axes[1, 0].set_ylabel("evaluation return")
    axes[0, 0].legend(loc="lower right", fontsize=8)
    axes[1, 0].legend(loc="lower right", fontsize=8)
    fig.suptitle(f"{title} ({len(seeds)} seed{'s' if len(seeds) > 1 else ''}; band: min-max)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
