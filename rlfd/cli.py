"""The command line: `python train.py [flags]` trains, `python train.py eval --checkpoint DIR` evaluates.

Parsing (tyro, over rlfd.config's dataclasses), dispatch and exit codes; the work is rlfd.training.train
and rlfd.policy.evaluate_exported. Exit status: 0 done, 2 a user error (one line naming the bad value,
before anything is written), 3 the loss became NaN/Inf (the last good checkpoint is kept).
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
    "(see `train.py eval --help`)."
)
EXIT_USER_ERROR = 2
EXIT_NAN = 3
CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"


def avoid_xla_cpu_scheduler_hang() -> None:
    """XLA's CPU backend (jaxlib 0.10.2) can leave a batched peg `mjx.step` at 3072+ envs waiting forever
    with every thread parked, under its concurrency-optimised scheduler; with it off none hung, at the same
    speed. Set before JAX starts its CPU backend; a flag the user gave wins; CUDA machines are untouched."""
    flags = os.environ.get("XLA_FLAGS", "")
    cuda = importlib.util.find_spec("jax_plugins") and any(
        importlib.util.find_spec(f"jax_plugins.xla_cuda{v}") for v in (12, 13)
    )
    if CPU_SCHEDULER_FLAG not in flags and not cuda:
        os.environ["XLA_FLAGS"] = f"{flags} {CPU_SCHEDULER_FLAG}=false".strip()


def flag_names(config_class) -> list[str]:
    """The flags tyro gives `config_class`'s fields: --field-name, or the name a field's tyro.conf.arg sets."""
    import typing

    hints = typing.get_type_hints(config_class, include_extras=True)
    flags = []
    for f in dataclasses.fields(config_class):
        names = [getattr(m, "name", None) for m in getattr(hints[f.name], "__metadata__", ())]
        flags.append("--" + next((n for n in names if n), f.name).replace("_", "-"))
    return flags


def parse(config_class, argv: list[str] | None, prog: str, description: str | None = None):
    """tyro's parse, with its boxed error turned into one `error:` line (exit 2); --help prints as usual."""
    import difflib

    import tyro

    from rlfd.config import ConfigError

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return tyro.cli(config_class, args=argv, prog=prog, description=description)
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
        f"{r['env']}: success {r['success_rate']:.3f} (prior alone {r['base_success_rate']:.3f}) over "
        f"{r['episodes']} episodes{video}; written to {r['json']}"
    )
    return 0


def train(argv: list[str]) -> int:
    """`train.py [flags]`: validate everything, then train."""
    from rlfd.config import ConfigError, TrainConfig, import_modules, resolve, validate
    from rlfd.training import resumed_config

    config = parse(TrainConfig, argv, "train.py", TRAIN_DESCRIPTION)
    compile_cache.enable(config.compile_cache)  # before the first compile
    resume = bool(config.resume)
    if resume:  # the saved config, on the devices, processes and compile cache of this launch
        launch = {
            k: getattr(config, k) for k in ("devices", "coordinator", "num_processes", "process_id", "compile_cache")
        }
        config = dataclasses.replace(resumed_config(config.resume), **launch)
        # The run's own modules, named as such where one is gone (validate would blame an --import flag).
        import_modules(config.imports, f"--resume {config.out} was started with --import")
    validate(config)  # a bad flag is named first, whatever --out holds (imports --import's modules first)
    if not resume and (pathlib.Path(config.out) / "checkpoints").is_dir():
        raise ConfigError(
            f"--out {config.out} already holds a run; continue it with --resume {config.out} "
            f"or choose another --out (nothing is overwritten)"
        )
    import jax

    from rlfd import sharding

    sharding.initialize_distributed(config)  # before anything touches a device
    sharding.validate_devices(config, jax.device_count(), jax.process_count())

    from rlfd.training import train as run

    r = run(resolve(config), resume=resume)
    print(
        f"success {r['success_rate_mean']:.3f} +- {r['success_rate_std']:.3f} over {len(r['seeds'])} seed(s) "
        f"(prior alone {sum(r['base_success_rate']) / len(r['base_success_rate']):.3f}); "
        f"{r['env_steps_per_s']:,.0f} env steps/s, compile {r['compile_time_s']:.0f} s, "
        f"wall {r['wall_time_s']:.0f} s on {r['device']}; outputs in {config.out}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Runs the command in `argv` (default: sys.argv[1:]); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    avoid_xla_cpu_scheduler_hang()
    if argv[:1] == ["eval"] and any(a.split("=")[0] == "--video" for a in argv):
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

    try:
        return evaluate(argv[1:]) if argv[:1] == ["eval"] else train(argv)
    except (ConfigError, AssetError, EntryPointError) as e:  # a task's XML is bad; an installed task fails to load
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except FloatingPointError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_NAN


def main_eval(argv: list[str] | None = None) -> int:
    """`rlfd-eval`: the same as `train.py eval`."""
    return main(["eval", *(sys.argv[1:] if argv is None else argv)])
