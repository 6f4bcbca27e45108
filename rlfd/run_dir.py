"""A run's output directory, held by one writer for the whole run, and the signals that stop a run cleanly.

`RunDirectory(out)` checks that `out` can be a directory we write (not a file, nothing under a file, a
writable parent), creates it and takes an exclusive `flock` on `out/.lock`, which holds the writer's pid. A
second process is refused naming that pid; the kernel drops the lock when its holder dies, so a killed
run's leftover `.lock` never blocks `--resume`. On a failed start (nothing checkpointed by this launch) the
files this launch wrote are removed, and the directory too if this launch made it.

`StopOnSignal()` turns SIGTERM (what a cloud scheduler sends before preempting) and SIGINT (Ctrl-C) into a
request that the training loop honours between chunks: it finishes the chunk in flight, keeps its
checkpoint and raises `Interrupted`; the CLI prints how to resume and exits with 128 + the signal's number
(143 for SIGTERM, 130 for SIGINT). A second Ctrl-C stops at once.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib
import shutil
import signal
import threading

from rlfd.config import ConfigError

LOCK_NAME = ".lock"


class Interrupted(Exception):
    """A signal stopped the run at a checkpoint. `parts_done`: the chunks' parts checkpointed (0: nothing
    trained), `parts_per_chunk` of them to a chunk (TrainConfig.checkpoints_per_eval)."""

    def __init__(self, signum: int, parts_done: int, total_chunks: int, out: pathlib.Path, parts_per_chunk: int = 1):
        self.signum, self.parts_done, self.total_chunks, self.out = signum, parts_done, total_chunks, out
        name = signal.Signals(signum).name
        chunks, part = divmod(parts_done, parts_per_chunk)
        if parts_done:
            where = (
                f"after chunk {chunks} of {total_chunks}"
                if not part
                else f"after part {part} of {parts_per_chunk} of chunk {chunks + 1} (of {total_chunks})"
            )
            what = f"stopped by {name} {where}; its checkpoint is kept: continue with `python train.py --resume {out}`"
        else:
            what = f"stopped by {name} before the first chunk finished; nothing was trained or kept"
        super().__init__(what)

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def check_writable(out: pathlib.Path, flag: str = "--out") -> None:
    """Raises ConfigError unless `out` is, or can be made, a directory this process writes."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{flag} {out} is a file, not a directory; choose a directory for the run's outputs")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f"{flag} {out}: {parent} is a file, so nothing can be created under it")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {out}: {parent} is not writable by this user; choose another directory")


class RunDirectory:
    """The run directory `out`, held by this process from `__enter__` to `__exit__`.

    Args:
      out: the run's directory (created if absent).
      resume: a resumed run; a failed start then removes nothing.
    """

    def __init__(self, out: str | pathlib.Path, resume: bool = False):
        self.out = pathlib.Path(out)
        self.resume = resume
        self.checkpointed = False  # set by the loop once this launch wrote a checkpoint
        self._fd: int | None = None
        self._created = False
        self._before: set[str] = set()

    def __enter__(self) -> RunDirectory:
        check_writable(self.out)
        self._created = not self.out.exists()
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"--out {self.out}: cannot create it ({e.strerror})") from None
        self._before = {p.name for p in self.out.iterdir()}
        fd = os.open(self.out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ConfigError(
                f"--out {self.out} is being written by another process (pid {holder}, {self.out / LOCK_NAME}); "
                f"wait for it to finish or stop it, or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and not self.resume and not self.checkpointed:
            self._remove_this_launchs_files()
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def _remove_this_launchs_files(self) -> None:
        """A start that failed leaves no half-written run: what this launch added goes (the lock file last)."""
        if self._created:
            shutil.rmtree(self.out, ignore_errors=True)
            return
        for p in self.out.iterdir():
            if p.name not in self._before and p.name != LOCK_NAME:
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


class StopOnSignal:
    """Within the `with` block SIGTERM and SIGINT set `signum` instead of killing the process (main thread
    only; elsewhere the handlers stay as they are). A second SIGINT raises KeyboardInterrupt at once."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict = {}

    def _handle(self, signum, frame):
        if self.signum == signal.SIGINT and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum
        with contextlib.suppress(Exception):
            import sys

            print(
                f"\n{signal.Signals(signum).name} received: stopping at the next checkpoint, or before training "
                "if it has not begun (Ctrl-C again stops at once)",
                file=sys.stderr,
                flush=True,
            )

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()
