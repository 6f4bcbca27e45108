"""The one typed config: it is the CLI (read by tyro) and the logged record (results.json)."""

from __future__ import annotations

import dataclasses
import math

import envs

BASES = ("none", "dmp")
CORRECTIONS = ("translation", "full_pose")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Residual PPO on top of a behavioural prior, trained in one compiled loop."""

    env: str = "peg_insertion"
    """Task name (envs.names())."""
    base: str = "dmp"
    """Base policy: none (the target holds the start pose) or dmp (fit to one expert demo)."""
    corrections: str = "full_pose"
    """Residual corrections: translation, or full_pose (translation + rotation, Q_f = Q_d o Q_b)."""
    num_envs: int = 256
    """Parallel training envs per seed."""
    num_timesteps: int = 640_000
    """Training env steps per seed."""
    episode_length: int = 50
    """Control steps per episode."""
    seeds: int = 1
    """Seeds trained at once in one vmap (seed, seed+1, ...)."""
    seed: int = 0
    """First seed."""
    eval_episodes: int = 100
    """Deterministic evaluation episodes per seed, the same episodes for the prior and the residual."""
    num_evals: int = 5
    """Evaluations (and checkpoints, and progress-bar updates) over training."""
    out: str = "runs/latest"
    """Output directory: results.json, metrics.jsonl, learning_curve.png, checkpoints/."""
    resume: str = ""
    """Continue the run in this directory from its newest readable checkpoint, with its saved config."""
    dense_reward: bool = False
    """Add a distance term to the sparse success indicator."""
    demo: str = ""
    """Fit the DMP to this demonstration (.npz with times (T,), positions (T,3), quaternions (T,4) wxyz)
    instead of recording one from the scripted expert. Every run saves the demo it used as demo.npz."""
    tensorboard: bool = False
    """Also log the metrics to OUT/tensorboard/ (one run per seed) for TensorBoard."""
    # PPO (Brax's names).
    unroll_length: int = 20
    num_minibatches: int = 8
    num_updates_per_batch: int = 4
    learning_rate: float = 5e-4
    entropy_cost: float = 1e-3
    discounting: float = 0.97
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.2
    max_grad_norm: float = 1.0
    reward_scaling: float = 1.0
    init_noise_std: float = 0.5
    policy_hidden: tuple[int, ...] = (256, 256)
    value_hidden: tuple[int, ...] = (256, 256)
    # Residual bounds and the prior.
    max_translation: float = 0.006
    """Largest translation correction per axis, m."""
    max_rotation: float = 0.1
    """Largest rotation correction per axis, rad."""
    demo_duration: float = 2.2
    """Seconds of the expert demonstration the DMP is fit to (its tau)."""

    @property
    def env_steps_per_update(self) -> int:
        return self.num_envs * self.unroll_length

    @property
    def updates_per_eval(self) -> int:
        return max(1, math.ceil(self.num_timesteps / self.env_steps_per_update / self.num_evals))

    @property
    def total_env_steps(self) -> int:
        """Env steps actually trained (whole updates): num_timesteps rounded up."""
        return self.updates_per_eval * self.num_evals * self.env_steps_per_update


class ConfigError(ValueError):
    """A user error in the config: one line naming the bad value and what is valid."""


def validate(c: TrainConfig) -> None:
    """Raises ConfigError for the first bad value; runs before anything is compiled."""
    if c.env not in envs.names():
        raise ConfigError(f"--env {c.env!r} is not a task; valid: {', '.join(envs.names())}")
    if envs.action_kind(c.env) != "target_pose":
        pose_tasks = [n for n in envs.names() if envs.action_kind(n) == "target_pose"]
        raise ConfigError(f"--env {c.env} takes {envs.action_kind(c.env)} actions, which the DMP prior and pose "
                          f"residual do not drive yet (its linear / MSVF base policies are still to come); "
                          f"tasks train.py runs: {', '.join(pose_tasks)}")
    if c.base not in BASES:
        raise ConfigError(f"--base {c.base!r} is not a base policy; valid: {', '.join(BASES)}")
    if c.corrections not in CORRECTIONS:
        raise ConfigError(f"--corrections {c.corrections!r} is not valid; valid: {', '.join(CORRECTIONS)}")
    positive = ["num_envs", "num_timesteps", "episode_length", "seeds", "eval_episodes", "num_evals",
                "unroll_length", "num_minibatches", "num_updates_per_batch"]
    for name in positive:
        if getattr(c, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} {getattr(c, name)} must be a positive integer")
    if c.seed < 0:
        raise ConfigError(f"--seed {c.seed} must be >= 0")
    if c.num_envs % c.num_minibatches:
        divisors = [d for d in range(1, c.num_envs + 1) if c.num_envs % d == 0]
        raise ConfigError(f"--num-envs {c.num_envs} must be divisible by --num-minibatches {c.num_minibatches} "
                          f"(each minibatch takes whole envs); divisors of {c.num_envs}: {divisors[:12]}")
    if c.num_timesteps < c.env_steps_per_update * c.num_evals:
        raise ConfigError(f"--num-timesteps {c.num_timesteps} is below one update per evaluation: need at least "
                          f"num_envs x unroll_length x num_evals = {c.env_steps_per_update * c.num_evals}")
    for name, lo, hi in [("learning_rate", 0.0, 1.0), ("discounting", 0.0, 1.0), ("gae_lambda", 0.0, 1.0),
                         ("clipping_epsilon", 0.0, 1.0), ("init_noise_std", 0.0, 10.0),
                         ("max_translation", 0.0, 0.1), ("max_rotation", 0.0, math.pi)]:
        v = getattr(c, name)
        if not (lo < v <= hi):
            raise ConfigError(f"--{name.replace('_', '-')} {v} must be in ({lo}, {hi}]")
    for f in dataclasses.fields(c):
        v = getattr(c, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"--{f.name.replace('_', '-')} {v} must be a finite number")
    for name in ["entropy_cost", "max_grad_norm", "reward_scaling"]:
        if getattr(c, name) < 0:
            raise ConfigError(f"--{name.replace('_', '-')} {getattr(c, name)} must be >= 0")
    if any(h < 1 for h in c.policy_hidden + c.value_hidden):
        raise ConfigError(f"layer sizes must be positive: policy {c.policy_hidden}, value {c.value_hidden}")
    if c.base == "dmp" and not (0.1 <= c.demo_duration):
        raise ConfigError(f"--demo-duration {c.demo_duration} must be at least 0.1 s")
    if c.demo:
        if c.base != "dmp":
            raise ConfigError(f"--demo {c.demo} is only used by --base dmp, not --base {c.base}")
        from rlfd.demos import load_demo  # raises DemoError (a ConfigError) naming the file and the problem

        load_demo(c.demo)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluate a trained policy: `python train.py eval --checkpoint DIR`."""

    checkpoint: str
    """A run directory (its policy/ is used) or an exported policy directory."""
    episodes: int = 100
    """Deterministic evaluation episodes (fresh ones, not the training evaluation's)."""
    seed: int = 1000
    """Seed of the evaluation episodes."""
    video: str = ""
    """Write a rollout video here (.mp4 or .gif), rendered offscreen with mujoco.Renderer."""
    video_episodes: int = 4
    """Episodes shown one after another in the video."""
    width: int = 480
    """Video width, pixels."""
    height: int = 360
    """Video height, pixels."""
    out: str = ""
    """Write the evaluation as JSON here (default: eval.json in the policy directory)."""


def validate_eval(c: EvalConfig) -> None:
    import pathlib

    for name in ["episodes", "video_episodes", "width", "height"]:
        if getattr(c, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} {getattr(c, name)} must be a positive integer")
    if c.seed < 0:
        raise ConfigError(f"--seed {c.seed} must be >= 0")
    if c.video and pathlib.Path(c.video).suffix.lower() not in (".mp4", ".gif"):
        raise ConfigError(f"--video {c.video}: the file must end in .mp4 or .gif")
    if c.width > 4096 or c.height > 4096:
        raise ConfigError(f"--width {c.width} / --height {c.height}: at most 4096 pixels")
