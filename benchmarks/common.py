"""What the benchmarks share: timing (interleaved, so load drifts hit every variant alike), the run's
environment record (device, versions, machine load), peak device memory, and JSON/PNG output."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import statistics
import time
import warnings
from collections.abc import Callable
from typing import Any

ROOT = pathlib.Path(__file__).resolve().parents[1]

import jax  # noqa: E402


def machine() -> dict:
    """Device, versions and how loaded the host was (1-min load average over its core count)."""
    device = jax.devices()[0]
    import mujoco

    return {
        "device": f"{device.platform}:{device.device_kind}",
        "device_count": jax.device_count(),
        "jax_version": jax.__version__,
        "mujoco_version": mujoco.__version__,
        "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def machine_line(m: dict) -> str:
    """How a table's markdown names the machine() it ran on: "Device D, load L at start on N cores"."""
    return f"Device {m['device']}, load {m['load_average_1min']} at start on {m['cpu_count']} cores"


def peak_memory_bytes() -> int | None:
    """Peak bytes in use on the first device since start (None on CPU, which reports no stats)."""
    stats = jax.devices()[0].memory_stats()
    return int(stats["peak_bytes_in_use"]) if stats and "peak_bytes_in_use" in stats else None


def block(x: Any) -> Any:
    return jax.block_until_ready(x)


def time_call(f: Callable[[], Any]) -> float:
    t = time.perf_counter()
    block(f())
    return time.perf_counter() - t


def interleaved(variants: dict[str, Callable[[], Any]], rounds: int) -> dict[str, dict]:
    """Calls each variant once to compile and warm, then `rounds` times in turn (A, B, A, B, ...).
    Returns per variant the first call's seconds (compile + run), every timed call and their median."""
    first = {name: time_call(f) for name, f in variants.items()}
    times: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(rounds):
        for name, f in variants.items():
            times[name].append(time_call(f))
    return {
        name: {"first_call_s": first[name], "times_s": times[name], "median_s": statistics.median(times[name])}
        for name in variants
    }


def welch(a, b) -> dict:
    """Mean of `a` less mean of `b` (per-seed results of two groups), its standard error with each group's
    own spread, and Welch's two-sided t-test p value (None where a side has a single value)."""
    import numpy as np
    from scipy import stats  # a dependency of jax

    a, b = np.asarray(a, float), np.asarray(b, float)
    if min(a.size, b.size) < 2:
        return {"difference": float(a.mean() - b.mean()), "standard_error": None, "p_value": None}
    se = float(np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size))
    if se == 0:
        p = 1.0 if a.mean() == b.mean() else 0.0
    else:
        with warnings.catch_warnings():  # scipy warns of cancellation when one group has no spread: exact then
            warnings.simplefilter("ignore", RuntimeWarning)
            p = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
    return {"difference": float(a.mean() - b.mean()), "standard_error": se, "p_value": p}


def write_json(out: pathlib.Path, name: str, record: dict) -> pathlib.Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")  # written whole, then renamed: a cut-off run never leaves half a file
    tmp.write_text(json.dumps(record, indent=2, default=_jsonable))
    os.replace(tmp, path)
    return path


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x):
        return dataclasses.asdict(x)
    if hasattr(x, "tolist"):
        return x.tolist()
    return str(x)


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def train_config(**fields):
    """TrainConfig(**fields) with the task's own defaults filled in (rlfd.config.resolve where it exists:
    episode_length 0 means the task's horizon), as train.py runs it."""
    import math

    from rlfd import config as config_lib

    if "num_envs" in fields and "num_minibatches" not in fields:  # tiny batches: minibatches that divide them
        fields["num_minibatches"] = math.gcd(config_lib.TrainConfig.num_minibatches, fields["num_envs"])
    return config_lib.resolve(config_lib.TrainConfig(**fields))


def residual_env(config, physics: str = "mjx"):
    """The run's residual env (rlfd.experiment.build), its task on the given physics backend.
    The prior is fit once on the MJX task either way, so both backends drive the same prior."""
    import envs
    from rlfd.experiment import build

    experiment = build(config)
    if physics == "mjx":
        return experiment.env
    task = envs.make(config.env, dense_reward=config.dense_reward, physics=physics)
    return dataclasses.replace(experiment.env, env=task)


def cli(args_class):
    """The script's arguments (tyro), after the command line's XLA CPU setting (rlfd.cli), which must be
    made before JAX starts its CPU backend."""
    import tyro

    from rlfd.cli import set_xla_cpu_flags

    set_xla_cpu_flags()
    return tyro.cli(args_class)
