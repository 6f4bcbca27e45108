"""What a residual on an insertion task's DMP prior can reach at best: scripted residuals that are told the
true receptacle pose, which the learnt policy never sees (it observes the estimated frame and the contact
wrench only).

- `prior`: the zero residual (the DMP alone).
- `oracle`: from the first step, the correction that moves the DMP's goal onto the true pose: the estimate's
  xy error in the estimated frame (and, with full-pose corrections, its yaw error), clipped to the bounds.
- `after_contact`: the same correction, applied only from the first step whose observed contact force
  exceeds `--contact-force`: the most a reactive policy could know, and when it could know it.
- `after_contact_lift`: that, plus the largest upward correction from the same step.
- `exploration`: what PPO's first training episodes do: the zero residual plus its initial exploration
  noise, `tanh` of a zero-mean normal of std `--noise-std` (train.py's `--init-noise-std`) every step.

Every policy runs the same `--episodes` deterministic episodes (one key). Writes `residual_ceiling.json`
(per policy the success rate with its standard error and the first contact step over the episodes; the
config and the machine) and `residual_ceiling.png` (the success rates).

    python benchmarks/residual_ceiling.py --corrections translation --env-config estimate_xy_error=0.004
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from common import ROOT, cli, machine, pyplot, train_config, write_json  # noqa: E402

POLICIES = ("prior", "oracle", "after_contact", "after_contact_lift", "exploration")


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "peg_insertion"
    """An insertion task (a target-pose task with a DMP prior)."""
    corrections: str = "translation"
    """translation or full_pose."""
    env_config: tuple[str, ...] = ()
    """NAME=VALUE overrides of the task's config, as train.py's --env-config (physics=c is added where unnamed
    and the task has it)."""
    episodes: int = 512
    """Deterministic episodes per policy."""
    seed: int = 7
    """Key of the episodes."""
    contact_force: float = 0.5
    """N: the observed contact force that counts as the first contact."""
    policies: tuple[str, ...] = POLICIES
    """Which of prior, oracle, after_contact, after_contact_lift, exploration to run."""
    noise_std: float = 0.5
    """The exploration policy's pre-squash standard deviation (train.py's --init-noise-std)."""
    out: pathlib.Path = ROOT / "benchmarks" / "results" / "cpu" / "residual_ceiling"


def main(args: Args) -> dict:
    import jax
    import jax.numpy as jnp
    import jaxlie
    import numpy as np

    from rlfd import compile_cache
    from rlfd.experiment import build

    unknown = sorted(set(args.policies) - set(POLICIES))
    if unknown or args.episodes < 1 or args.noise_std < 0:
        raise SystemExit(
            f"--policies {unknown} not in {POLICIES}, --episodes {args.episodes} < 1, "
            f"or --noise-std {args.noise_std} < 0"
        )
    import envs

    overrides = args.env_config
    backends = getattr(envs.task_class(args.env), "physics_backends", ())
    if "c" in backends and not any(item.startswith("physics=") for item in overrides):
        overrides = (*overrides, "physics=c")  # the faster engine on a CPU, where the task has it
    config = train_config(env=args.env, corrections=args.corrections, env_config=overrides)
    env = build(config).env
    task = env.unwrapped
    full_pose = config.corrections == "full_pose"

    def correction(info):
        """The residual action that moves the DMP's goal onto the true pose (in [-1, 1])."""
        frame = jaxlie.SO3(info["frame_quat"]).inverse()
        shift = frame.apply(info["goal_pos"] - info["goal_estimate_pos"]).at[2].set(0.0)
        action = jnp.clip(shift / config.max_translation, -1.0, 1.0)
        if not full_pose:
            return action
        turn = jaxlie.SO3(info["goal_quat"]) @ jaxlie.SO3(info["goal_estimate_quat"]).inverse()
        yaw = jnp.clip(turn.log()[2] / config.max_rotation, -1.0, 1.0)
        return jnp.concatenate([action, jnp.array([0.0, 0.0, yaw])])

    def episode(policy: str, key):
        state = env.reset(key)

        def body(carry, t):
            state, touched = carry
            force = jnp.linalg.norm(state.info["wrench"][:3])
            touched = jnp.maximum(touched, (force > args.contact_force).astype(jnp.float32))
            action = correction(state.info)
            if policy == "prior":
                action = jnp.zeros_like(action)
            elif policy == "exploration":
                noise = jax.random.normal(jax.random.fold_in(key, t), action.shape)
                action = jnp.tanh(args.noise_std * noise)
            elif policy.startswith("after_contact"):
                if policy.endswith("lift"):
                    action = action.at[2].set(1.0)
                action = action * touched
            state = env.step(state, action)
            return (state, touched), (state.metrics["success"], touched)

        steps = jnp.arange(config.episode_length)
        _, (success, touched) = jax.lax.scan(body, (state, jnp.zeros(())), steps)
        first = jnp.where(jnp.any(touched > 0), jnp.argmax(touched > 0), config.episode_length)
        return success[-1], first

    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.episodes)
    rows = {}
    for policy in args.policies:
        start = time.perf_counter()
        # The task's own XLA options on a CPU (the arm's: envs/insertion_arm.py), as train.py compiles it.
        run = compile_cache.jit_for(task, jax.vmap(lambda k, p=policy: episode(p, k)))
        success, first = map(np.asarray, run(keys))
        rows[policy] = {
            "success_rate": float(success.mean()),
            "success_rate_se": float(success.std() / np.sqrt(len(success))),
            "first_contact_step": {
                "median": float(np.median(first)),
                "min": int(first.min()),
                "max": int(first.max()),
            },
            "wall_s": round(time.perf_counter() - start, 1),
        }
        print(f"{policy:>20}: {100 * rows[policy]['success_rate']:.1f}% ± {100 * rows[policy]['success_rate_se']:.1f}")
    record = {
        "args": dataclasses.asdict(args),
        "config": {
            "env": config.env,
            "corrections": config.corrections,
            "env_config": list(overrides),
            "max_translation": config.max_translation,
            "max_rotation": config.max_rotation,
            "episode_length": config.episode_length,
            "control_dt": float(task.dt),
        },
        "policies": rows,
        "machine": machine(),
    }
    write_json(args.out, "residual_ceiling", record)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    names = list(rows)
    ax.bar(
        names, [100 * rows[n]["success_rate"] for n in names], yerr=[100 * rows[n]["success_rate_se"] for n in names]
    )
    ax.set_ylabel("success, %")
    ax.set_ylim(0, 105)
    ax.set_title(f"{config.env}, {config.corrections}: {' '.join(overrides)}", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out / "residual_ceiling.png", dpi=100)
    plt.close(fig)
    return record


if __name__ == "__main__":
    main(cli(Args))
