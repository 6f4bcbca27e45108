"""Builds what a run trains on from its resolved config: task -> base policy (fit to demonstrations) ->
the env the learner sees.

By the kind of action the task takes (envs.action_kind):
- target_pose (peg, gear, RJ-45): a DMP prior fit to one expert demo (or the hold prior), under a
  PoseComposer (rlfd.residual);
- cartesian_velocity (2-D box, 3-D cube, LRot): a velocity base under a VelocityComposer strategy; msvf and
  mlp bases are behaviour-cloned from expert demos (rlfd.priors.bc);
- joint_delta (friction_finger): the task itself, the policy acts directly.
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Any

import jax
import numpy as np

import envs
from envs.base import AssetError
from rlfd.config import ConfigError, ResolvedConfig, env_overrides, require_resolved, uses_demonstrations
from rlfd.priors import bases
from rlfd.priors.demos import load_demo
from rlfd.residual import PoseComposer, ResidualEnv, VelocityComposer

DEMO_KEY = 12345  # every seed's residual sits on the same base, from the same demonstrations
# An MSVF base's fit runs on the host CPU when the run's device is an accelerator: its minibatches of 100
# are too small to fill a GPU, and compiling the fit's second-order program for one is the longer part
# (LRot on an H200: 27.3 s on the host's 16 cores against 36.4 s on the card, docs/performance.md §2.6). The
# demonstrations stay on the device, where MJX steps their 15 envs faster than the host (23.1 s against
# 26.3 s there). The fitted field is then a constant of the programs compiled for the device.
FIT_ON_HOST = True


def fitting_device():
    """The context an MSVF base's fit runs in (FIT_ON_HOST)."""
    if not FIT_ON_HOST or jax.default_backend() == "cpu":
        return contextlib.nullcontext()
    return jax.default_device(jax.devices("cpu")[0])


@dataclasses.dataclass(frozen=True)
class Experiment:
    env: Any  # what the learner trains on: a ResidualEnv, or the task itself
    prior_record: dict  # how the base was made (goes into results.json)
    demo: dict[str, np.ndarray] | None  # the pose demonstration a DMP was fit to (None without a DMP)
    # Refined RL: (normaliser state, policy params) of the behaviour-cloned MLP PPO starts from.
    initial_policy: tuple[Any, Any] | None = None
    has_base: bool = True  # False: no base to evaluate alone (the "prior alone" row is skipped)
    # The fitted MSVF (rlfd.msvf.MSVFPolicy) of an msvf base: exported with the policy, so a loaded policy
    # runs on the very field it was trained on instead of a refit.
    base_params: Any = None
    # A goal-conditioned task's expert episodes (envs.goal_task.GoalTask.demonstrations), [episodes,
    # horizon, ...]: DPGfD-style replay beside the agent's transitions, and hindrl's goals.
    demonstrations: Any = None


def make_task(config: ResolvedConfig):
    """The task with the run's overrides (--env-config, and --dense-reward where the task has it)."""
    overrides = env_overrides(config)
    defaults = envs.default_config(config.env)
    if hasattr(defaults, "dense_reward"):
        overrides["dense_reward"] = config.dense_reward
    try:
        return envs.make(config.env, **overrides)
    except AssetError:
        raise
    except ValueError as e:  # a task refusing an --env-config value: the user's error, in one line
        raise ConfigError(f"--env-config: {e}") from None


def build(config: ResolvedConfig, msvf_policy: Any = None) -> Experiment:
    """The experiment `config` describes. `msvf_policy`: an already fitted MSVF for an msvf base (an
    exported policy's); none: fit one."""
    require_resolved(config)
    env = make_task(config)
    kind = envs.action_kind(config.env)
    if kind == "target_pose":
        experiment = _build_pose(config, env)
    elif kind == "cartesian_velocity":
        experiment = _build_velocity(config, env, msvf_policy)
    else:
        experiment = Experiment(env, {"base": "none", "strategy": "direct"}, None, has_base=False)
    if config.init_from:
        from rlfd.policy import load_policy_params

        sizes = (experiment.env.observation_size, experiment.env.action_size)
        start = load_policy_params(config.init_from, *sizes, config)
        record = {**experiment.prior_record, "init_from": str(config.init_from)}
        experiment = dataclasses.replace(experiment, initial_policy=start, prior_record=record)
    if not uses_demonstrations(config):
        return experiment
    demos = jax.device_get(env.demonstrations(jax.random.PRNGKey(DEMO_KEY), config.num_demos))
    goals = demos["achieved_goal"][:, -1]
    final = demos["reward"][:, -1] == jax.device_get(env.goal_reward(goals, goals))  # the goal term's on-goal value
    record = {
        **experiment.prior_record,
        "num_demos": config.num_demos,
        "demo_transitions": int(demos["reward"].size),
        "demo_successes": int(final.sum()),
    }
    return dataclasses.replace(experiment, demonstrations=demos, prior_record=record)


def _build_pose(config: ResolvedConfig, env) -> Experiment:
    demo = None
    if config.base == "dmp":
        if config.demo:
            demo = load_demo(config.demo)
            prior = bases.DMPPrior(bases.fit_dmp(demo), control_dt=env.dt)
            source, demo_physics = str(config.demo), ""
        else:
            expert = envs.make_expert(config.env, env)
            prior, demo = bases.fit_dmp_prior(env, expert, jax.random.PRNGKey(DEMO_KEY), config.demo_duration)
            source, demo_physics = f"scripted expert, key {DEMO_KEY}", bases.recording_physics(env)
        record = {
            "base": "dmp",
            "demo": source,
            "demo_physics": demo_physics,  # the engine the expert's demonstration ran on
            "demo_steps": int(len(demo["times"])),
            "demo_duration_s": float(demo["times"][-1] - demo["times"][0]),
        }
    else:
        prior = bases.HoldPrior(control_dt=env.dt, horizon=config.episode_length * env.dt)
        record = {"base": "none"}
    composer = PoseComposer(config.corrections, config.max_translation, config.max_rotation)
    return Experiment(ResidualEnv(env, prior, composer, config.episode_length), record, demo)


def _build_velocity(config: ResolvedConfig, env, msvf_policy: Any = None) -> Experiment:
    from rlfd.priors import msvf

    limit, goal_rotation = env.action_limit, env.goal_rotation
    record: dict[str, Any] = {"base": config.base, "strategy": config.strategy}
    demo, base, initial_policy = None, None, None
    if config.base == "linear":
        base = bases.LinearBase(limit, goal_rotation, config.linear_gain)
        record["gain"] = config.linear_gain
    elif config.base == "dmp":
        if config.demo:
            demo, source = load_demo(config.demo), str(config.demo)
        else:
            expert = envs.make_expert(config.env, env)
            demo = bases.record_hole_frame_demo(env, expert, jax.random.PRNGKey(DEMO_KEY), config.episode_length)
            if demo["success"] < 1:
                raise RuntimeError(f"the {config.env} expert demonstration failed; cannot fit a DMP to it")
            source = f"scripted expert, key {DEMO_KEY}"
        base = bases.DMPVelocityBase(bases.fit_dmp(demo), limit, goal_rotation, env.dt)
        record.update(
            demo=source, demo_steps=int(len(demo["times"])), demo_duration_s=float(demo["times"][-1] - demo["times"][0])
        )
    elif config.base == "msvf" and msvf_policy is not None:
        base = bases.MSVFBase(msvf_policy, limit, goal_rotation, msvf.msvf_velocity)
        record["bc"] = "loaded"
    elif config.base in ("msvf", "mlp"):
        base, initial_policy, cloned = _clone(config, env, limit, goal_rotation)
        record.update(cloned)
    has_base = base is not None
    composer = VelocityComposer(limit, config.strategy, config.residual_scale)
    residual_env = ResidualEnv(env, base if has_base else bases.ZeroBase(), composer, config.episode_length)
    base_params = base.params if isinstance(base, bases.MSVFBase) else None
    return Experiment(
        residual_env, record, demo, initial_policy=initial_policy, has_base=has_base, base_params=base_params
    )


def _clone(config: ResolvedConfig, env, limit, goal_rotation) -> tuple[Any, Any, dict]:
    """An msvf or mlp base behaviour-cloned from expert demonstrations: (the base or None, the cloned MLP's
    (normaliser, params) for refined RL or None, the record of the demonstrations and the fit)."""
    from rlfd.priors import bc, msvf

    expert = envs.make_expert(config.env, env)
    demos = bc.collect_demonstrations(
        env, expert, jax.random.PRNGKey(DEMO_KEY), config.num_demos, config.episode_length
    )
    record: dict[str, Any] = dict(
        num_demos=config.num_demos, demo_successes=int(demos["success"].sum()), bc_epochs=config.bc_epochs
    )
    k_fit = jax.random.PRNGKey(DEMO_KEY + 1)
    base, initial_policy = None, None
    if config.base == "msvf":
        with fitting_device():
            policy, report = bc.fit_msvf(env, demos, k_fit, epochs=config.bc_epochs, action_limit=np.asarray(limit))
        # The same field as jacfwd + solve (tests/test_msvf.py), 4.6x cheaper per step on CPU: one
        # forward-mode pass through the closed-form inverse, no 6x6 Jacobian to build and solve.
        policy = policy.replace(pullback="inverse_jvp")
        base = bases.MSVFBase(policy, limit, goal_rotation, msvf.msvf_velocity)
    else:
        # The refined policy sees what PPO's policy sees: the task's observation and the clock.
        clock = 1.0 - np.minimum(np.arange(demos["obs"].shape[1]) / config.episode_length, 1.0)
        clock = np.broadcast_to(clock[None, :, None], demos["obs"].shape[:2] + (1,))
        demos = {**demos, "obs": np.concatenate([demos["obs"], clock], axis=-1).astype(np.float32)}
        from rlfd.agents.networks import make_networks

        networks = make_networks(config, demos["obs"].shape[-1], 6)
        normalizer, params, report = bc.fit_mlp(
            env,
            demos,
            k_fit,
            epochs=config.bc_epochs,
            hidden=config.bc_hidden,
            networks=networks,
            action_limit=np.asarray(limit),
        )
        initial_policy = (normalizer, params)
    record["bc"] = {k: v for k, v in report.items() if not isinstance(v, (list, dict)) or k.endswith("loss")}
    return base, initial_policy, record


def build_env(config: ResolvedConfig) -> tuple[Any, dict]:
    """The env a run trains on and a record of how its base was made."""
    experiment = build(config)
    return experiment.env, experiment.prior_record
