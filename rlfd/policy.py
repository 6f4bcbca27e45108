"""Exported policies: the residual's parameters, its observation normaliser, the config and the
demonstration its prior was fit to. They load without any training state (optimiser, env batch, keys).

    import jax
    from rlfd.policy import load_policy

    policy = load_policy("runs/latest")        # a run directory, or its policy/ directory
    env = policy.make_env()                    # the task + prior it was trained on (prior refit from demo.npz)
    state = env.reset(jax.random.PRNGKey(0))
    for _ in range(policy.config.episode_length):
        state = env.step(state, policy.act(state.obs))   # act: jitted, deterministic, batched or not

`act(obs)` returns the residual action in [-1, 1]^k before the composition's clip; the env adds it to the
prior's target (`p_f = p_b + dp`, `Q_f = exp(rho) o Q_b`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
import shutil
from collections.abc import Callable
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
from brax.training.acme import running_statistics

import envs
from rlfd import compile_cache
from rlfd.config import (
    ConfigError,
    EvalConfig,
    ResolvedConfig,
    TrainConfig,
    import_modules,
    resolve,
    validate,
)
from rlfd.priors.demos import save_demo

FORMAT_VERSION = 1
CHECKSUMS = "checksums.json"  # sha256 of every other file, written last and checked on load


def _sha256(path: pathlib.Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def verify_checksums(directory: pathlib.Path) -> None:
    """Raises PolicyError unless every file listed in `directory`/checksums.json is there, unchanged."""
    path = directory / CHECKSUMS
    if not path.is_file():
        raise PolicyError(
            f"{directory} lacks {CHECKSUMS}, the checksums every export writes beside its files; export it again"
        )
    try:
        listed = json.loads(path.read_text())["sha256"]
        assert isinstance(listed, dict) and all(isinstance(v, str) for v in listed.values())
    except (json.JSONDecodeError, KeyError, TypeError, AssertionError):
        raise PolicyError(f"{path} is not a checksum list ({{'sha256': {{file: hex}}}})") from None
    for name, digest in sorted(listed.items()):
        f = directory / name
        if not f.is_file():
            raise PolicyError(f"{f} is listed in {CHECKSUMS} but missing")
        if _sha256(f) != digest:
            raise PolicyError(
                f"{f} does not match its checksum in {CHECKSUMS}: the file changed or was damaged after export; "
                f"export the policy again (or retrain)"
            )


class PolicyError(ConfigError):
    """A policy directory is missing, incomplete or from an unknown format."""


@dataclasses.dataclass(frozen=True)
class LoadedPolicy:
    config: ResolvedConfig
    act: Callable[[jax.Array], jax.Array]
    metadata: dict[str, Any]
    directory: pathlib.Path
    msvf_policy: Any = None  # the exported MSVF of an msvf base
    env: Any = None  # the residual env already built for it (a transferred policy's), else built on demand

    def make_env(self):
        """The residual env (task + prior) this policy was trained on, with its exported MSVF base."""
        from rlfd.experiment import build

        return self.env if self.env is not None else build(self.config, msvf_policy=self.msvf_policy).env


def export_policy(
    directory: str | pathlib.Path,
    config: TrainConfig,
    normalizer: Any,
    policy_params: Any,
    observation_size: int,
    action_size: int,
    demo: dict | None,
    info: dict,
    msvf_policy: Any = None,
) -> pathlib.Path:
    """Writes `directory` whole or not at all (built beside it, then swapped in). `msvf_policy`: the
    fitted MSVF of an msvf base, saved beside the residual (base.msgpack)."""
    directory = pathlib.Path(directory)
    tmp = directory.with_name(f".{directory.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    params = jax.device_get({"normalizer": flax.serialization.to_state_dict(normalizer), "policy": policy_params})
    (tmp / "params.msgpack").write_bytes(flax.serialization.msgpack_serialize(params))
    if demo is not None:
        save_demo(tmp / "demo.npz", demo)
    meta = {
        "format_version": FORMAT_VERSION,
        "config": dataclasses.asdict(config),
        "observation_size": int(observation_size),
        "action_size": int(action_size),
        **info,
    }
    if msvf_policy is not None:
        base = jax.device_get(flax.serialization.to_state_dict(msvf_policy))
        (tmp / "base.msgpack").write_bytes(flax.serialization.msgpack_serialize(base))
        meta["msvf"] = {
            "hidden": msvf_policy.hidden,
            "layers": msvf_policy.layers,
            "softening": msvf_policy.softening,
            "pullback": msvf_policy.pullback,
        }
    (tmp / "policy.json").write_text(json.dumps(meta, indent=2))
    checksums = {f.name: _sha256(f) for f in sorted(tmp.iterdir())}
    (tmp / CHECKSUMS).write_text(json.dumps({"sha256": checksums}, indent=2))
    old = directory.with_name(f".{directory.name}.old")
    if directory.exists():
        directory.rename(old)
    tmp.rename(directory)
    shutil.rmtree(old, ignore_errors=True)
    return directory


def _policy_dir(path: str | pathlib.Path, flag: str = "--checkpoint") -> pathlib.Path:
    path = pathlib.Path(path)
    if (path / "policy.json").is_file():
        return path
    if (path / "policy" / "policy.json").is_file():
        return path / "policy"
    if not path.exists():
        raise PolicyError(f"{flag} {path} does not exist")
    raise PolicyError(
        f"{flag} {path} holds no exported policy (policy.json or policy/policy.json); "
        f"a run writes one when it finishes: give its --out directory"
    )


def _read_policy_json(directory: pathlib.Path, imports: tuple[str, ...] = ()) -> tuple[dict, TrainConfig]:
    """policy.json's record and its training config, with the modules that register its task imported
    (its own `imports`, then `imports`); PolicyError naming what is wrong with it."""
    path = directory / "policy.json"
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise PolicyError(f"{path} is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise PolicyError(f"{path} holds a {type(meta).__name__}, not the record an export writes (a JSON object)")
    if meta.get("format_version") != FORMAT_VERSION:
        raise PolicyError(
            f"{directory}: policy format {meta.get('format_version')!r}, this code reads {FORMAT_VERSION}"
        )
    missing = [k for k in ("config", "observation_size", "action_size") if k not in meta]
    if missing:
        raise PolicyError(f"{path} lacks {missing}: not a complete export; export the policy again")
    sizes = {k: meta[k] for k in ("observation_size", "action_size")}
    if not isinstance(meta["config"], dict) or not all(isinstance(v, int) and v > 0 for v in sizes.values()):
        raise PolicyError(f"{path}: config must be an object and the sizes positive integers, got {sizes}")
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["config"].items() if k in fields}
    try:
        config = TrainConfig(**values)
    except TypeError as e:
        raise PolicyError(f"{path}: its config does not read ({e})") from None
    try:
        import_modules(config.imports, f"{directory} was trained with --import")
        import_modules(tuple(imports), "--import")
    except ConfigError as e:
        raise PolicyError(str(e)) from None
    if config.env not in envs.names():
        raise PolicyError(
            f"{directory}: trained on task {config.env!r}, which is not registered here (valid: "
            f"{', '.join(envs.names())}); import the module that registers it (train.py eval --import MODULE)"
        )
    if config.base == "dmp":
        if not (directory / "demo.npz").is_file():
            raise PolicyError(f"{directory} lacks demo.npz, the demonstration its DMP prior is fit to")
        config = dataclasses.replace(config, demo=str(directory / "demo.npz"))
    # Its own parameters are loaded: the export it was started from (--init-from) is not needed again.
    return meta, dataclasses.replace(config, resume="", init_from="", out=str(directory))


def load_policy(
    path: str | pathlib.Path, env_config: tuple[str, ...] = (), imports: tuple[str, ...] = ()
) -> LoadedPolicy:
    """The policy exported in `path` (a run directory or a policy directory), with a jitted `act(obs)`.

    Args:
      path: a run directory or its policy/ directory.
      env_config: NAME=VALUE overrides of the task's config on top of those it was trained with (evaluate
        under shifted conditions: larger estimate errors, wider hole ranges).
      imports: modules to import before the task is looked up, besides those the policy was trained with
        (its config's `imports`, imported first).

    Raises:
      PolicyError: the directory is missing, incomplete, changed since export (checksums.json), holds
        parameters that do not match its policy.json or are not finite, a module cannot be imported, or
        its task is not registered.
    """
    directory = _policy_dir(path)
    verify_checksums(directory)
    meta, config = _read_policy_json(directory, imports)
    if env_config:
        config = dataclasses.replace(config, env_config=(*config.env_config, *env_config))
    try:
        validate(config)
    except ConfigError as e:
        raise PolicyError(f"{directory / 'policy.json'}: its config does not validate: {e}") from None
    config = resolve(config)

    act = _deterministic_act(config, meta["observation_size"], meta["action_size"], directory / "params.msgpack")
    msvf_policy = _load_msvf(directory, meta) if config.base == "msvf" else None
    return LoadedPolicy(config=config, act=act, metadata=meta, directory=directory, msvf_policy=msvf_policy)


def restore_sweep(run: pathlib.Path, saved: TrainConfig, step: int | None = None) -> tuple[Any, Any]:
    """Every seed's training state of run `run` (its `saved` config.json) at checkpoint `step` (None: the
    newest kept), stacked over seeds, with the Trainer that gives its shapes, config and env. The checkpoint
    holds the parameters: the export a run was started from (--init-from) is not reread."""
    from rlfd import sharding
    from rlfd.checkpoint import Checkpointer
    from rlfd.training import Trainer, over_seeds

    trainer = Trainer(resolve(dataclasses.replace(saved, resume="", init_from="", out=str(run))))
    like = jax.eval_shape(over_seeds(trainer.learner.init, saved.seeds, sharding.SEED_AXIS), trainer.keys)
    with Checkpointer(pathlib.Path(run) / "checkpoints") as checkpointer:
        state, _ = checkpointer.restore(like, checkpointer.all_steps()[-1] if step is None else step)
    return trainer, state


def load_checkpoint_policy(
    run: str | pathlib.Path,
    seed: int | None = None,
    chunk: int = -1,
    env_config: tuple[str, ...] = (),
    imports: tuple[str, ...] = (),
) -> LoadedPolicy:
    """One seed's policy from a run's checkpoint (mid-run or finished), not only the exported best seed.

    Args:
      run: the run directory (its checkpoints/).
      seed: which seed of the run's sweep (None: its first).
      chunk: the checkpoint written after this chunk, 1-based (-1: the newest one kept, which with
        checkpoints_per_eval > 1 may lie inside a chunk).
      env_config, imports: as for load_policy.

    Raises:
      PolicyError: no such run, seed or kept checkpoint (naming those there are).
    """
    from rlfd.checkpoint import Checkpointer
    from rlfd.training import resumed_config

    run = pathlib.Path(run)
    try:
        saved = resumed_config(str(run))
        import_modules(saved.imports, f"{run} was trained with --import")
        import_modules(tuple(imports), "--import")
    except ConfigError as e:
        raise PolicyError(str(e).replace("--resume", "--checkpoint")) from None
    if saved.base == "dmp" and not saved.demo and (run / "demo.npz").is_file():
        saved = dataclasses.replace(saved, demo=str(run / "demo.npz"))  # the prior the run was fit to
    seeds = [saved.seed + i for i in range(saved.seeds)]
    seed = seeds[0] if seed is None else seed
    if seed not in seeds:
        raise PolicyError(f"--run-seed {seed}: {run} trained seeds {seeds}")
    with Checkpointer(run / "checkpoints") as checkpointer:
        steps = checkpointer.all_steps()  # numbered by the chunks' parts trained before them
    parts = saved.checkpoints_per_eval
    chunks = [s // parts for s in steps if s % parts == 0]
    step = steps[-1] if chunk == -1 else chunk * parts
    if step not in steps:
        raise PolicyError(f"--chunk {chunk}: {run} keeps the checkpoints after chunks {chunks} (-1: the newest)")
    trainer, state = restore_sweep(run, saved, step)
    j = seeds.index(seed)
    normalizer, policy_params = jax.device_get(jax.tree.map(lambda x: x[j], (state.normalizer, state.params.policy)))
    config = trainer.config
    if env_config:
        config = dataclasses.replace(config, env_config=(*config.env_config, *env_config))
        try:
            validate(config)
        except ConfigError as e:
            raise PolicyError(str(e)) from None
        config = resolve(config)
    env = trainer.env
    act = _inference(_networks(config, env.observation_size, env.action_size), normalizer, policy_params)
    chunk_of, part = divmod(step, parts)  # a checkpoint inside a chunk: its part of the next chunk
    meta = {"seed": seed, "chunk": chunk_of, **({"part": part} if part else {})}
    meta["source"] = str(run / "checkpoints" / str(step))
    return LoadedPolicy(config, act, meta, run, msvf_policy=trainer.experiment.base_params)


def _networks(config, observation_size: int, action_size: int):
    """(networks, make_policy) of the learner the run used (rlfd.agents.policy_networks)."""
    from rlfd.agents import policy_networks

    return policy_networks(config, observation_size, action_size)


def _inference(networks, normalizer, policy_params):
    """The jitted deterministic policy of `networks` ((networks, make_policy)) at these parameters."""
    normalizer = jax.tree.map(jnp.asarray, normalizer)
    policy_params = jax.tree.map(jnp.asarray, policy_params)
    inference = networks[1]((normalizer, policy_params), deterministic=True)
    key = jax.random.PRNGKey(0)  # unused by the deterministic policy
    return jax.jit(lambda obs: inference(obs, key)[0])


def _deterministic_act(config, observation_size: int, action_size: int, params_path: pathlib.Path):
    """The jitted deterministic policy of the exported parameters in `params_path`."""
    networks = _networks(config, observation_size, action_size)
    empty_normalizer = running_statistics.init_state(jax.ShapeDtypeStruct((observation_size,), jnp.float32))
    template = {
        "normalizer": flax.serialization.to_state_dict(empty_normalizer),
        "policy": networks[0].policy_network.init(jax.random.PRNGKey(0)),
    }
    params = _restore(params_path, template, "parameter")
    _require_finite(params, params_path)
    normalizer = flax.serialization.from_state_dict(empty_normalizer, params["normalizer"])
    return _inference(networks, normalizer, params["policy"])


def transferred(policy: LoadedPolicy, env: str, env_config: tuple[str, ...] = ()) -> LoadedPolicy:
    """`policy` moved to task `env` as it is (zero-shot transfer): the task's own defaults and base (its
    prior fit to its own expert, not the source's demonstration), with `env_config` overrides only.

    Raises:
      PolicyError: `env` is not a task, its config does not validate, or its observation / action sizes
        differ from the policy's (the message names both).
    """
    from rlfd.experiment import build

    if env not in envs.names():
        raise PolicyError(f"--env {env!r} is not a task; valid: {', '.join(envs.names())}")
    c = policy.config
    target = dataclasses.replace(
        TrainConfig(**{f.name: getattr(c, f.name) for f in dataclasses.fields(TrainConfig)}),
        env=env,
        env_config=tuple(env_config),
        demo="",
        base="",
        episode_length=0,
        num_demos=0,
        init_from="",  # the policy's own parameters are what moves
    )
    try:
        validate(target)
    except ConfigError as e:
        raise PolicyError(f"--env {env}: {e}") from None
    target = resolve(target)
    built = build(target)
    theirs = (policy.metadata["observation_size"], policy.metadata["action_size"])
    ours = (built.env.observation_size, built.env.action_size)
    if theirs != ours:
        raise PolicyError(
            f"--env {env}: its observation / action sizes are {ours[0]} / {ours[1]}, the policy's ({c.env}) "
            f"{theirs[0]} / {theirs[1]}: a policy moves only between tasks of one layout (the insertion family)"
        )
    return dataclasses.replace(policy, config=target, msvf_policy=built.base_params, env=built.env)


def load_policy_params(path: str | pathlib.Path, observation_size: int, action_size: int, config) -> tuple[Any, Any]:
    """(normaliser state, policy params) of the policy exported in `path`, to start a run of `config` on an
    env of these sizes from (--init-from).

    Raises:
      PolicyError: the export is missing, changed or incomplete, was trained by another learner, or its
        observation / action sizes or hidden layers differ from the run's (the message names both).
    """
    directory = _policy_dir(path, "--init-from")
    verify_checksums(directory)
    meta, source = _read_policy_json(directory)
    theirs = (meta["observation_size"], meta["action_size"], tuple(resolve(source).policy_layers))
    ours = (int(observation_size), int(action_size), tuple(config.policy_layers))
    if resolve(source).algo != "ppo":
        raise PolicyError(f"--init-from {path}: trained with --algo {source.algo}; a PPO policy is needed")
    if theirs != ours:
        raise PolicyError(
            f"--init-from {path}: its policy ({source.env}) has observation size {theirs[0]}, action size "
            f"{theirs[1]}, hidden layers {list(theirs[2])}; this run's ({config.env}) {ours[0]}, {ours[1]}, "
            f"{list(ours[2])}: transfer needs the same layout (--policy-hidden sets the layers)"
        )
    networks = _networks(config, observation_size, action_size)
    empty_normalizer = running_statistics.init_state(jax.ShapeDtypeStruct((observation_size,), jnp.float32))
    template = {
        "normalizer": flax.serialization.to_state_dict(empty_normalizer),
        "policy": networks[0].policy_network.init(jax.random.PRNGKey(0)),
    }
    params = _restore(directory / "params.msgpack", template, "parameter")
    _require_finite(params, directory / "params.msgpack")
    return flax.serialization.from_state_dict(empty_normalizer, params["normalizer"]), params["policy"]


def _load_msvf(directory: pathlib.Path, meta: dict):
    from rlfd.priors import msvf

    if "msvf" not in meta or not (directory / "base.msgpack").is_file():
        raise PolicyError(
            f"{directory} lacks base.msgpack, the fitted MSVF its msvf base runs on "
            f"(a run with an msvf base exports it); retrain or export it again"
        )
    sizes = meta["msvf"]
    template = msvf.init_msvf(
        jax.random.PRNGKey(0),
        sizes["hidden"],
        sizes["layers"],
        softening=sizes["softening"],
        pullback=sizes["pullback"],
    )
    base = _restore(directory / "base.msgpack", template, "MSVF")
    _require_finite(base, directory / "base.msgpack")
    return jax.tree.map(jnp.asarray, base)


def _require_finite(tree: Any, path: pathlib.Path) -> None:
    bad = [jax.tree_util.keystr(k) for k, v in jax.tree_util.tree_leaves_with_path(tree) if not np.all(np.isfinite(v))]
    if bad:
        raise PolicyError(
            f"{path}: {len(bad)} parameter array(s) hold NaN or Inf (first {bad[0]}); retrain or re-export"
        )


def _restore(path: pathlib.Path, template: Any, what: str) -> Any:
    """The pytree serialised in `path`, shaped like `template`; a PolicyError naming the file otherwise."""
    try:
        tree = flax.serialization.from_state_dict(template, flax.serialization.msgpack_restore(path.read_bytes()))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise PolicyError(
            f"{path} is unreadable or does not match policy.json ({type(e).__name__}: {str(e)[:200]})"
        ) from None
    shapes_ok = jax.tree.map(lambda a, b: np.shape(a) == np.shape(b), tree, template)
    if not all(jax.tree.leaves(shapes_ok)):
        raise PolicyError(f"{path}: {what} shapes do not match policy.json's sizes")
    return tree


def evaluate_exported(config: EvalConfig) -> dict:
    """`train.py eval`: the exported policy and its base alone on the same fresh episodes, and a video.

    Args:
      config: what to evaluate and where to write it (eval.json, the video).

    Returns:
      The evaluation record (also written as JSON): success rates, metric means, the video's path.
    """
    import time

    from rlfd import evaluation
    from rlfd import results as results_lib

    t_start = time.time()
    if config.run_seed is not None or config.chunk != 0:
        policy = load_checkpoint_policy(
            config.checkpoint, config.run_seed, config.chunk or -1, config.env_config, config.imports
        )
    else:
        policy = load_policy(config.checkpoint, config.env_config, config.imports)
    trained_on = policy.config.env
    if config.env:
        policy = transferred(policy, config.env, config.env_config)
    env = policy.make_env()
    length = policy.config.episode_length
    if config.video:  # fail before evaluating if offscreen rendering is unavailable
        from rlfd.render import make_renderer

        make_renderer(env.unwrapped.mj_model, config.width, config.height).close()
    keys = jax.random.split(jax.random.PRNGKey(config.seed), config.episodes)
    run_eval = compile_cache.jit_for(
        env, lambda keys, zero: evaluation.evaluate(env, policy.act, keys, length, zero), static_argnums=(1,)
    )
    residual = jax.device_get(run_eval(keys, False))
    prior = jax.device_get(run_eval(keys, True))
    out = {
        "policy": str(policy.directory),
        "source": policy.metadata.get("source", "exported policy"),
        "run_seed": policy.metadata.get("seed"),
        "env": policy.config.env,
        "trained_on": trained_on,
        "episodes": config.episodes,
        "seed": config.seed,
        "success_rate": float(residual["success"]),
        "success_rate_se": round(results_lib.standard_error(float(residual["success"]), config.episodes), 4),
        "base_success_rate": float(prior["success"]),
        "metrics": {k: float(v) for k, v in residual.items()},
        "base_metrics": {k: float(v) for k, v in prior.items()},
    }
    if config.video:
        from rlfd.render import render_frames, task_view, write_video

        pose = envs.action_kind(policy.config.env) == "target_pose"

        def keep(s):
            # Markers: the estimated goal and the base's target (pose tasks); the goal itself otherwise.
            goal = s.info.get("goal_pos", jnp.zeros(3))
            goal = jnp.zeros(3).at[: goal.shape[-1]].set(goal)
            return {
                "qpos": s.data.qpos,
                "mocap_pos": s.data.mocap_pos,
                "mocap_quat": s.data.mocap_quat,
                "estimate": s.info.get("goal_estimate_pos", goal),
                "target": (s.info["applied_base_action"][:3] if pose else goal),
                "success": s.metrics["success"],
            }

        def episode(key):  # the reset state, then every control step
            _, (_, _, kept) = evaluation.rollout(env, policy.act, key, length, keep=keep)
            return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), keep(env.reset(key)), kept)

        n = min(config.video_episodes, config.episodes)
        frames = jax.device_get(compile_cache.jit_for(env, jax.vmap(episode))(keys[:n]))
        hold = int(round(0.5 / env.dt))  # half a second on each episode's last frame
        frames = {
            k: np.concatenate([np.concatenate([v[e], np.repeat(v[e][-1:], hold, 0)]) for e in range(n)])
            for k, v in frames.items()
        }
        task = env.unwrapped
        images = render_frames(task.mj_model, frames, config.width, config.height, *task_view(task))
        write_video(config.video, images, fps=1.0 / env.dt)
        import imageio.v2 as imageio

        still = pathlib.Path(config.video).with_suffix(".png")
        imageio.imwrite(still, images[len(images) // (2 * n)])  # mid-first-episode frame, for reports
        out["video"] = {
            "path": str(config.video),
            "frames": int(len(images)),
            "fps": 1.0 / env.dt,
            "episodes": n,
            "still": str(still),
        }
    out["wall_time_s"] = round(time.time() - t_start, 2)
    out["versions"] = results_lib.versions()
    path = pathlib.Path(config.out) if config.out else policy.directory / "eval.json"
    results_lib.write_json_atomic(path, out)
    out["json"] = str(path)
    return out
