"""Orbax checkpoints of the whole TrainState between compiled chunks (atomic: orbax writes to a
temporary directory and renames it when complete). A save returns once the state is copied off the
device; orbax writes it in a background thread while the next chunk trains."""

from __future__ import annotations

import contextlib
import logging
import pathlib
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp


def _nonempty_leaves(tree: Any) -> dict[str, Any]:
    """Orbax refuses zero-size arrays (MJX data has some, e.g. `act` without actuators): save the
    others by their index in the flattened tree, and rebuild the empty ones from the template."""
    return {str(i): leaf for i, leaf in enumerate(jax.tree.leaves(tree)) if leaf.size > 0}


def _zeros_like(leaf: Any) -> jax.Array:
    """An empty leaf rebuilt with the template's sharding (a compiled chunk takes only its own shardings);
    built per process from its own shards, as a state spread over several processes needs."""
    sharding = getattr(leaf, "sharding", None)
    if sharding is None:
        return jnp.zeros(leaf.shape, leaf.dtype)
    return jax.make_array_from_callback(leaf.shape, sharding, lambda index: np.zeros(leaf.shape, leaf.dtype)[index])


@contextlib.contextmanager
def _quiet_absl():
    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


def _reason(e: Exception) -> str:
    """The exception's type and its message's first line; a message that is only an object's repr (some
    orbax errors carry a bound method as their message) is left out."""
    text = str(e).strip()
    first = text.splitlines()[0][:200] if text else ""
    return f"{type(e).__name__}: {first}" if first and not first.startswith("<") else type(e).__name__


class Checkpointer:
    """Keeps the last `max_to_keep` chunks of a run under `directory`.

    `save` is asynchronous: the write of one checkpoint overlaps the next chunk (waited for, a save of a
    2048-env MJX state took 0.19 s of each chunk on an H200, docs/performance.md §2.2). The next save,
    every query of the directory (`latest_step`, `all_steps`, `restore`) and `close` wait for the write
    in flight, so what they see is finished; a process killed mid-write leaves the previous checkpoint,
    and orbax's temporary directory, which no step lists.
    """

    def __init__(self, directory: str | pathlib.Path, max_to_keep: int = 2):
        self.directory = pathlib.Path(directory).absolute()
        with _quiet_absl():  # a damaged checkpoint's metadata is reported where it is restored, once
            self._manager = ocp.CheckpointManager(
                self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
            )

    def save(self, step: int, state: Any, metadata: dict | None = None) -> None:
        args = {"state": ocp.args.StandardSave(_nonempty_leaves(state))}
        if metadata is not None:
            args["metadata"] = ocp.args.JsonSave(metadata)
        self._manager.save(step, args=ocp.args.Composite(**args))  # waits for the previous one first

    def wait(self) -> None:
        """Blocks until the checkpoint being written (if any) is complete on disk."""
        self._manager.wait_until_finished()

    def latest_step(self) -> int | None:
        self.wait()
        return self._manager.latest_step()

    def restore(self, like: Any, step: int | None = None) -> tuple[Any, dict | None]:
        """The state saved at `step` (default: latest), shaped like `like` (an abstract or real state)."""
        self.wait()
        step = self._manager.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _nonempty_leaves(like))
        restored = self._manager.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract), metadata=ocp.args.JsonRestore())
        )
        leaves, treedef = jax.tree.flatten(like)
        saved = restored["state"]
        leaves = [saved[str(i)] if str(i) in saved else _zeros_like(leaf) for i, leaf in enumerate(leaves)]
        return jax.tree.unflatten(treedef, leaves), restored["metadata"]

    def latest_metadata(self) -> dict:
        """The JSON metadata (config, chunk) of the newest checkpoint whose metadata reads."""
        for step in reversed(self.all_steps()):
            try:
                with _quiet_absl():
                    args = ocp.args.Composite(metadata=ocp.args.JsonRestore())
                    return self._manager.restore(step, args=args)["metadata"]
            except Exception:  # a damaged checkpoint: the one before may be whole
                continue
        raise FileNotFoundError(f"no readable checkpoint metadata in {self.directory}")

    def all_steps(self) -> list[int]:
        self.wait()
        return sorted(self._manager.all_steps())

    def restore_latest_good(self, like: Any) -> tuple[Any, dict, int]:
        """The newest checkpoint that restores; a corrupt or partial one is reported and skipped."""
        steps = self.all_steps()
        if not steps:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        for step in reversed(steps):
            try:
                with _quiet_absl():  # orbax logs each parse failure itself; the warning below says it once
                    state, metadata = self.restore(like, step)
                return state, metadata, step
            except Exception as e:  # orbax raises many types for a damaged directory
                print(
                    f"warning: checkpoint {step} in {self.directory} is unreadable ({_reason(e)}); "
                    f"trying the previous one",
                    file=sys.stderr,
                )
        raise FileNotFoundError(f"no readable checkpoint in {self.directory} (tried steps {steps})")

    def close(self) -> None:
        self._manager.close()  # waits for the write in flight

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
