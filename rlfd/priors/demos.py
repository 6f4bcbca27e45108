"""Demonstration files: what a DMP prior is fit to, as `.npz` with `times` (T,), `positions` (T, 3)
and `quaternions` (T, 4, wxyz). Every run saves the demo it used, so a prior can be refit exactly,
and `--demo FILE` fits the prior to a demonstration of your own (teleoperation, another expert)."""

from __future__ import annotations

import pathlib
import zipfile

import numpy as np

from rlfd.config import ConfigError

KEYS = ("times", "positions", "quaternions")


class DemoError(ConfigError):
    """A demonstration file is missing or malformed; the message names the file and the problem."""


def save_demo(path: str | pathlib.Path, demo: dict) -> None:
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez(tmp, **{k: np.asarray(demo[k], np.float64) for k in KEYS})
    tmp.replace(path)  # atomic: a crash never leaves half a demo


def load_demo(path: str | pathlib.Path) -> dict[str, np.ndarray]:
    """The demo in `path`, checked: shapes, finite values, increasing times, unit quaternions."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise DemoError(f"demo file {path} is a directory; give the .npz file (times, positions, quaternions)")
    if not path.is_file():
        raise DemoError(f"demo file {path} does not exist")
    if not zipfile.is_zipfile(path):
        raise DemoError(
            f"demo file {path} is not an .npz archive (np.savez writes one, with times, positions, quaternions)"
        )
    try:
        with np.load(path, allow_pickle=False) as f:
            missing = [k for k in KEYS if k not in f.files]
            if missing:
                raise DemoError(f"demo file {path} lacks {missing}; it has {sorted(f.files)}, needs {list(KEYS)}")
            demo = {k: np.asarray(f[k], np.float64) for k in KEYS}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise DemoError(f"demo file {path} is not a readable .npz ({type(e).__name__}: {e})") from None
    t, p, q = demo["times"], demo["positions"], demo["quaternions"]
    n = t.shape[0] if t.ndim == 1 else -1
    if n < 10 or p.shape != (n, 3) or q.shape != (n, 4):
        raise DemoError(
            f"demo file {path}: need times (T,), positions (T, 3), quaternions (T, 4) with T >= 10; "
            f"got {t.shape}, {p.shape}, {q.shape}"
        )
    for k, v in demo.items():
        if not np.all(np.isfinite(v)):
            raise DemoError(
                f"demo file {path}: {k} holds NaN or Inf (first at row {np.argwhere(~np.isfinite(v))[0][0]})"
            )
    if np.any(np.diff(t) <= 0):
        raise DemoError(f"demo file {path}: times must increase strictly (row {int(np.argmax(np.diff(t) <= 0)) + 1})")
    norms = np.linalg.norm(q, axis=1)
    if np.max(np.abs(norms - 1)) > 1e-3:
        raise DemoError(
            f"demo file {path}: quaternions must be unit (wxyz); row {int(np.argmax(np.abs(norms - 1)))} "
            f"has norm {norms[np.argmax(np.abs(norms - 1))]:.4f}"
        )
    if np.max(np.abs(norms - 1)) > 1e-6:  # renormalise only what is visibly off: saved demos refit bit-exactly
        demo["quaternions"] = q / norms[:, None]
    return demo
