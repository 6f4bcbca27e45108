"""JAX's persistent compilation cache, as train.py uses it: on by default, in the user's cache directory.

A second launch of the same config (any seed: seeds are data, not part of a program) loads its compiled
programs from the cache instead of compiling them; tracing and lowering still run. `enable` is called by
the command line before anything compiles; `record` is what results.json logs. Importing this module
changes nothing.

JAX never writes a program with host callbacks to that cache (an insertion task on MuJoCo's C engine,
envs/c_physics.py, calls back into it every physics step), so every run of such a task would compile its
programs again. `compile_reusing` keeps them for the process instead: a run whose lowered program is the
text of one compiled before, with the same host engine, reuses that executable (in-process sweeps,
resumes, the evaluations of a benchmark's rows).
"""

from __future__ import annotations

import collections
import hashlib
import os
import pathlib
import re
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


# The custom calls that JAX lowers a Python host callback to (pure_callback, io_callback, debug.print).
_HOST_CALLBACK = re.compile(r"xla_(ffi_)?(partitioned_)?python_\w*callback")
# key -> (in_tree, out_tree, compiled), the most recently used last; at most REUSE_LIMIT are kept.
REUSE_LIMIT = 32
_reused: collections.OrderedDict[tuple, tuple] = collections.OrderedDict()
_reused_lock = threading.Lock()


def has_host_callback(lowered) -> bool:
    """Whether a lowered program calls back into Python (JAX then never caches it on disk)."""
    return bool(_HOST_CALLBACK.search(lowered.as_text()))


def compile_reusing(
    lowered, options: dict | None = None, host_callback_key: str | None = None, devices: tuple[int, ...] = ()
):
    """`lowered.compile(options)`, or, for a program with host callbacks, the executable this process
    compiled before from the same lowered text, input and output trees, options and devices (of the
    REUSE_LIMIT used last).

    Args:
      lowered: a `jax.stages.Lowered`.
      options: XLA compiler options (as `Lowered.compile` takes them).
      host_callback_key: the content key of the one host engine the program's callbacks call (an env's
        `host_callback_key`): the old executable calls the engine it was compiled with, which is correct
        only where that engine is the same (envs/c_physics.shared). None: a program with host callbacks
        is compiled afresh.
      devices: the ids of the devices it runs on (the mesh's), in order.

    Returns:
      (the compiled program, whether it was reused).
    """
    text = lowered.as_text() if host_callback_key is not None else ""
    if not _HOST_CALLBACK.search(text):
        return lowered.compile(options), False  # no callbacks: JAX's own caches serve it
    key = (hashlib.sha256(text.encode()).hexdigest(), host_callback_key, repr(sorted((options or {}).items())), devices)
    with _reused_lock:
        hit = _reused.get(key)
        if hit is not None:
            _reused.move_to_end(key)
    if hit is not None and hit[0] == lowered.in_tree and hit[1] == lowered.out_tree:
        return hit[2], True
    compiled = lowered.compile(options)
    with _reused_lock:
        _reused[key] = (lowered.in_tree, lowered.out_tree, compiled)
        while len(_reused) > REUSE_LIMIT:
            _reused.popitem(last=False)
    return compiled, False


def env_compiler_options(env, backend: str | None = None) -> dict:
    """The XLA options a program that runs `env` compiles with on `backend` (None: JAX's default backend):
    the task's `cpu_compiler_options` (envs.base.MjxEnv) on a CPU, none elsewhere."""
    import jax

    if (backend or jax.default_backend()) != "cpu":
        return {}
    return dict(getattr(getattr(env, "unwrapped", env), "cpu_compiler_options", None) or {})


def jit_for(env, fn, static_argnums: tuple[int, ...] = (), options: dict | None = None):
    """`jax.jit(fn, static_argnums=...)` whose programs compile with `env_compiler_options(env)`, updated
    by `options` (XLA option names, e.g. {"xla_backend_optimization_level": 2}): one executable per value
    of the static arguments and shapes and dtypes of the others. Without options it is `jax.jit`'s own
    function."""
    import jax
    import numpy as np

    jitted = jax.jit(fn, static_argnums=static_argnums)
    options = {**env_compiler_options(env), **(options or {})}
    if not options:
        return jitted
    executables: dict[tuple, object] = {}

    def call(*args):
        dynamic = [a for i, a in enumerate(args) if i not in static_argnums]
        leaves, tree = jax.tree.flatten(dynamic)
        avals = tuple((np.shape(x), jax.numpy.result_type(x), getattr(x, "weak_type", False)) for x in leaves)
        key = (tuple(args[i] for i in static_argnums), tree, avals)
        if key not in executables:
            executables[key] = jitted.lower(*args).compile(options)
        return executables[key](*dynamic)

    return call
