"""The command line: `python train.py [flags]` trains, `python train.py eval --checkpoint DIR` evaluates,
`python train.py irl [flags]` learns a cost from a demonstration (model-based inverse RL).

Parsing (tyro, over rlfd.config's dataclasses), dispatch and exit codes; the work is rlfd.training.train
and rlfd.policy.evaluate_exported. Exit status: 0 done, 2 a user error (one line naming the bad value,
before anything is written), 3 the loss became NaN/Inf (the last good checkpoint is kept), 143 / 130
stopped by SIGTERM / SIGINT at the next checkpoint (after the chunk, or with --checkpoints-per-eval > 1
the part of it, in flight; that checkpoint is kept: `--resume` continues).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import io
import os
import pathlib
import sys

from rlfd import compile_cache

TRAIN_DESCRIPTION = (
    "Train a residual policy by PPO on top of a behavioural prior, in one compiled loop. "
    "Evaluate or film a trained policy with `train.py eval --checkpoint DIR` "
    "(see `train.py eval --help`); learn a cost from the placing demonstration by model-based inverse RL "
    "with `train.py irl` (see `train.py irl --help`)."
)
IRL_DESCRIPTION = (
    "Learn a cost over keypoints from the placing expert's demonstration by model-based inverse RL (a bi-level "
    "loop through a differentiable rollout), then reproduce the demonstration from each start in MJX. Writes "
    "OUT/results.json, OUT/trajectories.png and, with --video, a video of the reproductions."
)
EXIT_USER_ERROR = 2
EXIT_NAN = 3
# XLA CPU flags the command line sets (a flag the user gave in XLA_FLAGS wins):
CPU_FLAGS = {
    # The concurrency-optimised scheduler (jaxlib 0.10.2) can leave a batched peg `mjx.step` at 3072+ envs
    # waiting forever with every thread parked; with it off none hung, at the same speed.
    "--xla_cpu_enable_concurrency_optimized_scheduler": "false",
}


def set_xla_cpu_flags() -> None:
    """Adds CPU_FLAGS to XLA_FLAGS: call before JAX starts its CPU backend. A flag the user gave wins;
    CUDA machines are untouched."""
    flags = os.environ.get("XLA_FLAGS", "")
    cuda = importlib.util.find_spec("jax_plugins") and any(
        importlib.util.find_spec(f"jax_plugins.xla_cuda{v}") for v in (12, 13)
    )
    if cuda:
        return
    for flag, value in CPU_FLAGS.items():
        if flag not in flags:
            flags = f"{flags} {flag}={value}".strip()
    os.environ["XLA_FLAGS"] = flags


def flag_names(config_class) -> list[str]:
    """The flags tyro gives `config_class`'s fields: --field-name, or the name a field's tyro.conf.arg sets."""
    import typing

    hints = typing.get_type_hints(config_class, include_extras=True)
    flags = []
    for f in dataclasses.fields(config_class):
        names = [getattr(m, "name", None) for m in getattr(hints[f.name], "__metadata__", ())]
        flags.append("--" + next((n for n in names if n), f.name).replace("_", "-"))
    return flags


def warn_if_gpu_idle(backend: str) -> None:
    """One warning line where an NVIDIA GPU is present but JAX runs on the CPU (a plain `pip install jax`)."""
    if backend == "cpu" and pathlib.Path("/dev/nvidia0").exists():
        print(
            "warning: an NVIDIA GPU is present but JAX runs on the CPU; install JAX's CUDA wheels with "
            "pip install -e '.[cuda12]' -c constraints.txt (or '.[cuda13]')",
            file=sys.stderr,
        )


def parse(config_class, argv: list[str] | None, prog: str, description: str | None = None, default=None):
    """tyro's parse (over `default`'s values where given), with its boxed error turned into one `error:` line
    (exit 2); --help prints as usual."""
    import difflib

    import tyro

    from rlfd.config import ConfigError

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return tyro.cli(config_class, args=argv, prog=prog, description=description, default=default)
    except SystemExit as e:
        if e.code in (0, None):
            sys.stderr.write(err.getvalue())
            raise
        body = []  # the box's text up to its first divider, on one line
        for line in err.getvalue().splitlines()[1:]:
            text = line.strip().strip("│").strip()
            if text.startswith("─") or line.strip().startswith("╰"):
                break
            body.append(text)
        message = " ".join(" ".join(body).split())
        flags = flag_names(config_class)
        unknown = [a.split("=")[0] for a in (argv or []) if a.startswith("--") and a.split("=")[0] not in flags]
        close = sorted({m for a in unknown for m in difflib.get_close_matches(a, flags, n=2)})
        if "Unrecognized options" in message and close:
            message += f"; did you mean {' or '.join(close)}?"
        raise ConfigError(message + f" (see {prog} --help)") from None


def evaluate(argv: list[str]) -> int:
    """`train.py eval`."""
    from rlfd.config import ConfigError, EvalConfig, validate_eval
    from rlfd.policy import evaluate_exported
    from rlfd.render import RenderError

    config = parse(EvalConfig, argv, "train.py eval")
    validate_eval(config)
    compile_cache.enable(config.compile_cache)  # before the first compile
    try:
        r = evaluate_exported(config)
    except RenderError as e:
        raise ConfigError(str(e)) from None
    video = f"; video {r['video']['path']} ({r['video']['frames']} frames)" if "video" in r else ""
    print(
        f"{r['env']}: success {r['success_rate']:.3f} +- {r['success_rate_se']:.3f} (standard error; prior alone "
        f"{r['base_success_rate']:.3f}) over {r['episodes']} episodes{video}; written to {r['json']}"
    )
    return 0


def irl(argv: list[str]) -> int:
    """`train.py irl`: validate everything, then learn the cost and reproduce."""
    from rlfd.config import ConfigError, IrlConfig, validate_irl
    from rlfd.render import RenderError
    from rlfd.run_dir import check_writable

    config = parse(IrlConfig, argv, "train.py irl", IRL_DESCRIPTION)
    validate_irl(config)
    check_writable(pathlib.Path(config.out))
    if config.video:
        check_writable(pathlib.Path(config.video).parent, "--video")
    compile_cache.enable(config.compile_cache)  # before the first compile
    from rlfd.irl.run import run

    try:
        r = run(config)
    except RenderError as e:
        raise ConfigError(str(e)) from None
    finals = "; ".join(
        f"{name}: {v['final_distance_cm_mean']:.2f} +- {v['final_distance_cm_std']:.2f} cm"
        for name, v in r["results"].items()
    )
    video = f"; video {r['video']['path']}" if "video" in r else ""
    print(
        f"{r['cost']} cost through {r['model']}: final keypoint distance to the expert {finals} "
        f"(std over {config.seeds} seeds){video}; written to {r['json']}"
    )
    return 0


# Flags a resumed run may take anew: where and how this launch runs, not what it trains.
LAUNCH_FIELDS = ("devices", "coordinator", "num_processes", "process_id", "compile_cache", "resume")
# Where a resumed run also logs: the saved choice unless this launch gives one.
LOGGING_FIELDS = ("tensorboard", "wandb_project", "wandb_mode")


FLAG_FIELDS = {"import": "imports"}  # flags spelt otherwise than their field


def given_fields(argv: list[str], config_class) -> set[str]:
    """The config fields `argv` sets explicitly (`--name`, `--name=v`, `--no-name`)."""
    names = {f.name for f in dataclasses.fields(config_class)}
    given = set()
    for arg in argv:
        if arg.startswith("--"):
            name = arg[2:].split("=")[0].replace("-", "_")
            name = name[3:] if name.startswith("no_") and name[3:] in names else name
            name = FLAG_FIELDS.get(name, name)
            if name in names:
                given.add(name)
    return given


def resumed_with_launch_flags(saved, flags, given: set[str]):
    """The saved config of a run to resume, with this launch's launch flags. Any other flag given must
    keep the saved value (a ConfigError names those that would change the run), except --num-timesteps,
    which may grow: the run then trains more chunks of the same size (the Zoo's "train longer")."""
    from rlfd.config import ConfigError

    changed = [
        f"--{name.replace('_', '-')} {getattr(flags, name)} (the run has {getattr(saved, name)})"
        for name in sorted(given - set(LAUNCH_FIELDS) - set(LOGGING_FIELDS) - {"num_timesteps"})
        if getattr(flags, name) != getattr(saved, name)
    ]
    if changed:
        raise ConfigError(
            f"--resume {flags.resume}: {'; '.join(changed)} would change the run, which continues with its saved "
            f"config; drop {'it' if len(changed) == 1 else 'them'}, or start a new run with another --out "
            f"(--num-timesteps may grow, to train longer)"
        )
    config = dataclasses.replace(
        saved,
        **{k: getattr(flags, k) for k in LAUNCH_FIELDS if k != "resume"},
        **{k: getattr(flags, k) for k in LOGGING_FIELDS if k in given},
    )
    if "num_timesteps" in given and flags.num_timesteps != saved.num_timesteps:
        config = trained_longer(config, flags.num_timesteps)
    return config


def trained_longer(config, num_timesteps: int):
    """`config` trained to at least `num_timesteps` env steps per seed in more chunks of its own size (so the
    compiled programs and the chunks already trained stay what they are)."""
    import math

    from rlfd.config import ConfigError

    per_chunk = config.updates_per_eval * config.env_steps_per_update
    if num_timesteps < config.total_env_steps:
        raise ConfigError(
            f"--num-timesteps {num_timesteps} with --resume: the run trains {config.total_env_steps:,} env steps "
            f"per seed; a resumed run can train longer, not shorter"
        )
    evals = math.ceil(num_timesteps / per_chunk)
    return dataclasses.replace(config, num_timesteps=evals * per_chunk, num_evals=evals)


def parse_train_config(argv: list[str]):
    """train.py's flags as a TrainConfig; with `--config FILE`, over that saved config's values."""
    from rlfd.config import TrainConfig, load_config_file

    path = None
    for i, arg in enumerate(argv):
        if arg == "--config" and i + 1 < len(argv):
            path = argv[i + 1]
        elif arg.startswith("--config="):
            path = arg.split("=", 1)[1]
    default = load_config_file(path) if path else None
    config = parse(TrainConfig, argv, "train.py", TRAIN_DESCRIPTION, default=default)
    return config


def train(argv: list[str]) -> int:
    """`train.py [flags]`: validate everything, then train."""
    from rlfd.config import ConfigError, TrainConfig, import_modules, resolve, validate, with_default_physics
    from rlfd.run_dir import check_writable
    from rlfd.training import resumed_config

    config = parse_train_config(argv)
    compile_cache.enable(config.compile_cache)  # before the first compile
    given = given_fields(argv, TrainConfig)
    if "resume" in given and not config.resume:
        raise ConfigError("--resume '': give the directory of the run to continue, e.g. --resume runs/latest")
    resume = bool(config.resume)
    if resume:
        config = resumed_with_launch_flags(resumed_config(config.resume), config, given)
        # The run's own modules, named as such where one is gone (validate would blame an --import flag).
        import_modules(config.imports, f"--resume {config.out} was started with --import")
    validate(config)  # a bad flag is named first, whatever --out holds (imports --import's modules first)
    check_writable(pathlib.Path(config.out))
    import jax

    from rlfd import sharding

    sharding.initialize_distributed(config)  # before anything touches a device
    warn_if_gpu_idle(jax.default_backend())
    if not resume:  # a resumed run keeps the backend it was started on
        config = with_default_physics(config, jax.default_backend(), sharding.num_devices(config))
    sharding.validate_devices(config, jax.device_count(), jax.process_count())

    from rlfd.training import train as run

    r = run(resolve(config), resume=resume)
    spread = (
        f"+- {r['success_rate_std']:.3f} (std over {len(r['seeds'])} seeds)"
        if len(r["seeds"]) > 1
        else f"+- {r['success_rate_se'][0]:.3f} (standard error, {r['eval_episodes']} episodes)"
    )
    print(
        f"success {r['success_rate_mean']:.3f} {spread} "
        f"(prior alone {sum(r['base_success_rate']) / len(r['base_success_rate']):.3f}); "
        f"{r['env_steps_per_s']:,.0f} env steps/s, compile {r['compile_time_s']:.0f} s, "
        f"wall {r['wall_time_s']:.0f} s on {r['device']}; outputs in {config.out}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Runs the command in `argv` (default: sys.argv[1:]); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    set_xla_cpu_flags()
    if argv[:1] in (["eval"], ["irl"]) and any(a.split("=")[0] == "--video" for a in argv):
        # Before anything imports mujoco: its GL backend is fixed then, and a missing library fails the import.
        from rlfd.render import RenderError, import_mujoco_for_rendering

        try:
            import_mujoco_for_rendering()
        except RenderError as e:
            print(f"error: {e}", file=sys.stderr)
            return EXIT_USER_ERROR
    from envs import EntryPointError
    from envs.base import AssetError
    from rlfd.config import ConfigError
    from rlfd.run_dir import Interrupted

    try:
        if argv[:1] == ["irl"]:
            return irl(argv[1:])
        return evaluate(argv[1:]) if argv[:1] == ["eval"] else train(argv)
    except (ConfigError, AssetError, EntryPointError) as e:  # a task's XML is bad; an installed task fails to load
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except FloatingPointError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_NAN
    except Interrupted as e:
        print(f"stopped: {e}", file=sys.stderr)
        return e.exit_status


def main_eval(argv: list[str] | None = None) -> int:
    """`rlfd-eval`: the same as `train.py eval`."""
    return main(["eval", *(sys.argv[1:] if argv is None else argv)])
