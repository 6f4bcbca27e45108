"""Manifold stable vector field (MSVF) policy on SE(3) (Urain, Tateo, Peters, RA-L 2022; docs/methods.md §4, §5).

    pose H, goal H_goal ──Log──> x̂ = Log(H_goal⁻¹ H) ──/scale──> x ──φ──> z ──> ż = −s(z) z / √(‖z‖² + ε²)
    ż ──J_φ⁻¹──> dx ──·scale──> dx̂ ──J_r(x̂), Ad_H──> [ṗ, ω] ──normalise to the limits──> action

- φ is a stack of affine couplings with tanh-bounded log-scales and shifts, zero-initialised (φ = id at
  init), invertible in closed form. It is centred, φ(x) = c(x) − c(0), so the field's only equilibrium in
  the chart is the goal whatever the weights; the loss still pulls c(0) to 0 (SmoothL1(φ(0), 0)) so that
  the raw stack agrees.
- ‖z‖ is a Lyapunov function: d‖z‖/dt = −s ‖z‖ / √(‖z‖² + ε²) < 0 away from the goal; ε (`softening`)
  turns the constant-speed field of the paper into a linear one near the goal (rate s/ε), so the
  velocity vanishes smoothly there instead of chattering.
- The chart is divided by a fixed per-group scale (metres and radians are not comparable); a positive
  diagonal map is a diffeomorphism, so stability is unchanged.
- Masked tasks (`active_axes`, 0/1; box_insertion_2d: x, z, ω_y): every coupling reads only the active
  coordinates and moves only the active ones, so φ = φ_a × id with φ_a a diffeomorphism of the active
  subspace. The task's planar poses form a subgroup; with the goal in it, its chart points lie in the
  active subspace and J_r and Ad keep that subspace, so on planar states z is planar, the field is the
  pullback of ż through φ_a, and the action mask removes nothing: the guarantee holds on the active
  subspace. With every axis active the stack is the full SE(3) one.
- "Normalised" output (seed 002): the velocity is divided by max(1, max_i |a_i| / limit_i), a positive
  scalar, so the direction (and the Lyapunov decrease) is kept and the env's per-axis clip never bites.
- The SO(3) log chart is cut at rotation angle π, so stability holds in the chart (R⁶), not on SE(3):
  chart points at the cut keep their translation velocity and get no rotation velocity (LieFlows masks
  them the same way), so a pose whose rotation reaches angle π stays there, and the cut holds spurious
  equilibria of the field on SE(3).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rlfd.priors import se3

# Coupling masks (True: the dimensions a layer conditions on and passes through; the rest it transforms).
# Translation/rotation splits alternate with mixed ones: with only the former, the translation part is an
# affine map of itself for a fixed rotation, and a path that curves in x-z (the lift position) could only
# be shaped through the rotation coordinates. Every split leaves box_insertion_2d's axes (x, z, ωy) on both
# sides, so each layer still acts when the stack is restricted to them.
COUPLING_MASKS = (
    (True, True, True, False, False, False),  # rotation | translation
    (False, False, False, True, True, True),  # translation | rotation
    (True, True, False, False, False, True),  # (z, ωx, ωy) | (x, y, ωz)
    (False, False, True, True, True, False),  # (x, y, ωz) | (z, ωx, ωy)
)
DEFAULT_ACTION_LIMIT = (0.1, 0.1, 0.1, 1.5, 1.5, 1.5)  # m/s, rad/s: the velocity tasks' clip
DEFAULT_CHART_SCALE = (0.05, 0.05, 0.05, 0.5, 0.5, 0.5)  # m, rad: a typical demo distance to the goal


class Conditioner(nn.Module):
    """(log-scale, shift) of the transformed dimensions from the conditioning ones; zero output at init."""

    hidden: int
    out: int

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = nn.tanh(nn.Dense(self.hidden)(x))
        h = nn.tanh(nn.Dense(self.hidden)(h))
        out = nn.Dense(2 * self.out, kernel_init=nn.initializers.zeros)(h)
        return out[: self.out], out[self.out :]


class AffineCoupling(nn.Module):
    """x_t -> x_t exp(a tanh(s(x_c))) + b tanh(t(x_c)), x_c unchanged: triangular, closed-form inverse.

    `active` (6,) of 0/1: the conditioner sees only the active coordinates of x_c and only the active ones
    of x_t move, so the layer is a coupling of the active axes times the identity on the others.
    """

    mask: tuple[bool, ...]
    hidden: int
    log_scale_bound: float
    shift_bound: float

    def setup(self):
        mask = np.asarray(self.mask)
        self._cond, self._trans = np.flatnonzero(mask), np.flatnonzero(~mask)
        self.conditioner = Conditioner(self.hidden, len(self._trans))

    def _scale_shift(self, x_cond: jax.Array, active: jax.Array) -> tuple[jax.Array, jax.Array]:
        s, t = self.conditioner(x_cond * active[self._cond])
        gate = active[self._trans]
        return gate * (self.log_scale_bound * jnp.tanh(s)), gate * (self.shift_bound * jnp.tanh(t))

    def __call__(self, x: jax.Array, active: jax.Array) -> jax.Array:
        log_scale, shift = self._scale_shift(x[self._cond], active)
        return x.at[self._trans].set(x[self._trans] * jnp.exp(log_scale) + shift)

    def inverse(self, z: jax.Array, active: jax.Array) -> jax.Array:
        log_scale, shift = self._scale_shift(z[self._cond], active)
        return z.at[self._trans].set((z[self._trans] - shift) * jnp.exp(-log_scale))


class MSVF(nn.Module):
    """The learnt parts of the field in the normalised chart: the coupling stack c and the speed s(z)."""

    hidden: int = 64  # seed 002: "64 features" for the MSVF base
    layers: int = 6
    speed_hidden: int = 100  # s = exp(tanh(MLP(z))), MLP 6 -> 100 -> 100 -> 1
    log_scale_bound: float = 1.0
    shift_bound: float = 2.0

    def setup(self):
        self.couplings = [
            AffineCoupling(COUPLING_MASKS[i % len(COUPLING_MASKS)], self.hidden, self.log_scale_bound, self.shift_bound)
            for i in range(self.layers)
        ]
        self.speed_layers = [nn.Dense(self.speed_hidden), nn.Dense(self.speed_hidden), nn.Dense(1)]

    def __call__(self, x: jax.Array) -> jax.Array:
        """The raw coupling stack c(x) on all axes (init touches every parameter through `speed` too)."""
        return self.coupling_stack(x, jnp.ones_like(x)) + 0.0 * self.speed(x)

    def coupling_stack(self, x: jax.Array, active: jax.Array) -> jax.Array:
        for layer in self.couplings:
            x = layer(x, active)
        return x

    def coupling_stack_inverse(self, z: jax.Array, active: jax.Array) -> jax.Array:
        for layer in reversed(self.couplings):
            z = layer.inverse(z, active)
        return z

    def speed(self, z: jax.Array) -> jax.Array:
        """s(z) = exp(tanh(MLP(z))) ∈ [1/e, e]."""
        h = nn.tanh(self.speed_layers[0](z))
        h = nn.tanh(self.speed_layers[1](h))
        return jnp.exp(jnp.tanh(self.speed_layers[2](h)[0]))


@struct.dataclass
class MSVFPolicy:
    """An MSVF policy: the network's parameters, the chart scale and the action limits (a pytree)."""

    net: Any  # flax params of MSVF
    chart_scale: jax.Array  # (6,), m and rad: x = x̂ / chart_scale
    action_limit: jax.Array  # (6,), m/s and rad/s
    active_axes: jax.Array  # (6,) of 0/1, 1 where the task moves the body (box_insertion_2d: x, z, ωy)
    hidden: int = struct.field(pytree_node=False, default=64)
    layers: int = struct.field(pytree_node=False, default=6)
    softening: float = struct.field(pytree_node=False, default=0.2)  # ε: ‖z‖ where the field turns linear
    pullback: str = struct.field(pytree_node=False, default="jacfwd")  # or "inverse_jvp" (same values)

    @property
    def module(self) -> MSVF:
        return MSVF(hidden=self.hidden, layers=self.layers)


def init_msvf(
    key: jax.Array,
    hidden: int = 64,
    layers: int = 6,
    chart_scale: Sequence[float] = DEFAULT_CHART_SCALE,
    action_limit: Sequence[float] = DEFAULT_ACTION_LIMIT,
    active_axes: Sequence[float] = (1.0,) * 6,
    softening: float = 0.2,
    pullback: str = "jacfwd",
) -> MSVFPolicy:
    """A zero-initialised MSVF policy: φ = id, the field −s(x) x / √(‖x‖² + ε²) in the scaled chart."""
    if pullback not in ("jacfwd", "inverse_jvp"):
        raise ValueError(f"pullback must be 'jacfwd' or 'inverse_jvp', not {pullback!r}")
    net = MSVF(hidden=hidden, layers=layers).init(key, jnp.zeros(6))
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    return MSVFPolicy(net, f32(chart_scale), f32(action_limit), f32(active_axes), hidden, layers, softening, pullback)


# -------------------------------------------------------------------- the field, pure functions of the policy
def coupling_stack(policy: MSVFPolicy, x: jax.Array) -> jax.Array:
    """The raw stack c(x) on the policy's active axes (c(0) is what the loss's SmoothL1(φ(0), 0) term pulls
    to zero)."""
    return policy.module.apply(policy.net, x, policy.active_axes, method=MSVF.coupling_stack)


def latent(policy: MSVFPolicy, x: jax.Array) -> jax.Array:
    """z = φ(x) = c(x) − c(0): the goal maps to the latent origin exactly."""
    return coupling_stack(policy, x) - coupling_stack(policy, jnp.zeros_like(x))


def latent_inverse(policy: MSVFPolicy, z: jax.Array) -> jax.Array:
    """x = φ⁻¹(z) in closed form."""
    offset = coupling_stack(policy, jnp.zeros_like(z))
    return policy.module.apply(policy.net, z + offset, policy.active_axes, method=MSVF.coupling_stack_inverse)


def latent_velocity(policy: MSVFPolicy, z: jax.Array) -> jax.Array:
    """ż = −s(z) z / √(‖z‖² + ε²): ‖z‖ falls at speed s far away and at rate s/ε near the origin."""
    s = policy.module.apply(policy.net, z, method=MSVF.speed)
    return -s * z / jnp.sqrt(jnp.sum(z**2) + policy.softening**2)


def chart_velocity(policy: MSVFPolicy, x: jax.Array) -> jax.Array:
    """dx = J_φ(x)⁻¹ ż(φ(x)) in the scaled chart.

    "jacfwd" builds J_φ (6 forward-mode passes) and solves; "inverse_jvp" uses J_φ(x)⁻¹ = J_φ⁻¹(φ(x)):
    one forward-mode pass through the closed-form inverse, no matrix at all.
    """
    if policy.pullback == "inverse_jvp":
        z = latent(policy, x)
        return jax.jvp(lambda u: latent_inverse(policy, u), (z,), (latent_velocity(policy, z),))[1]
    z, jac = latent(policy, x), jax.jacfwd(lambda u: latent(policy, u))(x)
    return jnp.linalg.solve(jac, latent_velocity(policy, z))


def normalise_to_limits(velocity: jax.Array, limit: jax.Array, active_axes: jax.Array) -> jax.Array:
    """The velocity on the task's axes, shrunk by one positive factor until every axis is within its limit."""
    velocity = velocity * active_axes
    return velocity / jnp.maximum(1.0, jnp.max(jnp.abs(velocity) / limit))


def msvf_velocity(
    policy: MSVFPolicy, p: jax.Array, rotation: jax.Array, p_goal: jax.Array, rotation_goal: jax.Array
) -> jax.Array:
    """The policy's action [ṗ (m/s), ω (rad/s)] of the body origin, in the frame the poses are in.

    Pure; jit and vmap over any of the arguments. The poses are (position (3,), rotation matrix (3, 3)).
    """
    goal, current = se3.pose(p_goal, rotation_goal), se3.pose(p, rotation)
    x_hat = se3.chart(goal, current)
    dx_hat = chart_velocity(policy, x_hat / policy.chart_scale) * policy.chart_scale
    # Only at the cut itself: a margin would park trajectories that reach it (they stop rotating there).
    dx_hat = jnp.where(se3.in_chart(x_hat, margin=1e-6), dx_hat, dx_hat.at[3:].set(0.0))
    velocity = se3.chart_velocity_to_velocity(goal, current, dx_hat)
    return normalise_to_limits(velocity, policy.action_limit, policy.active_axes)
