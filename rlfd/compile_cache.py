"""JAX's persistent compilation cache, as train.py uses it: on by default, in the user's cache directory.

A second launch of the same config (any seed: seeds are data, not part of a program) loads its compiled
programs from the cache instead of compiling them; tracing and lowering still run. `enable` is called by
the command line before anything compiles; `record` is what results.json logs. Importing this module
changes nothing.
"""

from __future__ import annotations

import os
import pathlib
import threading

# Compiles at least this long are written to the cache (JAX's default: 1 s, which leaves out the
# prior's and the policy export's small programs, each a fraction of a second on a GPU but several of them).
MIN_COMPILE_TIME_S = 0.2
_EVENTS = {"/jax/compilation_cache/cache_hits": "hits", "/jax/compilation_cache/cache_misses": "writes"}
_counts: dict[str, int] = {}
_lock = threading.Lock()


def default_dir() -> pathlib.Path:
    """$XDG_CACHE_HOME/rlfd/jax, or ~/.cache/rlfd/jax."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "rlfd" / "jax"


def _count(event: str, **kwargs) -> None:
    name = _EVENTS.get(event)
    if name is not None:
        with _lock:
            _counts[name] += 1


def enable(on: bool = True) -> dict:
    """Turns the persistent cache on in `default_dir()`, unless a directory is already set (the
    JAX_COMPILATION_CACHE_DIR environment variable, or jax.config), which is then kept; `on=False` turns
    it off for this process, a directory set by the environment included. Call before the first
    compile. Also counts, from here on, the programs loaded from the cache and those written to it
    (`record`). Returns `record()`."""
    import jax

    if not on:
        jax.config.update("jax_enable_compilation_cache", False)
        return record()
    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", str(default_dir()))
    if jax.config.jax_persistent_cache_min_compile_time_secs > MIN_COMPILE_TIME_S:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    with _lock:
        first = not _counts
        if first:
            _counts.update({name: 0 for name in _EVENTS.values()})
    if first:
        jax.monitoring.register_event_listener(_count)
    return record()


def record() -> dict:
    """Whether the persistent cache is on and its directory; with `enable` called, the programs this
    process loaded from it (`hits`) and compiled and wrote to it (`writes`) so far (else None)."""
    import jax

    directory = jax.config.jax_compilation_cache_dir
    on = bool(directory) and bool(jax.config.jax_enable_compilation_cache)
    with _lock:
        counts = {name: _counts.get(name) for name in _EVENTS.values()}
    return {"on": on, "dir": str(directory) if on else None, **counts}
