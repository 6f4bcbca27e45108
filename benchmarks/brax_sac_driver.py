"""Peer: Brax's own SAC driver (`brax.training.agents.sac.train`) against our compiled SAC loop, on the same
task, batch, networks and SAC settings, one after the other in one process.

    python benchmarks/brax_sac_driver.py --env reach_waypoints --num-envs 128 --grad-updates-per-step 16 \\
        --num-timesteps 409600 --num-evals 4 --out DIR

What is compared:
- env steps/s of training alone: ours = the steps of chunks 2.. over their training time (each chunk's
  evaluation timed apart, benchmarks/brax_driver.py's `_train_ours`, the run's own Trainer); Brax's = its
  own `training/sps`, median over epochs after the first (its first holds the compile);
- the work per env step is the same on both sides: `num_envs` transitions into the replay buffer, then
  `grad_updates_per_step` gradient steps of `batch_size` (temperature, critics, actor, Polyak targets);
  the networks are ours (rlfd.agents.networks.make_sac_networks) on both;
- success after the same env steps: both final policies evaluated by rlfd.evaluation on the same fresh
  deterministic episodes.

Brax's SAC differs by design: it collects one env step per gradient round (ours `unroll_length` steps,
the episode length on a goal-conditioned task, then their gradient steps), starts its normaliser empty
and replays each env's first episode after an auto-reset. Without relabelling on both sides (Brax has no
HER). Compatibility: brax 0.14.2 calls `jax.device_put_replicated`, removed in jax 0.10
(brax_driver.install_jax_shims adds it back in this process only).

Writes OUT/brax_sac_driver.json (both sides, the ratio, the machine and its load average before and after)
and OUT/brax_sac_driver.png (env steps/s per chunk / epoch, and the final success, of both).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from pathlib import Path

import brax_driver
import common
import jax
from brax.training.agents.sac import networks as sac_networks

from rlfd import evaluation
from rlfd.agents.networks import make_sac_networks
from rlfd.config import TrainConfig


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "reach_waypoints"
    num_envs: int = 128
    grad_updates_per_step: int = 16
    batch_size: int = 256
    replay_size: int = 262_144
    num_timesteps: int = 409_600
    num_evals: int = 4
    eval_episodes: int = 128
    seed: int = 0
    out: str = "benchmarks/results/cpu"


def train_config(args: Args) -> TrainConfig:
    return common.train_config(
        env=args.env,
        algo="sac",
        num_envs=args.num_envs,
        grad_updates_per_step=args.grad_updates_per_step,
        batch_size=args.batch_size,
        replay_size=args.replay_size,
        num_timesteps=args.num_timesteps,
        num_evals=args.num_evals,
        eval_episodes=args.eval_episodes,
        seed=args.seed,
        out="",
    )


def success_of(env, config, networks, normalizer, policy_params) -> float:
    """Deterministic success of a SAC policy on the fresh episodes both sides are judged on."""
    make_policy = sac_networks.make_inference_fn(networks)

    def success(normalizer, policy_params, keys):
        policy = make_policy((normalizer, policy_params), deterministic=True)
        act = lambda obs: policy(obs, jax.random.PRNGKey(0))[0]  # noqa: E731
        return evaluation.evaluate(env, act, keys, config.episode_length)["success"]

    keys = jax.random.split(jax.random.PRNGKey(brax_driver.EVAL_KEY), config.eval_episodes)
    return float(jax.jit(success)(normalizer, policy_params, keys))


def run_ours(config, env) -> dict:
    ours = brax_driver._train_ours(config, env)
    state, sac = ours.pop("state"), ours.pop("ppo")  # the run's learner, here SAC
    pick = lambda tree: jax.tree.map(lambda x: x[0], tree)  # noqa: E731 (one seed)
    ours["final_success"] = success_of(env, config, sac.networks, pick(state.normalizer), pick(state.params.policy))
    return ours


def run_brax(config, env) -> dict:
    from brax.training.agents.sac import train as brax_sac

    c = config
    networks = []

    def network_factory(observation_size, action_size, preprocess_observations_fn):
        size = observation_size[0] if isinstance(observation_size, tuple) else observation_size
        networks.append(make_sac_networks(c, size, action_size))
        return networks[-1]

    progress = []
    t0 = time.perf_counter()
    _, params, _ = brax_sac.train(
        environment=brax_driver.BraxEnv(env),
        num_timesteps=c.total_env_steps,
        episode_length=c.episode_length,
        num_envs=c.num_envs,
        num_eval_envs=c.eval_episodes,
        learning_rate=c.learning_rate,
        discounting=c.discounting,
        seed=c.seed,
        batch_size=c.batch_size,
        num_evals=c.num_evals + 1,
        normalize_observations=True,
        reward_scaling=c.reward_scaling,
        tau=c.tau,
        min_replay_size=c.batch_size,
        max_replay_size=c.replay_size,
        grad_updates_per_step=c.grad_updates_per_step,
        deterministic_eval=True,
        network_factory=network_factory,
        progress_fn=lambda step, m: progress.append((time.perf_counter() - t0, int(step), dict(m))),
    )
    sps = [float(p[2]["training/sps"]) for p in progress if "training/sps" in p[2]]
    return {
        "env_steps": progress[-1][1],
        "wall_s": time.perf_counter() - t0,
        "time_to_initial_eval_s": progress[0][0],
        "sps_per_epoch": sps,
        "env_steps_per_s": statistics.median(sps[1:]) if len(sps) > 1 else (sps or [None])[0],
        "final_success": success_of(env, c, networks[-1], params[0], params[1]),
    }


def plot(record: dict, path: Path) -> None:
    plt = common.pyplot()
    ours, brax = record["ours"], record["brax"]
    ours_rates = [
        record["ours"]["env_steps"] / record["args"]["num_evals"] / t for t in ours["train_s"]
    ]  # per chunk, training alone
    fig, (ax_rate, ax_success) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax_rate.plot(range(1, len(ours_rates) + 1), ours_rates, marker="o", label="ours (per chunk)")
    ax_rate.plot(range(1, len(brax["sps_per_epoch"]) + 1), brax["sps_per_epoch"], marker="s", label="Brax (per epoch)")
    ax_rate.set(xlabel="chunk / epoch (the first holds the compile)", ylabel="env steps/s, training alone")
    ax_rate.set_yscale("log")
    ax_rate.legend(fontsize=8)
    ax_rate.grid(alpha=0.3)
    ax_success.bar(["ours", "Brax"], [100 * ours["final_success"], 100 * brax["final_success"]], color=["C0", "C1"])
    ax_success.set(ylabel="final success on the same fresh episodes (%)", ylim=(0, 100))
    ratio = record["ratio_env_steps_per_s"]
    fig.suptitle(
        f"{record['machine']['device']}: our SAC loop vs Brax's sac.train, {record['args']['env']}, "
        f"{record['args']['num_envs']} envs; ours / Brax {ratio:.2f}"
        if ratio
        else record["machine"]["device"]
    )
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(args: Args) -> dict:
    brax_driver.install_jax_shims()
    config = train_config(args)
    if config.relabel != "none":
        raise SystemExit("error: Brax's SAC has no relabelling; compare without it")
    env = common.residual_env(config)
    record: dict = {"args": dataclasses.asdict(args), "machine": common.machine()}
    record["ours"] = run_ours(config, env)
    record["brax"] = run_brax(config, env)
    record["machine_after"] = common.machine()
    ours, brax = record["ours"]["env_steps_per_s"], record["brax"]["env_steps_per_s"]
    record["ratio_env_steps_per_s"] = ours / brax if ours and brax else None
    record["targets"] = {"ours_over_brax_env_steps_per_s": record["ratio_env_steps_per_s"], "target": 0.95}
    path = common.write_json(Path(args.out), "brax_sac_driver", record)
    plot(record, Path(args.out) / "brax_sac_driver.png")
    print(json.dumps({"ours": ours, "brax": brax, **record["targets"]}, indent=1), flush=True)
    print(f"wrote {path}")
    return record


if __name__ == "__main__":
    main(common.cli(Args))
