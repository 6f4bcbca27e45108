"""Cost representations over keypoint trajectories, MBIRL's four (docs/methods.md §13).

Each cost is an immutable pytree with `init(...)` and `__call__(z, z_goal) -> scalar`, z the predicted
keypoint trajectory [T, K, 3] and z_goal the goal keypoints [K, 3]. Its learnable leaves are log-weights:
the weights exp(θ) stay positive, so no cost the outer loop reaches rewards moving away from the goal
(which would make the inner loop diverge), and θ = 0 makes every learned cost the default one. Static
structure (the horizon, the number of basis functions) is a non-pytree field.

    weighted        C = Σ_k Σ_x ψ_{k,x} Σ_t (ẑ_{t,k,x} − z_goal,k,x)²
    time-dependent  C = Σ_t Σ_k Σ_x ψ_{t,k,x} (ẑ_{t,k,x} − z_goal,k,x)²
    RBF             C = Σ_t Σ_k Σ_x Σ_j ψ_{j,k,x} φ_j(s_t) (ẑ_{t,k,x} − z_goal,k,x)²,
                    φ_j(s) = exp(−(s − μ_j)² / (2 σ²)), s_t = t / (T − 1), μ_j evenly in [0, 1]
    default         C = Σ_t ‖ẑ_t − z_goal‖²

(x the coordinate: the seed's slides weight x and y of image keypoints apart; here the three world
coordinates.)
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


def _squared_error(z: jax.Array, z_goal: jax.Array) -> jax.Array:
    """(ẑ_{t,k,x} − z_goal,k,x)², [T, K, 3]."""
    return jnp.square(z - z_goal[None])


@flax.struct.dataclass
class DefaultCost:
    """C = Σ_t ‖ẑ_t − z_goal‖²: no parameters (the outer loop leaves it as it is)."""

    @classmethod
    def init(cls, horizon: int, num_keypoints: int) -> DefaultCost:
        del horizon, num_keypoints
        return cls()

    def weights(self, horizon: int) -> jax.Array:
        return jnp.ones((horizon, 1, 1))

    def __call__(self, z: jax.Array, z_goal: jax.Array) -> jax.Array:
        return jnp.sum(_squared_error(z, z_goal))


@flax.struct.dataclass
class WeightedCost:
    """C = Σ_{k,x} ψ_{k,x} Σ_t (ẑ − z_goal)²: one weight per keypoint and coordinate, ψ = exp(log_weights)."""

    log_weights: jax.Array  # [K, 3]

    @classmethod
    def init(cls, horizon: int, num_keypoints: int) -> WeightedCost:
        del horizon
        return cls(jnp.zeros((num_keypoints, 3)))

    def weights(self, horizon: int) -> jax.Array:
        """ψ broadcast over time, [T, K, 3]."""
        return jnp.broadcast_to(jnp.exp(self.log_weights), (horizon, *self.log_weights.shape))

    def __call__(self, z: jax.Array, z_goal: jax.Array) -> jax.Array:
        return jnp.sum(self.weights(z.shape[0]) * _squared_error(z, z_goal))


@flax.struct.dataclass
class TimeDependentCost:
    """C = Σ_{t,k,x} ψ_{t,k,x} (ẑ − z_goal)²: a weight per step, keypoint and coordinate."""

    log_weights: jax.Array  # [T, K, 3]

    @classmethod
    def init(cls, horizon: int, num_keypoints: int) -> TimeDependentCost:
        return cls(jnp.zeros((horizon, num_keypoints, 3)))

    def weights(self, horizon: int) -> jax.Array:
        del horizon
        return jnp.exp(self.log_weights)

    def __call__(self, z: jax.Array, z_goal: jax.Array) -> jax.Array:
        if z.shape[0] != self.log_weights.shape[0]:
            raise ValueError(f"trajectory of {z.shape[0]} steps; this cost has weights for {self.log_weights.shape[0]}")
        return jnp.sum(self.weights(z.shape[0]) * _squared_error(z, z_goal))


@flax.struct.dataclass
class RBFCost:
    """C = Σ_{t,k,x} (Σ_j ψ_{j,k,x} φ_j(s_t)) (ẑ − z_goal)²: J Gaussian basis functions of normalised time
    s_t = t / (T − 1), centres evenly spaced in [0, 1], width `width` (in s), a weight per basis function,
    keypoint and coordinate. The φ_j are normalised to sum to 1 at each step, so θ = 0 weighs every step 1
    (the default cost). Its weights are smooth in time and defined for any horizon."""

    log_weights: jax.Array  # [J, K, 3]
    width: float = flax.struct.field(pytree_node=False, default=0.15)

    @classmethod
    def init(cls, horizon: int, num_keypoints: int, num_basis: int = 5, width: float = 0.15) -> RBFCost:
        del horizon
        if num_basis < 1 or width <= 0:
            raise ValueError(f"num_basis {num_basis} must be >= 1 and width {width} > 0")
        return cls(jnp.zeros((num_basis, num_keypoints, 3)), width)

    def basis(self, horizon: int) -> jax.Array:
        """φ_j(s_t), normalised to sum to 1 over j at each step, [T, J]."""
        num_basis = self.log_weights.shape[0]
        s = jnp.linspace(0.0, 1.0, horizon)
        centres = jnp.linspace(0.0, 1.0, num_basis)
        phi = jnp.exp(-jnp.square(s[:, None] - centres[None]) / (2 * self.width**2))
        return phi / jnp.sum(phi, axis=1, keepdims=True)

    def weights(self, horizon: int) -> jax.Array:
        """Σ_j ψ_j φ_j(s_t), [T, K, 3]."""
        return jnp.einsum("tj,jkx->tkx", self.basis(horizon), jnp.exp(self.log_weights))

    def __call__(self, z: jax.Array, z_goal: jax.Array) -> jax.Array:
        return jnp.sum(self.weights(z.shape[0]) * _squared_error(z, z_goal))


@flax.struct.dataclass
class QuadraticCost:
    """C = Σ_{t,k,x} W_{t,k,x} (ẑ − z_goal)² for given weights W [T, K, 3] (or broadcastable to it).

    Every cost above is this with W = cost.weights(T): the inner loop sees ψ only through W_ψ, so one
    program differentiating the bi-level loss in W serves all four (rlfd.irl.bilevel.weight_programs)."""

    weights: jax.Array

    def __call__(self, z: jax.Array, z_goal: jax.Array) -> jax.Array:
        return jnp.sum(self.weights * _squared_error(z, z_goal))


def weights_of(cost, horizon: int, num_keypoints: int) -> jax.Array:
    """W_ψ [T, K, 3] of any of the four costs: C_ψ(ẑ) = QuadraticCost(W_ψ)(ẑ)."""
    return jnp.broadcast_to(cost.weights(horizon), (horizon, num_keypoints, 3))


COSTS = {"weighted": WeightedCost, "time_dependent": TimeDependentCost, "rbf": RBFCost, "default": DefaultCost}


def make_cost(name: str, horizon: int, num_keypoints: int):
    """The cost `name` (one of COSTS) at its initial parameters (all weights 1: the default cost).

    Raises:
      ValueError: an unknown name.
    """
    if name not in COSTS:
        raise ValueError(f"unknown cost {name!r}; valid: {', '.join(COSTS)}")
    return COSTS[name].init(horizon, num_keypoints)
