"""MBIRL's bi-level optimisation (docs/methods.md §13): learn a cost's parameters ψ so that the actions
optimised on the cost reproduce a demonstration.

Inner loop: an open-loop action sequence u [T, A] takes `inner_steps` gradient steps (SGD at `inner_lr`)
on C_ψ(τ̂(u), z_goal), τ̂(u) the keypoint trajectory [T, K, 3] a differentiable rollout predicts (MJX, or
a learned keypoint model); the env takes tanh(u), so u is unconstrained and the env's clip to [-1, 1]
never zeroes a gradient. Outer loop: ψ takes `outer_steps` Adam steps on the imitation loss
L(ψ) = mean_{t,k} ‖τ̂(u*(ψ))_{t,k} − z_demo,t,k‖², u*(ψ) the inner loop's result, differentiated through
the inner loop's unrolled steps.

Why unrolled rather than implicit: with a few inner steps u*(ψ) is not a minimiser of C_ψ (the inner loop
stops far from convergence, and that truncated optimiser is exactly what reproduces behaviour at test time),
so the implicit function theorem's stationarity condition ∇_u C_ψ(u*) = 0 does not hold and its gradient
would be that of another problem; unrolling differentiates the procedure that is actually run, costs
`inner_steps` times a rollout's backward pass (a second-order term through each step) and needs no
Hessian solve. Everything is jitted; seeds are one vmap (`learn_cost_seeds`).

Through MJX the unrolled gradient differentiates MJX's step twice. Clear of the table MJX's constraint
solver has a zero search direction and its line search divides by a curvature floored at 1e-15, whose
second derivative overflows float32 (NaN); the placing task therefore runs the solver only where a
contact row is active (envs/placing.py `Placing._physics_step`), which leaves the physics and this exact
gradient as they are (docs/methods.md §13), rather than approximating the inner loop to first order.

Through MJX the second-order program is slow to compile (minutes on a CPU), so `weight_programs` and
`learn_costs` compile it once for all costs: each cost is C_ψ = Σ W_ψ ⊙ (ẑ − z_goal)² (costs.QuadraticCost),
so the bi-level loss depends on ψ only through W_ψ [T, K, 3] and dL/dψ = (∂W_ψ/∂ψ)ᵀ dL/dW: one jitted
program gives L and dL/dW for every (cost, seed) row in one vmap, a small jitted one pulls dL/dW back to
each cost's ψ and takes the Adam step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax

from envs.base import State
from rlfd.irl import costs as costs_lib
from rlfd.irl import dynamics

# actions [T, A] in [-1, 1] -> keypoints [T, K, 3] (of the states each action reaches)
Rollout = Callable[[jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class BilevelConfig:
    inner_steps: int = 10  # gradient steps on u per inner solve
    inner_lr: float = 0.05  # SGD's step on u (the cost's scale sets the rest: ψ also learns how far u moves)
    outer_steps: int = 60  # Adam steps on ψ
    outer_lr: float = 0.1
    init_noise: float = 0.05  # u0 ~ N(0, init_noise²) per entry: what the seeds change

    def validate(self) -> None:
        """Raises ValueError naming a bad field."""
        for name in ("inner_steps", "outer_steps"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name} {getattr(self, name)!r}: must be an integer >= 1")
        for name in ("inner_lr", "outer_lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} {getattr(self, name)!r}: must be > 0")
        if not self.init_noise >= 0:
            raise ValueError(f"init_noise {self.init_noise!r}: must be >= 0")


def mjx_rollout(env, start: State) -> Rollout:
    """The rollout through MJX: `env.step` from `start` under each action, scanned; its keypoints."""

    def rollout(actions: jax.Array) -> jax.Array:
        def body(s, a):
            n = env.step(s, a)
            return n, env.keypoints(n)

        return jax.lax.scan(body, start, actions)[1]

    return rollout


MODELS = ("mjx", "learned", "commanded")


def inner_model(env, model: str, starts: tuple, key: jax.Array, episodes: int, steps: int):
    """The inner loop's differentiable rollout for `model` (one of MODELS) from each of `starts` (placing's
    reset states).

    Returns:
      (origins: what each start's rollout begins from (the state, the hand's pose or its keypoints),
      rollout_of: origin -> Rollout, info: the learned model's fit (its episodes, steps and final training
      loss), empty for the others).
    """
    if model == "mjx":
        return starts, lambda s: mjx_rollout(env, s), {}
    if model == "commanded":
        return tuple(s.data.qpos for s in starts), lambda pose: lambda a: env.commanded_keypoints(pose, a), {}
    k_data, k_fit = jax.random.split(key)
    data = jax.jit(lambda k: dynamics.random_transitions(env, k, episodes))(k_data)
    keypoint_model, fit_losses = jax.jit(lambda k, d: dynamics.fit(k, d, steps=steps))(k_fit, data)
    info = {"episodes": episodes, "steps": steps, "final_training_loss": float(jnp.mean(fit_losses[-50:]))}
    return tuple(env.keypoints(s) for s in starts), keypoint_model.rollout, info


def imitation_loss(z: jax.Array, z_demo: jax.Array) -> jax.Array:
    """mean_{t,k} ‖z_{t,k} − z_demo,t,k‖² (m²) of two keypoint trajectories [T, K, 3]."""
    return jnp.mean(jnp.sum(jnp.square(z - z_demo), axis=-1))


def initial_actions(key: jax.Array, horizon: int, action_size: int, config: BilevelConfig) -> jax.Array:
    """u0 [T, A]: the inner loop's start, N(0, init_noise²)."""
    return config.init_noise * jax.random.normal(key, (horizon, action_size))


def inner_solve(cost, rollout: Rollout, z_goal: jax.Array, u0: jax.Array, config: BilevelConfig) -> jax.Array:
    """u* after `inner_steps` SGD steps on C_ψ(τ̂(tanh u), z_goal) from u0; differentiable in ψ (unrolled).

    Returns:
      u* [T, A] (unsquashed: the env takes tanh(u*)).
    """
    loss = lambda u: cost(rollout(jnp.tanh(u)), z_goal)

    def body(u, _):
        return u - config.inner_lr * jax.grad(loss)(u), None

    return jax.lax.scan(body, u0, None, length=config.inner_steps)[0]


def reproduce(cost, rollout: Rollout, z_goal: jax.Array, u0: jax.Array, config: BilevelConfig) -> jax.Array:
    """τ̂(u*(ψ)): the keypoint trajectory [T, K, 3] of the actions the inner loop finds on the cost."""
    return rollout(jnp.tanh(inner_solve(cost, rollout, z_goal, u0, config)))


def outer_loss(cost, rollout: Rollout, z_goal, z_demo, u0, config: BilevelConfig) -> jax.Array:
    """L(ψ) = imitation_loss(τ̂(u*(ψ)), z_demo)."""
    return imitation_loss(reproduce(cost, rollout, z_goal, u0, config), z_demo)


def learn_cost(cost, rollout: Rollout, z_goal, z_demo, u0, config: BilevelConfig):
    """`outer_steps` Adam steps on ψ (the cost's pytree leaves) against L(ψ).

    Returns:
      (the learned cost, the outer loss before each step [outer_steps]).
    """
    opt = optax.adam(config.outer_lr)

    def body(carry, _):
        c, opt_state = carry
        value, grad = jax.value_and_grad(outer_loss)(c, rollout, z_goal, z_demo, u0, config)
        updates, opt_state = opt.update(grad, opt_state, c)
        return (optax.apply_updates(c, updates), opt_state), value

    (cost, _), losses = jax.lax.scan(body, (cost, opt.init(cost)), None, length=config.outer_steps)
    return cost, losses


def learn_cost_seeds(cost, rollout: Rollout, z_goal, z_demo, keys: jax.Array, action_size: int, config):
    """`learn_cost` for each seed's u0 (drawn from `keys` [S, 2]), in one vmap.

    Returns:
      (the learned costs, stacked [S, ...], the outer losses [S, outer_steps]).
    """
    horizon = z_demo.shape[0]

    def one(key):
        return learn_cost(cost, rollout, z_goal, z_demo, initial_actions(key, horizon, action_size, config), config)

    return jax.vmap(one)(keys)


def _rows(tree, n: int):
    """Each leaf repeated along a new leading axis of n rows."""
    return jax.tree.map(lambda v: jnp.broadcast_to(v, (n, *jnp.shape(v))), tree)


def weight_programs(rollout_of: Callable[..., Rollout], config: BilevelConfig):
    """The two jitted programs the costs share, each vmapped over rows:

    - `value_and_grad(W [N, T, K, 3], origin [N, ...], z_goal [N, K, 3], z_demo [N, T, K, 3], u0 [N, T, A])`
      -> (L [N], dL/dW [N, T, K, 3]), the bi-level loss of QuadraticCost(W) and its gradient;
    - `solve(W, origin, z_goal, u0)` -> the inner loop's actions tanh(u*) [N, T, A], what an env executes.

    `rollout_of(origin)` is the rollout from an origin: a start State for MJX (`lambda s: mjx_rollout(env,
    s)`), start keypoints for a learned model (`model.rollout`).
    """

    def value_and_grad(weights, origin, z_goal, z_demo, u0):
        f = lambda w: outer_loss(costs_lib.QuadraticCost(w), rollout_of(origin), z_goal, z_demo, u0, config)
        return jax.value_and_grad(f)(weights)

    def solve(weights, origin, z_goal, u0):
        return jnp.tanh(inner_solve(costs_lib.QuadraticCost(weights), rollout_of(origin), z_goal, u0, config))

    return jax.jit(jax.vmap(value_and_grad)), jax.jit(jax.vmap(solve))


def learn_costs(
    initial: dict,
    programs,
    origin,
    z_goal,
    z_demo,
    u0: jax.Array,
    config: BilevelConfig,
    on_step: Callable[[int, jax.Array], None] | None = None,
):
    """Learns several costs at once on one demonstration: `outer_steps` Adam steps on each cost's ψ, every
    step one call of the shared program over all (cost, seed) rows.

    Args:
      initial: name -> a cost (one for all seeds; costs without leaves, as DefaultCost, are not learnt).
      programs: `weight_programs(...)`.
      origin: the rollout's origin (a start State, or start keypoints), one for all rows.
      z_goal: [K, 3]. z_demo: the demonstration's keypoints [T, K, 3].
      u0: the seeds' initial actions [S, T, A].
      on_step: called after each outer step is dispatched, with its index and its outer losses (a progress
        bar blocks on them; the first step's wait includes the compile).

    Returns:
      (name -> the learned costs stacked over seeds [S, ...], name -> the outer loss before each step
      [S, outer_steps]).
    """
    value_and_grad, _ = programs
    names = [n for n, c in initial.items() if jax.tree.leaves(c)]
    seeds = u0.shape[0]
    horizon, num_keypoints = z_demo.shape[0], z_demo.shape[1]
    rows = len(names) * seeds
    opt = optax.adam(config.outer_lr)
    learned = {n: _rows(initial[n], seeds) for n in names}
    opt_state = {n: jax.vmap(opt.init)(learned[n]) for n in names}
    fixed = (_rows(origin, rows), _rows(z_goal, rows), _rows(z_demo, rows), jnp.tile(u0, (len(names), 1, 1)))

    weights = lambda c: costs_lib.weights_of(c, horizon, num_keypoints)

    @jax.jit
    def all_weights(learned):
        return jnp.concatenate([jax.vmap(weights)(learned[n]) for n in names])

    @jax.jit
    def update(learned, opt_state, grad_w):
        grad_w = grad_w.reshape(len(names), seeds, *grad_w.shape[1:])
        out, states = {}, {}
        for i, n in enumerate(names):

            def one(c, s, g):
                _, pull = jax.vjp(weights, c)
                updates, s = opt.update(pull(g)[0], s, c)
                return optax.apply_updates(c, updates), s

            out[n], states[n] = jax.vmap(one)(learned[n], opt_state[n], grad_w[i])
        return out, states

    losses = []
    for i in range(config.outer_steps):  # each step two compiled calls, dispatched without waiting
        value, grad_w = value_and_grad(all_weights(learned), *fixed)
        learned, opt_state = update(learned, opt_state, grad_w)
        losses.append(value)
        if on_step is not None:
            on_step(i, value)
    losses = jnp.stack(losses, axis=1).reshape(len(names), seeds, config.outer_steps) if names else None
    return learned, {n: losses[i] for i, n in enumerate(names)}
