"""Training over several devices and hosts with JAX's own sharding (GSPMD), not pmap.

The devices form a 2-D mesh ('seed', 'env'): a sweep's seeds are split over the 'seed' axis and each
seed's env batch over the 'env' axis. The rule: the seed axis takes gcd(seeds, devices) devices, the
env axis the rest, e.g. 4 devices run 1 seed as 1 x 4 (env-sharded), 2 seeds as 2 x 2, 4 or 8 seeds
as 4 x 1 (one seed per device, no communication inside a seed), 3 seeds as 1 x 4. Parameters,
optimiser and normaliser state are replicated within a seed; the env states (and, in `PPO.update`,
the rollout and its minibatches) are split over 'env', so every gradient and normaliser statistic is
the mean over the whole batch, reduced across devices by XLA: the same numbers as one device up to
the order of float sums.

Several hosts: `initialize_distributed` (`train.py --coordinator HOST:PORT --num-processes N
--process-id I`) runs `jax.distributed.initialize` before anything touches a device; the mesh then
spans every process's devices (`jax.devices()`), each process holds only its own devices' shards, and
the host reads only replicated outputs (metrics, the exported policy).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rlfd.config import ConfigError, TrainConfig

SEED_AXIS = "seed"
ENV_AXIS = "env"


def mesh_shape(num_devices: int, seeds: int) -> tuple[int, int]:
    """(seed devices, env devices) for `seeds` seeds on `num_devices` devices (see the module doc)."""
    seed_devices = math.gcd(seeds, num_devices)
    return seed_devices, num_devices // seed_devices


def make_mesh(num_devices: int, seeds: int, devices: list | None = None) -> Mesh:
    """The ('seed', 'env') mesh over the first `num_devices` of `devices` (default: all, every process's).
    Row-major: a seed's env devices are consecutive ones, on one host while they fit there, so the
    per-minibatch gradient all-reduce stays on the host's interconnect."""
    devices = jax.devices() if devices is None else devices
    grid = np.asarray(devices[:num_devices]).reshape(mesh_shape(num_devices, seeds))
    # Auto axes: XLA propagates the shardings from the inputs and constraints (not jax's explicit mode).
    return Mesh(grid, (SEED_AXIS, ENV_AXIS), axis_types=(jax.sharding.AxisType.Auto,) * 2)


def num_devices(config: TrainConfig) -> int:
    """The devices a run uses: --devices, or 0 for all of them (all processes')."""
    return config.devices or jax.device_count()


def validate_devices(config: TrainConfig, available: int, process_count: int = 1) -> None:
    """ConfigError (one line) unless the run fits `available` devices: the env axis must split each
    seed's batch and every minibatch into whole envs per device."""
    n = config.devices or available
    if config.devices > available:
        raise ConfigError(
            f"--devices {config.devices}: only {available} available; valid: 1 to {available}, or 0 for all"
        )
    if process_count > 1 and n != available:
        raise ConfigError(
            f"--devices {config.devices}: with {process_count} processes a run uses every "
            f"process's devices; valid: 0 or {available}"
        )
    seed_devices, env_devices = mesh_shape(n, config.seeds)
    layout = f"(mesh seed x env = {seed_devices} x {env_devices} for --seeds {config.seeds} on {n} devices)"
    if config.num_envs % env_devices:
        raise ConfigError(
            f"--num-envs {config.num_envs} does not split over the {env_devices} devices of the env "
            f"axis {layout}; use a multiple of {env_devices}, or other --devices / --seeds"
        )
    minibatch = config.num_envs // config.num_minibatches
    if minibatch % env_devices:
        raise ConfigError(
            f"--num-envs {config.num_envs} / --num-minibatches {config.num_minibatches} = {minibatch} "
            f"envs per minibatch do not split over the {env_devices} devices of the env axis "
            f"{layout}; use a --num-envs that is a multiple of "
            f"{config.num_minibatches * env_devices}, fewer --num-minibatches, or other --devices"
        )


def initialize_distributed(config: TrainConfig) -> None:
    """`jax.distributed.initialize` for a run over several processes (hosts); nothing for one process.
    It returns once every process has connected, so all have passed their command-line checks."""
    if config.num_processes > 1:
        jax.distributed.initialize(
            coordinator_address=config.coordinator, num_processes=config.num_processes, process_id=config.process_id
        )


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def seed_sharding(mesh: Mesh) -> NamedSharding:
    """Arrays with a leading seed axis (keys, per-seed parameters and scalars)."""
    return NamedSharding(mesh, PartitionSpec(SEED_AXIS))


def train_state_shardings(state: Any, mesh: Mesh) -> Any:
    """Shardings for a seed-batched TrainState (arrays or ShapeDtypeStructs, leaves [seed, ...]):
    env states [seed, env, ...] split over both axes, everything else over seeds only."""
    per_env = NamedSharding(mesh, PartitionSpec(SEED_AXIS, ENV_AXIS))
    shardings = jax.tree.map(lambda _: seed_sharding(mesh), state)
    return shardings.replace(env_state=jax.tree.map(lambda _: per_env, state.env_state))


def constrain_envs(tree: Any, mesh: Mesh | None, axis: int = 0) -> Any:
    """Inside a (per-seed) traced function: keep `axis` of every leaf split over the mesh's env axis.
    Nothing without a mesh or with one env device. Under `jax.vmap(..., spmd_axis_name='seed')` the
    seed axis is added in front."""
    if mesh is None or mesh.shape[ENV_AXIS] == 1:
        return tree
    spec = NamedSharding(mesh, PartitionSpec(*([None] * axis), ENV_AXIS))
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, spec), tree)


def gather_envs(tree: Any, mesh: Mesh | None) -> Any:
    """Inside a (per-seed) traced function: every leaf whole on each of the seed's env devices."""
    if mesh is None or mesh.shape[ENV_AXIS] == 1:
        return tree
    spec = NamedSharding(mesh, PartitionSpec())
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, spec), tree)


def env_axis_divides(mesh: Mesh | None, size: int) -> bool:
    return mesh is not None and size % mesh.shape[ENV_AXIS] == 0


def put(array: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """A host array (the same on every process) as a global array: each process fills only its own
    devices' shards, which is what works with several processes."""
    array = np.asarray(array)
    return jax.make_array_from_callback(array.shape, sharding, lambda index: array[index])


_barriers = 0


def barrier(name: str, timeout_s: int = 1800) -> None:
    """Waits until every process gets here (nothing with one process). Called before the first run of
    freshly compiled programs: gloo (the CPU collectives) gives the other processes only 30 s to join a
    collective, and compile times of busy hosts differ by more. The coordination service's barrier,
    as jax's own array serialisation uses it."""
    global _barriers
    if jax.process_count() > 1:
        from jax._src import distributed

        _barriers += 1
        client = getattr(distributed.global_state, "client", None)
        if client is None or not hasattr(client, "wait_at_barrier"):  # a jax without it: a (gloo) collective
            from jax.experimental import multihost_utils

            return multihost_utils.sync_global_devices(name)
        client.wait_at_barrier(f"rlfd-{name}-{_barriers}", timeout_in_ms=timeout_s * 1000)


def is_main_process() -> bool:
    """Only process 0 writes a run's outputs (every process saves its shards of a checkpoint)."""
    return jax.process_index() == 0
