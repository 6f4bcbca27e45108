"""Where one training iteration (one PPO update: unroll + SGD) spends its time on this machine.

    python benchmarks/profile_iteration.py --out DIR          # ~5 min on a 2-core CPU (both backends)

Each part is compiled as its own program with the iteration's shapes and timed (median of `rounds`
calls, all programs interleaved):
- update: rlfd.ppo.PPO.update, the whole iteration;
- unroll: the rollout with the stochastic policy (acting.generate_unroll);
- env: the same number of env steps with a zero residual (no policy);
- env_no_physics: the same, with the physics step replaced by the identity (the env's own logic only);
- policy: the policy network on the unroll's observations, unroll_length times;
- evaluate: one evaluation of `eval_episodes` deterministic episodes (train.py runs one per chunk);
- checkpoint: one synchronous save of the whole train state (rlfd.checkpoint; train.py saves one per chunk).
Derived: physics (env - env_no_physics, so on the env's own states and forces); policy inference; env
logic (prior, residual, impedance, auto-reset); unroll overhead (unroll - env - policy); PPO update
(normaliser, GAE, SGD epochs = update - unroll). Each time is the fastest of the interleaved calls: on a
shared machine the slower ones measure the neighbours.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import tempfile
from pathlib import Path

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from brax.training import acting  # noqa: E402

from rlfd.agents.ppo import PPO  # noqa: E402
from rlfd.checkpoint import Checkpointer  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "peg_insertion"
    num_envs: int = 256
    physics: tuple[str, ...] = ("mjx", "c")
    rounds: int = 3
    num_minibatches: int = 0
    """0: train.py's default for num_envs."""
    num_updates_per_batch: int = 0
    """SGD epochs per batch; 0: train.py's default."""
    eval_episodes: int = 100
    num_timesteps: int = 0
    """With num_evals, sets the updates per chunk in `chunk_s`; 0: train.py's default."""
    num_evals: int = 0
    out: str = "benchmarks/results/cpu"


def profile(args: Args, physics: str) -> dict:
    sizes = {
        "num_minibatches": args.num_minibatches,
        "num_updates_per_batch": args.num_updates_per_batch,
        "num_timesteps": args.num_timesteps,
        "num_evals": args.num_evals,
    }
    sizes = {k: v for k, v in sizes.items() if v}
    config = common.train_config(env=args.env, num_envs=args.num_envs, eval_episodes=args.eval_episodes, **sizes)
    env = common.residual_env(config, physics)
    task = env.env
    ppo = PPO(config, env)
    state = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    T, n_sub = config.unroll_length, task.n_substeps
    extra = ("truncation", "episode_end", "episode_success")
    policy = lambda s: ppo.make_policy((s.normalizer, s.params.policy))  # noqa: E731
    zeros = jnp.zeros((args.num_envs, env.action_size))

    def unroll(s):
        return acting.generate_unroll(ppo.train_env, s.env_state, policy(s), s.key, T, extra_fields=extra)[0]

    def env_only(s):
        return jax.lax.scan(lambda e, _: (ppo.train_env.step(e, zeros), None), s.env_state, None, length=T)[0]

    frozen = copy.copy(task)
    frozen._physics_step = lambda d: d  # noqa: SLF001 (the env with its physics taken out)
    frozen._control_period = frozen._scan_control_period  # noqa: SLF001 (C physics' period runs on the host)
    no_physics = PPO(config, dataclasses.replace(env, env=frozen)).train_env

    def env_no_physics(s):
        return jax.lax.scan(lambda e, _: (no_physics.step(e, zeros), None), s.env_state, None, length=T)[0]

    def policy_only(s):
        def body(k, _):
            k, k_act = jax.random.split(k)
            return k, policy(s)(s.env_state.obs + 1e-3 * jax.random.normal(k, s.env_state.obs.shape), k_act)[0]

        return jax.lax.scan(body, s.key, None, length=T)[1]

    programs = {
        "update": lambda s: ppo.update(s)[0].params,
        "unroll": unroll,
        "env": env_only,
        "env_no_physics": env_no_physics,
        "policy": policy_only,
        "evaluate": lambda s: ppo.evaluate(s),
    }
    compiled = {name: jax.jit(fn).lower(state).compile() for name, fn in programs.items()}
    calls = {name: (lambda c=c: c(state)) for name, c in compiled.items()}
    checkpoints = Checkpointer(Path(tempfile.mkdtemp(prefix="profile-checkpoints-")))
    saved = itertools.count()
    calls["checkpoint"] = lambda: checkpoints.save(next(saved), state)
    t = common.interleaved(calls, args.rounds)
    checkpoints.close()
    s = {name: min(t[name]["times_s"]) for name in calls}
    parts = {
        "physics": s["env"] - s["env_no_physics"],
        "policy inference": s["policy"],
        "env logic (prior, residual, impedance, reset)": s["env_no_physics"],
        "unroll overhead": s["unroll"] - s["env"] - s["policy"],
        "PPO update (normaliser, GAE, SGD)": s["update"] - s["unroll"],
    }
    return {
        "physics_backend": physics,
        "num_envs": args.num_envs,
        "num_minibatches": config.num_minibatches,
        "num_updates_per_batch": config.num_updates_per_batch,
        "eval_episodes": config.eval_episodes,
        "unroll_length": T,
        "n_substeps": n_sub,
        "seconds": s,
        "timings": t,
        "parts_s": parts,
        "parts_fraction": {k: v / s["update"] for k, v in parts.items()},
        # One chunk of train.py: its updates, one evaluation and one checkpoint.
        "chunk_s": {
            "updates": s["update"] * config.updates_per_checkpoint * config.checkpoints_per_eval,
            "evaluate": s["evaluate"],
            "checkpoint": s["checkpoint"],
        },
        "iteration_physics_steps_per_s": args.num_envs * T * n_sub / s["update"],
    }


def plot(record: dict, path: Path) -> None:
    plt = common.pyplot()
    rows = record["rows"]
    fig, ax = plt.subplots(figsize=(9, 1.6 + 1.2 * len(rows)))
    names = list(rows[0]["parts_s"])
    for i, row in enumerate(rows):
        left = 0.0
        for j, name in enumerate(names):
            v = row["parts_s"][name]
            ax.barh(i, v, left=left, color=f"C{j}", label=name if i == 0 else None)
            left += max(v, 0.0)
    ax.set_yticks(
        range(len(rows)),
        [f"physics={r['physics_backend']}\n{r['iteration_physics_steps_per_s']:,.0f} physics steps/s" for r in rows],
    )
    ax.set_xlabel("s per PPO update (one training iteration)")
    ax.set_title(
        f"{record['args']['env']}, {record['args']['num_envs']} envs, {record['machine']['device']} "
        f"(load {record['machine']['load_average_1min']})"
    )
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: Args) -> None:
    record: dict = {"args": dataclasses.asdict(args), "machine": common.machine(), "rows": []}
    for physics in args.physics:
        row = profile(args, physics)
        record["rows"].append(row)
        print(json.dumps(row), flush=True)
    record["machine_after"] = common.machine()
    out = Path(args.out)
    common.write_json(out, "profile_iteration", record)
    plot(record, out / "profile_iteration.png")
    print(f"wrote {out / 'profile_iteration.json'} and .png")


if __name__ == "__main__":
    main(common.cli(Args))
