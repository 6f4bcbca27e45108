"""Domain randomisation of an insertion task's physics: K model variants, drawn once from the config's ranges.

A variant is the task's own model with four scales applied, each drawn uniformly from its range:
- friction: the friction of every contact pair that touches the part (all five coefficients);
- mass: the part's mass and its inertia (the controller's gravity compensation keeps the nominal mass);
- stiffness: the impedance controller's stiffness_pos and stiffness_rot (applied where the wrench is
  computed); the joint damping that carries the controller's damping term follows as
  2 zeta sqrt(k m) does, with the nominal mass: it scales by sqrt(stiffness);
- clearance: the fit's clearance per side, by growing or shrinking one box in x and y (the task's
  `clearance_geom`: the peg, the shaft, the plug): its half-widths change by (1 - scale) x the nominal
  clearance, so scale 0 is a line-to-line fit and 2 twice the clearance.
Constants MuJoCo derives from these (invweight0, subtree masses, dof_M0) are recomputed by mj_setConst, so
each variant is the model MuJoCo would compile for that part.

The variants serve both physics backends: C physics steps each env with its variant's MjModel, MJX
replaces the fields that differ between variants (`varying_fields`) with the env's row. Both backends
therefore draw from the same K models, and a key gives the same parameters on either.
"""

from __future__ import annotations

import copy
import math

import mujoco
import numpy as np

PHYSICS_SCALES = ("friction", "mass", "stiffness", "clearance")  # the config's `<name>_scale` ranges


def draw_scales(ranges: dict[str, tuple[float, float]], count: int, seed: int) -> dict[str, np.ndarray]:
    """`count` independent uniform draws of each named (low, high) range, in PHYSICS_SCALES order, from
    `seed`: the same seed gives the same variants. Returns name -> (count,) float64."""
    rng = np.random.default_rng(seed)
    return {name: rng.uniform(*ranges[name], size=count) for name in PHYSICS_SCALES}


def make_variant(
    base: mujoco.MjModel,
    scales: dict[str, float],
    part_body: int,
    clearance_geom: int | None,
    clearance: float,
) -> mujoco.MjModel:
    """`base` (untouched) with one variant's scales applied, its derived constants recomputed.

    Args:
        base: the task's compiled model, with the controller's nominal damping in dof_damping.
        scales: one value per PHYSICS_SCALES name.
        part_body: the part's body id.
        clearance_geom: the box whose x/y half-widths set the fit (None: clearance must be 1).
        clearance: the nominal clearance per side, m.
    Returns:
        A new MjModel of the same sizes as `base`.
    """
    m = copy.deepcopy(base)
    bodies = m.geom_bodyid
    touches = (bodies[m.pair_geom1] == part_body) | (bodies[m.pair_geom2] == part_body)
    m.pair_friction[touches] *= scales["friction"]
    m.body_mass[part_body] *= scales["mass"]
    m.body_inertia[part_body] *= scales["mass"]
    m.dof_damping[:] *= math.sqrt(scales["stiffness"])
    if clearance_geom is not None:
        m.geom_size[clearance_geom, :2] += (1.0 - scales["clearance"]) * clearance
        m.geom_aabb[clearance_geom, 3:] = m.geom_size[clearance_geom]  # a box's local bounding box
        m.geom_rbound[clearance_geom] = np.linalg.norm(m.geom_size[clearance_geom])
    elif scales["clearance"] != 1.0:
        raise ValueError("clearance_scale: this task names no clearance_geom, so its clearance cannot vary")
    mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


def varying_fields(base: mujoco.MjModel, variants: list[mujoco.MjModel]) -> dict[str, np.ndarray]:
    """The MjModel array fields in which some variant differs from `base`: name -> (K, ...) stacked values."""
    out = {}
    for name in dir(base):
        value = getattr(base, name, None)
        if isinstance(value, np.ndarray) and not name.startswith("_"):
            rows = np.stack([getattr(v, name) for v in variants])
            if not np.array_equal(rows, np.broadcast_to(value, rows.shape)):
                out[name] = rows
    return out
