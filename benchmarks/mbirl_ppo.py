"""Reuse of a learned cost: PPO trained on placing with MBIRL's learned cost as its reward, evaluated from
the unseen start.

    python -u benchmarks/mbirl_ppo.py --out runs/mbirl_ppo      # 2-core CPU: 13 minutes at load average 7

1. The cost: `train.py irl`'s learning (rlfd/irl/run.py) of the time-dependent cost through the
   commanded-motion model from the placing expert's demonstration (`env.start(0)`), and of the default
   cost (nothing learnt: every weight 1), each writing its results.json (or `--irl-run` names one
   already made, for the learned row).
2. PPO (train.py's training, `rlfd.training.train`, N seeds in one vmap) on placing with three rewards:
   `reward=learned_cost cost_from=<the learned cost's results.json>` (minus the cost's term for the
   step), the same with the default cost's, and the task's own reward (the placement's indicator minus
   the mean keypoint distance). Its evaluations start from random resets, as its training episodes do.
   A control, by name only (`--rewards default_cost_scaled`): the default cost with PPO's
   `reward_scaling` the learned cost's mean weight (the same scale, uniform weights).
3. Every seed's final policy (its last checkpoint), run deterministically from `env.start(1)` (the unseen
   start, which no training episode starts from exactly), from `env.start(0)` (the demonstration's) and
   from `--eval-resets` random resets: the success (the capsule placed at the last step) and the final
   mean keypoint distance to the goal keypoints (cm), mean ± standard error over seeds.

Writes OUT/table.json and OUT/table.md, the irl runs under OUT/irl_<cost>/ and the PPO runs under
OUT/ppo_<reward>/.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import common
import jax
import jax.numpy as jnp
import numpy as np

import envs
from rlfd.config import IrlConfig, TrainConfig, resolve, validate, validate_irl
from rlfd.policy import _networks, restore_sweep
from rlfd.training import resumed_config
from rlfd.training import train as train_ppo

REWARDS = ("learned_cost", "default_cost", "task")
# Asked for by name only: the default cost with PPO's reward scaled by the learned cost's mean weight, which
# separates what the learned weights' scale does from what their shape over steps and keypoints does.
CONTROLS = ("default_cost_scaled",)


@dataclasses.dataclass(frozen=True)
class Args:
    out: str = "runs/mbirl_ppo"
    irl_run: str = ""  # a train.py irl run (directory or results.json) for the learned row; "": learn one
    irl_default_run: str = ""  # the same for the default cost's rows ("": run train.py irl --cost default)
    irl_cost: str = "time_dependent"
    irl_model: str = "commanded"
    irl_seeds: int = 3
    irl_outer_steps: int = 40
    cost_seed: int = 0  # which of the irl run's seeds' costs PPO is trained on
    seeds: int = 3  # PPO seeds, in one vmap
    num_envs: int = 64
    num_minibatches: int = 4
    num_timesteps: int = 128_000  # per seed
    num_evals: int = 4
    eval_episodes: int = 64  # training's own evaluations (random resets)
    eval_resets: int = 64  # random resets the final policies are also run from here
    rewards: tuple[str, ...] = REWARDS
    seed: int = 0


def _irl(out: Path, cost: str, args: Args) -> tuple[Path, dict]:
    """A `train.py irl` run of `cost`: its results.json and a summary."""
    from rlfd.irl.run import run

    config = IrlConfig(
        cost=cost,
        model=args.irl_model,
        seeds=args.irl_seeds,
        outer_steps=args.irl_outer_steps,
        seed=args.seed,
        out=str(out / f"irl_{cost}"),
    )
    validate_irl(config)
    record = run(config)
    return Path(record["json"]), _irl_summary(record)


def _irl_summary(record: dict) -> dict:
    return {
        "cost": record["cost"],
        "model": record["model"],
        "reproduction_final_distance_cm": {k: v["final_distance_cm_mean"] for k, v in record["results"].items()},
        "weights_mean_per_step_seed0": record["weights_mean_per_step"][0],
        "wall_time_s": record.get("wall_time_s"),
    }


def _seed_policies(run: Path):
    """Every seed's final (normaliser, policy parameters), stacked over seeds, from the run's last
    checkpoint, and the run's resolved config."""
    trainer, state = restore_sweep(run, resumed_config(str(run)))
    return trainer.config, jax.device_get((state.normalizer, state.params.policy))


def _evaluator(env, config, n_resets: int, seed: int):
    """A jitted program: (stacked policy parameters [S]) -> per seed and start row the final success and
    mean keypoint distance (m); rows: start(1), start(0), then `n_resets` random resets. The policies act
    on the task's observation, which is the same whatever the reward, so one program serves every run."""
    make_policy = _networks(config, env.observation_size, env.action_size)[1]
    resets = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(10_000 + seed), n_resets))
    starts = jax.tree.map(lambda a, b, r: jnp.concatenate([a[None], b[None], r]), env.start(1), env.start(0), resets)
    key = jax.random.PRNGKey(0)  # unused by the deterministic policy

    def one(params, start):
        act = make_policy(params, deterministic=True)

        def body(s, _):
            return env.step(s, act(s.obs, key)[0]), None

        final = jax.lax.scan(body, start, None, length=env.horizon)[0]
        return final.metrics["success"], final.metrics["keypoint_distance"]

    per_start = jax.vmap(one, in_axes=(None, 0))
    return jax.jit(jax.vmap(per_start, in_axes=(0, None))), starts


def _mean_se(x) -> dict:
    x = np.asarray(x, np.float64)
    se = float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0
    return {"mean": float(x.mean()), "se": se, "per_seed": x.tolist()}


def _fmt(v: dict, scale: float = 1.0, digits: int = 2) -> str:
    return f"{scale * v['mean']:.{digits}f} ± {scale * v['se']:.{digits}f}"


def write_table(out: Path, record: dict) -> None:
    common.write_json(out, "table", record)
    s = record["settings"]
    lines = [
        f"PPO on placing, {s['seeds']} seeds ({s['num_timesteps']:,} env steps each, {s['num_envs']} envs); "
        f"success and final keypoint distance (cm) of each seed's final policy, deterministic, mean ± "
        f"standard error over seeds. Learned cost: {s['irl_cost']} through {s['irl_model']}, seed "
        f"{s['cost_seed']}'s.",
        "",
        "| reward | success, start(1) (unseen) | distance cm, start(1) | success, start(0) (demo's) | "
        f"distance cm, start(0) | success, {s['eval_resets']} random resets | distance cm, resets | "
        "training's evaluation (random resets) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in record["results"].items():
        cells = [
            _fmt(row["start1"]["success"]),
            _fmt(row["start1"]["distance"], 100),
            _fmt(row["start0"]["success"]),
            _fmt(row["start0"]["distance"], 100),
            _fmt(row["resets"]["success"]),
            _fmt(row["resets"]["distance"], 100),
            _fmt(row["training_evaluation"]),
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    m = record["machine"]
    lines += [
        "",
        common.machine_line(m) + f"; wall {record['wall_s']:.0f} s.",
    ]
    (out / "table.md").write_text("\n".join(lines) + "\n")


def main(args: Args) -> dict:
    unknown = set(args.rewards) - set(REWARDS + CONTROLS)
    if unknown:
        raise SystemExit(f"--rewards {sorted(unknown)}: valid are {', '.join(REWARDS + CONTROLS)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    record = {"settings": dataclasses.asdict(args), "machine": common.machine(), "irl": {}, "results": {}}
    timings = {}

    # 1. The costs.
    sources = {}
    needs = {
        "learned_cost": {"learned_cost", "default_cost_scaled"} & set(args.rewards),
        "default_cost": {"default_cost", "default_cost_scaled"} & set(args.rewards),
    }
    for name, cost, given in (
        ("learned_cost", args.irl_cost, args.irl_run),
        ("default_cost", "default", args.irl_default_run),
    ):
        if not needs[name]:
            continue
        t0 = time.perf_counter()
        if given:
            path = Path(given)
            path = path / "results.json" if path.is_dir() else path
            sources[name] = path
            record["irl"][name] = _irl_summary(json.loads(path.read_text()))
        else:
            sources[name], record["irl"][name] = _irl(out, cost, args)
        timings[f"irl_{name}_s"] = time.perf_counter() - t0
    sources["default_cost_scaled"] = sources.get("default_cost")
    scale = 1.0
    if "default_cost_scaled" in args.rewards:
        learned = np.asarray(json.loads(sources["learned_cost"].read_text())["weights"])[args.cost_seed]
        scale = float(learned.mean())
        record["default_cost_scaled_reward_scaling"] = scale

    # 2. PPO on each reward.
    task_env = envs.make("placing")
    evaluate, runs = None, {}
    for name in args.rewards:
        t0 = time.perf_counter()
        env_config = () if name == "task" else ("reward=learned_cost", f"cost_from={sources[name]}")
        env_config += (f"cost_seed={args.cost_seed}",) if name != "task" else ()
        config = TrainConfig(
            env="placing",
            env_config=env_config,
            seeds=args.seeds,
            seed=args.seed,
            num_envs=args.num_envs,
            num_minibatches=args.num_minibatches,
            num_timesteps=args.num_timesteps,
            num_evals=args.num_evals,
            eval_episodes=args.eval_episodes,
            reward_scaling=scale if name == "default_cost_scaled" else 0.0,  # 0: the task's own (1)
            compile_cache=False,
            out=str(out / f"ppo_{name}"),
        )
        validate(config)
        result = train_ppo(resolve(config), progress=False)
        timings[f"ppo_{name}_s"] = time.perf_counter() - t0

        # 3. Each seed's final policy from the unseen start, the demonstration's and random resets.
        t0 = time.perf_counter()
        resolved, params = _seed_policies(Path(config.out))
        if evaluate is None:
            evaluate, starts = _evaluator(task_env, resolved, args.eval_resets, args.seed)
        success, distance = jax.device_get(evaluate(params, starts))  # [S, 2 + resets]
        runs[name] = {
            "start1": {"success": _mean_se(success[:, 0]), "distance": _mean_se(distance[:, 0])},
            "start0": {"success": _mean_se(success[:, 1]), "distance": _mean_se(distance[:, 1])},
            "resets": {"success": _mean_se(success[:, 2:].mean(1)), "distance": _mean_se(distance[:, 2:].mean(1))},
            "training_evaluation": _mean_se(result["success_rate"]),
            "env_config": list(env_config),
            "ppo_compile_s": result["compile_time_s"],
            "ppo_wall_s": result["wall_time_s"],
            "env_steps_per_s": result["env_steps_per_s"],
        }
        timings[f"evaluation_{name}_s"] = time.perf_counter() - t0
        record["results"] = runs
        record["timings_s"] = timings
        record["wall_s"] = time.perf_counter() - t_start
        write_table(out, record)  # after every run: a cut-off sweep keeps what it has
    return record


if __name__ == "__main__":
    record = main(common.cli(Args))
    print((Path(record["settings"]["out"]) / "table.md").read_text())
    print(json.dumps({"timings_s": record["timings_s"], "wall_s": record["wall_s"]}, indent=1))
