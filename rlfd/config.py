"""The one typed config: it is the CLI (read by tyro) and the logged record (results.json)."""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import sys
from typing import Annotated, Literal, get_args

import tyro

import envs
from envs.base import replace_config
from rlfd.residual import CORRECTIONS, STRATEGIES, Corrections, Strategy

# Base policies per kind of task action (envs.action_kind): the pose tasks' priors make a target pose,
# the velocity tasks' a hole-frame velocity; "joint_delta" tasks (friction_finger) have none.
BASES = {
    "target_pose": ("none", "dmp"),
    "cartesian_velocity": ("none", "linear", "dmp", "msvf", "mlp"),
    "joint_delta": ("none",),
}
Algo = Literal["ppo", "sac", "dqn", "dpgfd"]
Relabel = Literal["none", "final", "future", "hindrl"]
ALGOS: tuple[str, ...] = ("ppo", "sac", "dqn", "dpgfd")
OFF_POLICY: tuple[str, ...] = ("sac", "dqn", "dpgfd")  # the learners with a replay buffer (relabelling, demonstrations)
# Every base's name ("": the task's own); which of them a task takes is its action kind's, above.
Base = Literal["", "none", "linear", "dmp", "msvf", "mlp"]
NormalizerStart = Literal["prior", "empty"]
NORMALIZER_STARTS: tuple[str, ...] = get_args(NormalizerStart)
# Upper bounds of the count flags: beyond them a run cannot fit one device's memory (a million envs of the
# lightest task hold ~10 GB of physics state) or a host's patience, and a typo is refused at once.
COUNT_LIMITS = {
    "num_envs": 1 << 20,
    "seeds": 1024,
    "eval_episodes": 1 << 20,
    "episode_length": 100_000,
    "unroll_length": 10_000,
    "num_timesteps": 10**12,
    "num_evals": 10_000,
    "checkpoints_per_eval": 10_000,
    "num_minibatches": 1 << 20,
    "batch_size": 1 << 20,
    "grad_updates_per_step": 1000,
    "replay_size": 1 << 28,
    "num_updates_per_batch": 1000,
    "epsilon_decay_steps": 10**12,
    "n_step": 1000,
    "burn_in_steps": 10**12,
}
MAX_ENVS_PER_RUN = 1 << 22  # num_envs x seeds
# Tasks goal-conditioned in some configs only (envs.goal_task.GoalTask.goal_conditioned): the overrides.
GOAL_CONFIG_HINTS = {"friction_finger": "--env-config observation=goal_conditioned"}
# What resolve() fills in where a task states no preset of its own (envs.train_defaults).
DEFAULTS = {"base": "none", "episode_length": 50, "reward_scaling": 1.0, "entropy_cost": 1e-3, "num_demos": 10}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Residual PPO on top of a behavioural prior, trained in one compiled loop."""

    env: str = "peg_insertion"
    """Task name (envs.names()): a built-in task, one registered by an --import module, or one an installed
    package declares in the entry-point group rlfd.envs."""
    imports: Annotated[tuple[str, ...], tyro.conf.arg(name="import")] = ()
    """Modules to import before the config is checked, e.g. my_pkg.tasks, so that their envs.register calls
    add their tasks (the current directory is searched too). Recorded in config.json and policy.json:
    --resume, train.py eval and rlfd.policy.load_policy import them again."""
    base: Base = ""
    """Base policy ("": the task's own, its train_defaults). Pose tasks: none (the target holds the start pose)
    or dmp (fit to one expert demo).
    Velocity tasks (box_insertion_2d, cube_insertion_3d, lrot): none, linear (clipped error to the goal),
    dmp, msvf (stable vector field on SE(3), fit to expert demos), mlp (behaviour-cloned, for refined)."""
    strategy: Strategy = "additive"
    """How the residual meets the base: additive a = a_b(s) + pi(s); combined a = a_b(s) + pi([s, a_b(s)])
    (velocity tasks); refined: PPO fine-tunes the behaviour-cloned MLP itself (--base mlp)."""
    corrections: Corrections = "full_pose"
    """Residual corrections: translation, or full_pose (translation + rotation, Q_f = Q_d o Q_b)."""
    num_envs: int = 256
    """Parallel training envs per seed."""
    num_timesteps: int = 1_280_000
    """Training env steps per seed."""
    episode_length: int = 0
    """Control steps per episode (0: the task's own horizon, 50 for the insertion family)."""
    seeds: int = 1
    """Seeds trained at once in one vmap (seed, seed+1, ...)."""
    seed: int = 0
    """First seed."""
    devices: int = 0
    """Devices to train on (0: all, every process's): each seed's env batch is split over them, or the
    seeds are (rlfd/sharding.py gives the rule)."""
    coordinator: str = ""
    """Several processes (hosts): HOST:PORT of process 0, for jax.distributed.initialize."""
    num_processes: int = 1
    """Processes in the run (one per host); each is started with the same flags and its own --process-id."""
    process_id: int = 0
    """This process's index, 0 to --num-processes - 1; process 0 writes the outputs."""
    eval_episodes: int = 100
    """Deterministic evaluation episodes per seed, the same episodes for the prior and the residual."""
    num_evals: int = 10
    """Evaluations (and progress-bar updates) over training; the updates between two evaluations form a chunk."""
    checkpoints_per_eval: int = 1
    """Checkpoints per chunk: its updates run in this many equal parts, each followed by a checkpoint (and a
    point where SIGTERM stops the run), so a preemptible run saves its work more often than it evaluates.
    num_timesteps is rounded up to whole parts."""
    out: str = "runs/latest"
    """Output directory: results.json, metrics.jsonl, learning_curve.png, checkpoints/."""
    resume: str = ""
    """Continue the run in this directory from its newest readable checkpoint, with its saved config."""
    config: str = ""
    """Start a new run from a saved config (a run's config.json, or its results.json or policy/policy.json),
    the flags given beside it overriding its values; --out and --resume are not taken from it."""
    init_from: str = ""
    """Start PPO's policy, its observation normaliser included, from another run's exported policy (its run
    directory or policy/): transfer to another task or fine-tuning. The observation and action sizes and
    the hidden layers must match this run's; the value network starts fresh."""
    dense_reward: bool = False
    """Add a distance term to the sparse success indicator."""
    demo: str = ""
    """Fit the DMP to this demonstration (.npz with times (T,), positions (T,3), quaternions (T,4) wxyz)
    instead of recording one from the scripted expert. Every run saves the demo it used as demo.npz."""
    tensorboard: bool = False
    """Also log the metrics to OUT/tensorboard/ (one run per seed) for TensorBoard."""
    wandb_project: str = ""
    """Also log the metrics to Weights & Biases under this project (pip install -e '.[wandb]'); one W&B run
    per training run, every seed's metrics under seed_S/, resumed with --resume."""
    wandb_mode: Literal["online", "offline"] = "online"
    """offline: W&B writes OUT/wandb/ only, for a later `wandb sync` (no account or network needed)."""
    normalizer_start: NormalizerStart = "prior"
    """Where PPO's observation normaliser starts: prior (the statistics of the prior's own evaluation
    episodes) or empty (Brax's: the first batch alone). Refined RL keeps the cloned MLP's either way."""
    fixed_starts: bool = False
    """Every training env restarts from its own first episode start, as Brax's AutoResetWrapper does
    (N envs then train on N starts only); by default each reset draws a fresh episode."""
    fast_compile: bool = False
    """GPU: compile the training updates too without XLA's autotuning and Triton GEMMs (the evaluation
    always is): 15-30% less compile, 6-13% slower training (docs/performance.md §5); for short runs."""
    compile_cache: bool = True
    """Keep compiled programs in JAX's persistent compilation cache, $XDG_CACHE_HOME/rlfd/jax or
    ~/.cache/rlfd/jax (JAX_COMPILATION_CACHE_DIR, where set, names another): a later launch of the same
    config, any seed, loads them instead of compiling. --no-compile-cache: no cache read or written."""
    algo: Algo = "ppo"
    """The learner: ppo (on-policy, Brax's PPO loss), sac (off-policy, Brax's SAC losses, a replay buffer
    on the device) or dqn (off-policy double DQN, tasks of discrete actions only: friction_finger's
    discrete=true) or dpgfd (off-policy DDPG with twin critics, the task's demonstrations replayed with
    --demo-ratio and cloned with --bc-weight). PPO, SAC and DPGfD train the residual on the same base and
    the same envs."""
    # PPO (Brax's names); unroll_length, learning_rate, discounting, reward_scaling serve SAC too.
    unroll_length: int = 0
    """Env steps each env runs per update: the rollout GAE sees, or SAC's rows of the replay ring (0: 20, or
    with --relabel the episode length, so each stored row is a whole episode to draw final / future goals
    from)."""
    num_minibatches: int = 8
    """Minibatches each update's batch (num_envs x unroll_length) is split into; must divide --num-envs."""
    num_updates_per_batch: int = 4
    """SGD epochs over each update's batch."""
    learning_rate: float = 5e-4
    """Adam's learning rate for the policy and value networks."""
    actor_learning_rate: float | None = None
    """SAC / DPGfD: Adam's learning rate for the actor alone (None: --learning-rate). Below the critics' it
    lets the critics settle before the residual follows them (TD3's slower actor, in step size)."""
    entropy_cost: float | None = None
    """Weight of the entropy bonus in PPO's loss (None: the task's own, 0.01 for lrot, 1e-3 otherwise)."""
    discounting: float = 0.97
    """The discount factor gamma."""
    gae_lambda: float = 0.95
    """GAE's lambda: the bias-variance trade of the advantage estimate."""
    clipping_epsilon: float = 0.2
    """PPO's ratio clip."""
    max_grad_norm: float = 1.0
    """Gradients are clipped to this global norm."""
    reward_scaling: float = 0.0
    """Multiplies the rewards PPO learns from (0: the task's own, 0.01 for box_insertion_2d,
    cube_insertion_3d and lrot, whose per-step rewards are -20 to -90; 1 otherwise)."""
    # SAC and DQN (Brax's names).
    batch_size: int = 256
    """SAC / DQN: transitions per gradient step, drawn uniformly from the replay buffer."""
    grad_updates_per_step: int = 1
    """SAC / DQN: gradient steps per env step of the num_envs envs (each adds num_envs transitions)."""
    replay_size: int = 262_144
    """SAC / DQN: transitions each seed's replay buffer keeps on the device (rounded up to a multiple of
    num_envs); the oldest are overwritten."""
    tau: float = 0.005
    """SAC / DQN: the target critics (DQN's target Q-network) move this fraction towards the critics after
    each gradient step."""
    n_step: int = 1
    """SAC / DQN / DPGfD: steps of each replayed transition's return. The critics' target becomes
    S Σ_{k<m} γ^k r_{t+k} + γ^m (1 − d) Q̄(s_{t+m}), read along the transition's stored row of the replay
    ring (and of the demonstrations' ring, whose rows are whole episodes), with m <= N the steps taken
    before the episode ends (a termination's reward kept, its bootstrap zero; a truncation stops the window
    before the cut step) or the row does (--unroll-length); a relabelled transition's N rewards are all
    recomputed for its new goal. 1: one-step targets (docs/methods.md §11). At most --unroll-length."""
    init_alpha: float = 1.0
    """SAC: the entropy temperature α at the start (log α starts at its log; Brax's: 1). A residual on a sparse
    0/1 reward wants a small one, else the entropy bonus outweighs the reward and the first policy only
    randomises the prior (docs/methods.md §11)."""
    target_entropy: float | None = None
    """SAC: the policy entropy H̄ the temperature is tuned towards, nats (None: Brax's −½ dim(a)). Lower keeps
    the residual's exploration narrow: a tanh-Gaussian of std σ per dimension has about dim(a) (log σ + 1.42)."""
    burn_in_steps: int = 0
    """SAC / DPGfD: env steps of a seed (all its envs) during which only the critics learn, the actor (and
    SAC's temperature) held, as residual policy learning burns its critic in: an actor that follows an
    untrained critic only drifts the residual off the prior before any reward is seen (0: none)."""
    action_noise: float = 0.2
    """DPGfD: std of the Gaussian noise added to the deterministic action while training (clipped to [-1, 1])."""
    epsilon_start: float = 1.0
    """DQN: the ε-greedy exploration's probability of a uniformly random action at the first env step."""
    epsilon_end: float = 0.1
    """DQN: ε after --epsilon-decay-steps env steps (and from then on); evaluation is greedy."""
    epsilon_decay_steps: int = 200_000
    """DQN: env steps (of a seed, all its envs) over which ε falls linearly from --epsilon-start to
    --epsilon-end (0: --epsilon-end from the start)."""
    relabel: Relabel = "none"
    """SAC / DQN on a goal-conditioned task: the replayed transitions' new goals. none; final (the episode's
    last state); future (a later state of the same episode, HER); hindrl (a state of the demonstrations, or a
    future goal: --hindrl-demo-share)."""
    relabel_ratio: float = 0.8
    """SAC / DQN: the share of each batch given a new goal (HER's 4 future goals per transition: 0.8)."""
    hindrl_demo_share: float = 0.5
    """--relabel hindrl: the share of the new goals drawn from the demonstrations' states; the rest are future
    goals (1: the demonstrations' alone)."""
    demo_ratio: float = 0.0
    """SAC / DQN / DPGfD on a goal-conditioned task: the share of each batch drawn from --num-demos expert episodes kept
    beside the agent's own transitions, as DPGfD keeps demonstrations in its replay buffer (relabelled too)."""
    bc_weight: float = 0.0
    """SAC / DPGfD with --demo-ratio: weight of a behaviour-cloning term, the squared distance between the policy's
    mode and the demonstrated action, on the batch's demonstration transitions (DPGfD's L2 term)."""
    init_noise_std: float = 0.5
    """The policy's initial action noise std (Gaussian, learnable; the composition clips the action)."""
    policy_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the residual policy network."""
    value_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the value network."""
    # Residual bounds and the prior.
    max_translation: float = 0.006
    """Largest translation correction per axis, m."""
    max_rotation: float = 0.1
    """Largest rotation correction per axis, rad."""
    demo_duration: float = 2.2
    """Seconds of the expert demonstration the DMP is fit to (its tau); velocity tasks: the whole episode."""
    # Velocity tasks.
    residual_scale: float = 1.0
    """Largest residual velocity as a fraction of the task's action limits (additive / combined)."""
    linear_gain: float = 2.0
    """Linear base: velocity = clip(gain x error to the goal), 1/s, for position and rotation."""
    num_demos: int = 0
    """Expert demonstrations behaviour cloning fits the msvf / mlp base to (0: the seed's 10 / 10 / 15)."""
    bc_epochs: int = 60
    """Behaviour-cloning epochs (msvf / mlp base)."""
    bc_hidden: tuple[int, ...] = (512, 512)
    """Hidden layers of the behaviour-cloned MLP that --strategy refined fine-tunes (also its PPO policy)."""
    env_config: tuple[str, ...] = ()
    """Overrides of the task's default_config(), as NAME=VALUE (e.g. discrete=True goal=pose). An insertion
    task's physics, where not named: physics=c (MuJoCo's C engine) on one CPU device, physics=mjx otherwise."""

    @property
    def policy_layers(self) -> tuple[int, ...]:
        """The policy network's hidden layers: refined RL fine-tunes the behaviour-cloned MLP's."""
        return self.bc_hidden if self.strategy == "refined" else self.policy_hidden

    @property
    def env_steps_per_update(self) -> int:
        return self.num_envs * self.unroll_length

    @property
    def updates_per_checkpoint(self) -> int:
        """Updates in one compiled part of a chunk (one part per checkpoint)."""
        per_part = self.num_timesteps / self.env_steps_per_update / self.num_evals / self.checkpoints_per_eval
        return max(1, math.ceil(per_part))

    @property
    def updates_per_eval(self) -> int:
        return self.updates_per_checkpoint * self.checkpoints_per_eval

    @property
    def total_env_steps(self) -> int:
        """Env steps actually trained (whole updates): num_timesteps rounded up."""
        return self.updates_per_eval * self.num_evals * self.env_steps_per_update


class ConfigError(ValueError):
    """A user error in the config: one line naming the bad value and what is valid."""


def load_config_file(path: str | os.PathLike) -> TrainConfig:
    """The TrainConfig saved in `path` (config.json, or the "config" entry of results.json / policy.json),
    with --out, --resume and --config at their defaults. ConfigError naming the file and what is wrong."""
    import json
    import pathlib

    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"--config {path}: not a readable JSON file ({type(e).__name__}: {e})") from None
    if isinstance(data, dict) and isinstance(data.get("config"), dict):
        data = data["config"]  # results.json, policy.json
    if not isinstance(data, dict) or "env" not in data:
        raise ConfigError(f"--config {path}: not a saved run config (a JSON object with env, num_envs, ...)")
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise ConfigError(f"--config {path}: unknown settings {unknown}; valid are TrainConfig's fields (--help)")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    values.update(out=TrainConfig.out, resume="", config="")
    try:
        return TrainConfig(**values)
    except TypeError as e:
        raise ConfigError(f"--config {path}: {e}") from None


def _parse_value(text: str, like):
    """`text` as the type of the default `like` (bool, int, float, str, or a tuple of those: as many
    comma-separated items as the default has)."""
    if isinstance(like, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError("expected True or False")
        return text.lower() in ("true", "1")
    if isinstance(like, tuple):
        items = [t for t in text.strip("()[] ").split(",") if t.strip()]
        if not like:
            return tuple(_parse_value(t.strip(), 0.0) for t in items)
        if len(items) != len(like):
            raise ValueError(f"expected {len(like)} comma-separated values, got {len(items)}")
        return tuple(_parse_value(t.strip(), d) for t, d in zip(items, like))
    if like is None:
        return None if text.lower() == "none" else _parse_value(text, 0.0)
    return type(like)(text)


def import_modules(modules: tuple[str, ...] | list[str], what: str = "--import") -> None:
    """Imports each of `modules` (dotted names), so that the tasks they register are known.

    The current directory is put first on sys.path where it is not there already, as `python -m` does:
    a user's module beside where they run `train.py` is found.

    Args:
      modules: module names, imported in order (one imported before is not imported again).
      what: how the error names where the modules came from (a flag, a policy directory).

    Raises:
      ConfigError: a module cannot be imported (ImportError, SyntaxError); one line naming it and why.
    """
    if not modules:
        return
    cwd = os.getcwd()
    if "" not in sys.path and cwd not in sys.path:
        sys.path.insert(0, cwd)
    for name in modules:
        try:
            importlib.import_module(name)
        except (ImportError, SyntaxError) as e:
            # The module itself (not one it imports) is missing: say where it is looked for.
            missing = isinstance(e, ModuleNotFoundError) and f"{name}.".startswith(f"{e.name}.")
            hint = "; it must be in the current directory, on PYTHONPATH or installed" if missing else ""
            raise ConfigError(f"{what} {name}: cannot import it ({type(e).__name__}: {e}){hint}") from None


def env_overrides(c: TrainConfig) -> dict:
    """--env-config NAME=VALUE pairs as typed overrides of the task's default_config(). Raises ConfigError
    naming a bad NAME=VALUE, or a value the task refuses (envs.validate_config of the overridden config)."""
    defaults = envs.default_config(c.env)
    fields = {f.name: getattr(defaults, f.name) for f in dataclasses.fields(defaults)}
    out = {}
    for item in c.env_config:
        name, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(
                f"--env-config {item!r}: write NAME=VALUE, e.g. {next(iter(fields))}={fields[next(iter(fields))]}"
            )
        if name not in fields:
            raise ConfigError(f"--env-config {name}: {c.env} has no such setting; valid: {', '.join(sorted(fields))}")
        if name == "dense_reward":
            raise ConfigError("--env-config dense_reward: use the --dense-reward flag")
        like = fields[name]
        try:
            out[name] = _parse_value(text, like)
        except (ValueError, TypeError) as e:
            if isinstance(like, tuple) and like:
                example = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in like)
                raise ConfigError(f"--env-config {name}={text}: {e}, e.g. {name}={example}") from None
            raise ConfigError(
                f"--env-config {name}={text}: not a valid {type(like).__name__} (default {like!r}; {e})"
            ) from None
    try:
        envs.validate_config(replace_config(defaults, out))
    except ValueError as e:
        raise ConfigError(f"--env-config: {e}") from None
    return out


def with_default_physics(c: TrainConfig, backend: str, devices: int) -> TrainConfig:
    """`c` with its physics backend named in env_config (`physics=...`), for a task that has one and where
    the user named none: MuJoCo's C engine under the compiled loop on a single CPU device (envs/c_physics.py:
    several times MJX's env steps/s there, docs/performance.md §3), MJX on an accelerator or several devices
    (the C step is one host callback over the whole batch). results.json then says which backend ran."""
    defaults = envs.default_config(c.env)
    if not hasattr(defaults, "physics") or any(item.partition("=")[0] == "physics" for item in c.env_config):
        return c
    physics = "c" if backend == "cpu" and devices == 1 else "mjx"
    if physics not in getattr(envs.task_class(c.env), "physics_backends", (physics,)):
        physics = "mjx"  # e.g. the arm, whose controller runs inside MJX's step
    return dataclasses.replace(c, env_config=(*c.env_config, f"physics={physics}"))


def discrete_actions(c: TrainConfig) -> bool:
    """Whether the task takes one-hot discrete actions: a task declares them with a boolean `discrete` field
    of its config (friction_finger's), True when its `step` takes a one-hot float vector of `action_size`
    (PPO then has a categorical head; DQN needs it)."""
    defaults = envs.default_config(c.env)
    return bool(env_overrides(c).get("discrete", getattr(defaults, "discrete", False)))


@dataclasses.dataclass(frozen=True)
class ResolvedConfig(TrainConfig):
    """A TrainConfig whose "the task's own" fields are filled in (by `resolve`, the one place that does):
    what every part of a run reads and what results.json logs."""


def resolve(c: TrainConfig) -> ResolvedConfig:
    """`c` with the task's presets filled in where the user gave none: base "", episode_length 0 (the
    task's horizon, after --env-config), reward_scaling 0, entropy_cost None, num_demos 0 (bases fit to
    several demonstrations, and HinDRL's goals, only), unroll_length 0. Idempotent."""
    presets = {**DEFAULTS, **envs.train_defaults(c.env)}
    fields = {}
    if not c.base:
        fields["base"] = presets["base"]
    if c.episode_length == 0:
        horizon = getattr(envs.default_config(c.env), "horizon", presets["episode_length"])
        fields["episode_length"] = int(env_overrides(c).get("horizon", horizon))
    if c.reward_scaling == 0:
        fields["reward_scaling"] = float(presets["reward_scaling"])
    if c.entropy_cost is None:
        fields["entropy_cost"] = float(presets["entropy_cost"])
    if c.num_demos == 0 and (fields.get("base", c.base) in ("msvf", "mlp") or uses_demonstrations(c)):
        fields["num_demos"] = int(presets["num_demos"])
    if c.unroll_length == 0:
        episode_length = fields.get("episode_length", c.episode_length)
        fields["unroll_length"] = episode_length if c.relabel != "none" else 20
    values = {f.name: getattr(c, f.name) for f in dataclasses.fields(TrainConfig)}
    return ResolvedConfig(**{**values, **fields})


def uses_demonstrations(c: TrainConfig) -> bool:
    """Whether the learner draws on the task's demonstrations: hindrl's goals, or DPGfD-style replay."""
    return c.relabel == "hindrl" or c.demo_ratio > 0


def require_resolved(c: TrainConfig) -> None:
    """Raises TypeError unless `c` came out of `resolve` (a run reads no unfilled "task's own" field)."""
    if not isinstance(c, ResolvedConfig):
        raise TypeError(f"expected rlfd.config.resolve(config), got a {type(c).__name__}: pass the resolved config")


def _tasks_of(kind: str) -> list[str]:
    return [name for name in envs.names() if envs.action_kind(name) == kind]


def validate(c: TrainConfig) -> None:
    """Raises ConfigError for the first bad value; runs before anything is compiled. Imports `c.imports`
    first (import_modules), so the tasks they register are known."""
    import_modules(c.imports)
    if c.env not in envs.names():
        hint = "" if c.imports else " (a task of your own: --import the module that registers it)"
        raise ConfigError(f"--env {c.env!r} is not a task; valid: {', '.join(envs.names())}{hint}")
    kind = envs.action_kind(c.env)
    bases = BASES.get(kind, ("none",))
    c = resolve(c)
    if c.base not in bases:
        raise ConfigError(
            f"--base {c.base!r} is not a base policy for {c.env} ({kind} actions); valid: {', '.join(bases)}"
        )
    if c.strategy not in STRATEGIES:
        raise ConfigError(f"--strategy {c.strategy!r} is not valid; valid: {', '.join(STRATEGIES)}")
    if c.algo not in ALGOS:
        raise ConfigError(f"--algo {c.algo!r} is not valid; valid: {', '.join(ALGOS)}")
    if c.algo in ("sac", "dpgfd") and (c.strategy == "refined" or discrete_actions(c)):
        what = "--strategy refined (PPO fine-tunes the cloned MLP)" if c.strategy == "refined" else "discrete actions"
        fix = "--algo ppo" if c.strategy == "refined" else "--algo ppo or dqn"
        raise ConfigError(f"--algo {c.algo} with {what}: {c.algo.upper()} trains a continuous residual; use {fix}")
    if not (math.isfinite(c.init_alpha) and 0.0 < c.init_alpha <= 1e3):
        raise ConfigError(f"--init-alpha {c.init_alpha} must be in (0, 1000] (SAC's starting temperature; Brax's: 1)")
    if c.target_entropy is not None and not (math.isfinite(c.target_entropy) and abs(c.target_entropy) <= 1e3):
        raise ConfigError(f"--target-entropy {c.target_entropy} must be a finite number of nats in [-1000, 1000]")
    temperature = [f"--init-alpha {c.init_alpha}"] if c.init_alpha != TrainConfig.init_alpha else []
    temperature += [f"--target-entropy {c.target_entropy}"] if c.target_entropy is not None else []
    if temperature and c.algo != "sac":
        raise ConfigError(f"{temperature[0]}: only SAC has an entropy temperature; use --algo sac, or drop it")
    if c.actor_learning_rate is not None:
        if not (math.isfinite(c.actor_learning_rate) and 0.0 < c.actor_learning_rate <= 1.0):
            raise ConfigError(f"--actor-learning-rate {c.actor_learning_rate} must be in (0, 1]")
        if c.algo not in ("sac", "dpgfd"):
            raise ConfigError(
                f"--actor-learning-rate {c.actor_learning_rate}: {c.algo.upper()} has no separate actor "
                f"optimiser; use --algo sac or dpgfd, or --learning-rate"
            )
    if c.burn_in_steps < 0:
        raise ConfigError(f"--burn-in-steps {c.burn_in_steps} must be >= 0 (0: the actor learns from the start)")
    if c.burn_in_steps > 0 and c.algo not in ("sac", "dpgfd"):
        raise ConfigError(f"--burn-in-steps {c.burn_in_steps}: a burn-in holds an actor; use --algo sac or dpgfd")
    if not 0.0 <= c.action_noise <= 2.0:
        raise ConfigError(f"--action-noise {c.action_noise} must be in [0, 2]")
    if c.algo == "dqn" and not discrete_actions(c):
        discrete = [n for n in envs.names() if hasattr(envs.default_config(n), "discrete")]
        raise ConfigError(
            f"--algo dqn: {c.env} takes continuous actions here, and DQN picks one of a discrete set; tasks "
            f"with discrete actions: {', '.join(f'{n} (--env-config discrete=true)' for n in discrete) or 'none'}"
            f"; or use --algo ppo / sac"
        )
    if c.algo == "dqn" and c.bc_weight > 0:
        raise ConfigError(
            f"--bc-weight {c.bc_weight}: the cloning term is SAC's and DPGfD's; --algo dqn takes --demo-ratio only"
        )
    if not 0.0 <= c.epsilon_end <= c.epsilon_start <= 1.0:
        raise ConfigError(
            f"--epsilon-start {c.epsilon_start} / --epsilon-end {c.epsilon_end}: need 0 <= end <= start <= 1"
        )
    if c.epsilon_decay_steps < 0:
        raise ConfigError(
            f"--epsilon-decay-steps {c.epsilon_decay_steps} must be >= 0 (0: --epsilon-end from the start)"
        )
    if c.n_step < 1:
        raise ConfigError(f"--n-step {c.n_step} must be a positive integer (1: one-step targets)")
    if c.n_step > 1 and c.algo not in OFF_POLICY:
        raise ConfigError(
            f"--n-step {c.n_step}: n-step returns are read from a replay ring; use --algo {', '.join(OFF_POLICY)}"
        )
    if c.n_step > max(c.unroll_length, 1):
        raise ConfigError(
            f"--n-step {c.n_step} is longer than a replay row (--unroll-length {c.unroll_length}): a return "
            f"ends at its row's end; give at most {c.unroll_length}"
        )
    if not 0.0 < c.tau <= 1.0:
        raise ConfigError(f"--tau {c.tau} must be in (0, 1]")
    if not 0.0 <= c.relabel_ratio <= 1.0:
        raise ConfigError(f"--relabel-ratio {c.relabel_ratio} must be in [0, 1]")
    if not 0.0 <= c.hindrl_demo_share <= 1.0:
        raise ConfigError(f"--hindrl-demo-share {c.hindrl_demo_share} must be in [0, 1]")
    if not 0.0 <= c.demo_ratio < 1.0 or c.bc_weight < 0:
        raise ConfigError(f"--demo-ratio {c.demo_ratio} must be in [0, 1) and --bc-weight {c.bc_weight} >= 0")
    if c.bc_weight > 0 and c.demo_ratio == 0:
        raise ConfigError(f"--bc-weight {c.bc_weight} clones the batch's demonstrations: give --demo-ratio too")
    replayed = [f"--relabel {c.relabel}"] if c.relabel != "none" else []
    replayed += [f"--demo-ratio {c.demo_ratio}"] if c.demo_ratio > 0 else []
    if replayed:
        from envs.goal_task import is_goal_config

        if c.algo not in OFF_POLICY:
            raise ConfigError(f"{replayed[0]} works on replayed transitions: use it with --algo sac or dqn")
        task_config = replace_config(envs.default_config(c.env), env_overrides(c))
        if not is_goal_config(envs.task_class(c.env), task_config):
            hint = f" in this config: give {GOAL_CONFIG_HINTS[c.env]}" if c.env in GOAL_CONFIG_HINTS else ""
            goal_tasks = [n for n in envs.names() if is_goal_config(envs.task_class(n), envs.default_config(n))]
            raise ConfigError(
                f"{replayed[0]}: {c.env} is not goal-conditioned (envs.goal_task.GoalTask){hint}; goal-conditioned: "
                f"{', '.join(goal_tasks + [f'{n} ({h})' for n, h in GOAL_CONFIG_HINTS.items()])}"
            )
    if c.init_from and (c.algo != "ppo" or c.strategy == "refined"):
        what = f"--algo {c.algo}" if c.algo != "ppo" else "--strategy refined (which starts from the cloned MLP)"
        raise ConfigError(f"--init-from {c.init_from} starts PPO's policy from an exported one; not with {what}")
    if (c.strategy == "refined") != (c.base == "mlp"):
        raise ConfigError(
            f"--strategy {c.strategy} with --base {c.base}: refined RL fine-tunes the behaviour-cloned "
            f"MLP, so use --strategy refined together with --base mlp (and only then)"
        )
    if c.strategy == "combined" and kind != "cartesian_velocity":
        raise ConfigError(
            f"--strategy combined needs a velocity task (box_insertion_2d, cube_insertion_3d, lrot); "
            f"{c.env} composes poses additively: use --strategy additive"
        )
    if not envs.has_expert(c.env) and (c.base in ("msvf", "mlp") or (c.base == "dmp" and not c.demo)):
        fix = "give a demonstration with --demo FILE.npz" if c.base == "dmp" else "choose another --base"
        raise ConfigError(f"--base {c.base}: {c.env} has no scripted expert to record demonstrations from; {fix}")
    env_overrides(c)  # raises naming a bad NAME=VALUE
    if c.dense_reward and not hasattr(envs.default_config(c.env), "dense_reward"):
        raise ConfigError(f"--dense-reward: {c.env} has one reward, already dense (seed 002's terms); drop the flag")
    if c.corrections not in CORRECTIONS:
        raise ConfigError(f"--corrections {c.corrections!r} is not valid; valid: {', '.join(CORRECTIONS)}")
    if c.corrections != TrainConfig.corrections and kind != "target_pose":
        raise ConfigError(
            f"--corrections {c.corrections}: only the pose tasks ({', '.join(_tasks_of('target_pose'))}) "
            f"take pose corrections; {c.env} takes {kind} actions"
            + (" (see --strategy)" if kind == "cartesian_velocity" else "")
        )
    if c.normalizer_start not in NORMALIZER_STARTS:
        raise ConfigError(
            f"--normalizer-start {c.normalizer_start!r} is not valid; valid: {', '.join(NORMALIZER_STARTS)}"
        )
    positive = [
        "num_envs",
        "num_timesteps",
        "seeds",
        "eval_episodes",
        "num_evals",
        "checkpoints_per_eval",
        "batch_size",
        "grad_updates_per_step",
        "replay_size",
        "unroll_length",
        "num_minibatches",
        "num_updates_per_batch",
    ]
    for name in positive:
        if getattr(c, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} {getattr(c, name)} must be a positive integer")
    for name, limit in COUNT_LIMITS.items():
        if getattr(c, name) > limit:
            raise ConfigError(f"--{name.replace('_', '-')} {getattr(c, name)} is too large: at most {limit:,}")
    if c.num_envs * c.seeds > MAX_ENVS_PER_RUN:
        raise ConfigError(
            f"--num-envs {c.num_envs} x --seeds {c.seeds} = {c.num_envs * c.seeds:,} envs is more than one "
            f"run fits ({MAX_ENVS_PER_RUN:,}); train fewer seeds at once or fewer envs per seed"
        )
    if c.seed < 0:
        raise ConfigError(f"--seed {c.seed} must be >= 0")
    if c.episode_length < 0:
        raise ConfigError(f"--episode-length {c.episode_length} must be >= 0 (0: the task's own horizon)")
    if c.num_demos < 0 or c.bc_epochs < 1:
        raise ConfigError(f"--num-demos {c.num_demos} must be >= 0 and --bc-epochs {c.bc_epochs} >= 1")
    if not (0.0 < c.residual_scale <= 2.0) or not (0.0 < c.linear_gain <= 100.0):
        raise ConfigError(
            f"--residual-scale {c.residual_scale} must be in (0, 2] and --linear-gain {c.linear_gain} in (0, 100]"
        )
    if c.devices < 0:
        raise ConfigError(f"--devices {c.devices} must be >= 0 (0: all devices)")
    if c.num_processes < 1 or not (0 <= c.process_id < c.num_processes):
        raise ConfigError(
            f"--process-id {c.process_id} / --num-processes {c.num_processes}: need "
            f"--num-processes >= 1 and 0 <= --process-id < --num-processes"
        )
    host, _, port = c.coordinator.rpartition(":")
    if c.num_processes > 1 and not (host and port.isdigit()):
        raise ConfigError(
            f"--coordinator {c.coordinator!r}: with --num-processes {c.num_processes} give process "
            f"0's address as HOST:PORT, e.g. 10.0.0.1:1234"
        )
    if c.num_envs % c.num_minibatches:
        divisors = [d for d in range(1, c.num_envs + 1) if c.num_envs % d == 0]
        raise ConfigError(
            f"--num-envs {c.num_envs} must be divisible by --num-minibatches {c.num_minibatches} "
            f"(each minibatch takes whole envs); divisors of {c.num_envs}: {divisors[:12]}"
        )
    if c.num_timesteps < c.env_steps_per_update * c.num_evals:
        raise ConfigError(
            f"--num-timesteps {c.num_timesteps} is below one update per evaluation: need at least "
            f"num_envs x unroll_length x num_evals = {c.env_steps_per_update * c.num_evals}"
        )
    for name, lo, hi in [
        ("learning_rate", 0.0, 1.0),
        ("discounting", 0.0, 1.0),
        ("gae_lambda", 0.0, 1.0),
        ("clipping_epsilon", 0.0, 1.0),
        ("init_noise_std", 0.0, 10.0),
        ("max_translation", 0.0, 0.1),
        ("max_rotation", 0.0, math.pi),
    ]:
        v = getattr(c, name)
        if not (lo < v <= hi):
            raise ConfigError(f"--{name.replace('_', '-')} {v} must be in ({lo}, {hi}]")
    for f in dataclasses.fields(c):
        v = getattr(c, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"--{f.name.replace('_', '-')} {v} must be a finite number")
    for name in ["entropy_cost", "max_grad_norm", "reward_scaling"]:
        if getattr(c, name) is not None and getattr(c, name) < 0:
            raise ConfigError(f"--{name.replace('_', '-')} {getattr(c, name)} must be >= 0")
    if any(h < 1 for h in c.policy_hidden + c.value_hidden + c.bc_hidden):
        raise ConfigError(f"layer sizes must be positive: policy {c.policy_hidden}, value {c.value_hidden}")
    if c.base == "dmp" and not (0.1 <= c.demo_duration):
        raise ConfigError(f"--demo-duration {c.demo_duration} must be at least 0.1 s")
    if c.demo_duration != TrainConfig.demo_duration and not (c.base == "dmp" and kind == "target_pose"):
        raise ConfigError(
            f"--demo-duration {c.demo_duration}: only a pose task's DMP prior is fit to a timed "
            f"demonstration (a velocity task's DMP takes the expert's whole episode); drop the flag"
        )
    if c.wandb_project:
        import importlib.util

        if importlib.util.find_spec("wandb") is None:
            raise ConfigError(
                f"--wandb-project {c.wandb_project}: wandb is not installed; "
                f"pip install -e '.[wandb]' (or drop the flag)"
            )
    if c.demo:
        if c.base != "dmp":
            raise ConfigError(f"--demo {c.demo} is only used by --base dmp, not --base {c.base}")
        from rlfd.priors.demos import load_demo  # raises DemoError (a ConfigError) naming the file and the problem

        load_demo(c.demo)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluate a trained policy: `python train.py eval --checkpoint DIR`."""

    checkpoint: str
    """A run directory (its exported policy/, or with --chunk / --run-seed its checkpoints/) or an exported
    policy directory."""
    imports: Annotated[tuple[str, ...], tyro.conf.arg(name="import")] = ()
    """Modules to import before the policy is loaded, besides the ones it was trained with (its
    config's --import): for a task registered by a module the run did not record."""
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
    run_seed: int | None = None
    """Evaluate this seed of the run's sweep from its checkpoints (default: the exported policy, the best seed)."""
    chunk: int = 0
    """Evaluate the checkpoint written after this chunk (1-based; -1: the newest kept, e.g. of a run still
    training or stopped; 0: the exported policy, unless --run-seed is given, which takes the newest)."""
    env_config: tuple[str, ...] = ()
    """Evaluate under shifted task conditions: NAME=VALUE overrides of the task's config on top of those the
    policy was trained with (e.g. estimate_xy_error=0.004 hole_xy_range=0.01)."""
    env: str = ""
    """Evaluate on this task instead (zero-shot transfer, e.g. peg's residual on gear_insertion): the task's
    own default config and prior (a DMP fit to its own expert), the policy's residual unchanged; the
    observation and action layouts must match."""
    compile_cache: bool = True
    """Keep compiled programs in JAX's persistent compilation cache, as training does (--no-compile-cache:
    none read or written)."""


def validate_eval(c: EvalConfig) -> None:
    import pathlib

    for name in ["episodes", "video_episodes", "width", "height"]:
        if getattr(c, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} {getattr(c, name)} must be a positive integer")
    if c.seed < 0:
        raise ConfigError(f"--seed {c.seed} must be >= 0")
    if c.chunk < -1:
        raise ConfigError(f"--chunk {c.chunk}: give a chunk number (1-based), -1 for the newest, or 0 (exported)")
    if c.video and pathlib.Path(c.video).suffix.lower() not in (".mp4", ".gif"):
        raise ConfigError(f"--video {c.video}: the file must end in .mp4 or .gif")
    if c.width > 4096 or c.height > 4096:
        raise ConfigError(f"--width {c.width} / --height {c.height}: at most 4096 pixels")


IrlCost = Literal["weighted", "time_dependent", "rbf", "default"]
IrlModel = Literal["mjx", "learned", "commanded"]


@dataclasses.dataclass(frozen=True)
class IrlConfig:
    """Learn a cost from the placing expert's demonstration by model-based inverse RL
    (`python train.py irl`, docs/methods.md §13), then reproduce the demonstration from each start."""

    cost: IrlCost = "time_dependent"
    """The cost representation learnt (rlfd/irl/costs.py); default has no parameters and is not learnt."""
    model: IrlModel = "learned"
    """The inner loop's differentiable rollout: mjx (MJX itself; its second-order program compiles for
    minutes on a CPU), learned (a keypoint MLP fit to random rollouts first) or commanded (the commanded
    motion, integrated)."""
    starts: tuple[int, ...] = (0, 1)
    """The deterministic starts reproduced from: 0 the demonstration's, 1 an unseen one."""
    seeds: int = 3
    """Seeds (initial action sequences of the inner loop), learnt in one vmap."""
    seed: int = 0
    """The seeds' root random key (and the learned model's data and fit)."""
    outer_steps: int = 60
    """Adam steps on the cost's parameters."""
    outer_lr: float = 0.1
    """The outer loop's Adam step size."""
    inner_steps: int = 10
    """SGD steps on the action sequence per inner solve."""
    inner_lr: float = 0.05
    """The inner loop's SGD step size."""
    init_noise: float = 0.05
    """Standard deviation of the inner loop's initial actions (pre-tanh)."""
    model_episodes: int = 1024
    """--model learned: random episodes the keypoint model is fit to."""
    model_steps: int = 4000
    """--model learned: the keypoint model's Adam steps."""
    env_config: tuple[str, ...] = ()
    """Overrides of the placing task's default_config(), as NAME=VALUE (e.g. horizon=10 n_substeps=2)."""
    out: str = "runs/irl"
    """Directory for results.json, trajectories.png and the video."""
    video: str = ""
    """Write a video of the reproduced executions (seed 0, each start in turn) here (.mp4 or .gif)."""
    width: int = 480
    """Video width, pixels."""
    height: int = 360
    """Video height, pixels."""
    compile_cache: bool = True
    """Keep compiled programs in JAX's persistent compilation cache (--no-compile-cache: none read or written)."""

    @property
    def env(self) -> str:
        return "placing"


def validate_irl(c: IrlConfig) -> None:
    """Raises ConfigError naming the first bad flag of `train.py irl`."""
    import pathlib

    for name in ["seeds", "outer_steps", "inner_steps", "model_episodes", "model_steps", "width", "height"]:
        if getattr(c, name) < 1:
            raise ConfigError(f"--{name.replace('_', '-')} {getattr(c, name)} must be a positive integer")
    for name in ["outer_lr", "inner_lr"]:
        if not (math.isfinite(getattr(c, name)) and getattr(c, name) > 0):
            raise ConfigError(f"--{name.replace('_', '-')} {getattr(c, name)} must be a finite number > 0")
    if not (math.isfinite(c.init_noise) and c.init_noise >= 0):
        raise ConfigError(f"--init-noise {c.init_noise} must be a finite number >= 0")
    if c.seed < 0:
        raise ConfigError(f"--seed {c.seed} must be >= 0")
    if not c.starts or any(s not in (0, 1) for s in c.starts) or len(set(c.starts)) != len(c.starts):
        raise ConfigError(
            f"--starts {' '.join(map(str, c.starts)) or '(none)'}: give 0 (the demonstration's), 1 (unseen) or both"
        )
    if c.video and pathlib.Path(c.video).suffix.lower() not in (".mp4", ".gif"):
        raise ConfigError(f"--video {c.video}: the file must end in .mp4 or .gif")
    if c.width > 4096 or c.height > 4096:
        raise ConfigError(f"--width {c.width} / --height {c.height}: at most 4096 pixels")
    env_overrides(c)  # raises naming a bad NAME=VALUE
