"""The task registry: `envs.make(name, **overrides)`, `envs.names()`.

Tasks come from three places: the built-in ones (registered below), any module that calls `register`
(`train.py --import MODULE` imports one), and installed packages that declare an entry point in the group
`rlfd.envs`, e.g. in their pyproject.toml:

    [project.entry-points."rlfd.envs"]
    my_peg = "my_pkg.tasks:register"    # a function called with no arguments, or a module ("my_pkg.tasks")

The entry points are loaded once, the first time a name is looked up or the names are listed.
"""

from __future__ import annotations

import functools
import importlib.metadata
import types
from collections.abc import Callable
from typing import Any

from envs.base import MjxEnv, State, replace_config, validate_config

ENTRY_POINT_GROUP = "rlfd.envs"

_REGISTRY: dict[str, tuple[Callable[..., MjxEnv], Callable[[], Any], Callable[..., Any] | None]] = {}
_entry_points_loaded = False


class EntryPointError(ImportError):
    """An installed `rlfd.envs` entry point failed to load: its message names the entry point and its package."""


def register(
    name: str,
    env_class: Callable[..., MjxEnv],
    default_config: Callable[[], Any],
    expert: Callable[..., Any] | None,
) -> None:
    """Adds a task, also one defined outside this package; a name registered again is replaced.

    Args:
      name: the task's name (`train.py --env NAME`).
      env_class: builds the task from a config: `env_class(config)`.
      default_config: returns the task's default config, a frozen dataclass.
      expert: builds the scripted demonstrator, `expert(control_dt=env.dt)`; None for a task without one
        (its DMP prior is then fit to a recorded demonstration, `train.py --demo FILE.npz`).
    """
    _REGISTRY[name] = (env_class, default_config, expert)


def load_entry_points() -> None:
    """Loads the installed packages' `rlfd.envs` entry points, once per process (later calls return at once).

    An entry point names a module (importing it registers its tasks) or a callable (called with no
    arguments; it registers them).

    Raises:
      EntryPointError: an entry point failed to import or to run; it is tried again at the next call.
    """
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True  # first: an entry point that itself lists the names does not recurse
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        dist = f" of package {ep.dist.name}" if getattr(ep, "dist", None) is not None else ""
        try:
            target = ep.load()
            if callable(target) and not isinstance(target, types.ModuleType):
                target()
        except Exception as e:  # whatever a third-party package raises: named, not a bare traceback
            _entry_points_loaded = False
            raise EntryPointError(
                f"entry point {ep.name} = {ep.value!r} (group {ENTRY_POINT_GROUP}{dist}) failed to load: "
                f"{type(e).__name__}: {e}"
            ) from e


def names() -> list[str]:
    """Registered task names, computed when asked so late registrations show (entry points loaded first)."""
    load_entry_points()
    return sorted(_REGISTRY)


def _lookup(name: str):
    if name not in _REGISTRY:
        load_entry_points()
    if name not in _REGISTRY:
        raise ValueError(f"unknown env {name!r}; valid: {', '.join(names())}")
    return _REGISTRY[name]


def task_class(name: str) -> type:
    """The class registered as task `name`."""
    return _lookup(name)[0]


def default_config(name: str) -> Any:
    return _lookup(name)[1]()


def train_defaults(name: str) -> dict[str, Any]:
    """Task `name`'s own training presets (MjxEnv.train_defaults): what rlfd.config.resolve fills in."""
    return dict(_lookup(name)[0].train_defaults)


def action_kind(name: str) -> str:
    """What task `name`'s `step` takes (MjxEnv.action_kind), known without building it."""
    return _lookup(name)[0].action_kind


def make(name: str, **overrides: Any) -> MjxEnv:
    """The task `name` with its default config, fields replaced by `overrides`. Raises ValueError for an
    unknown field or a config the task cannot run (envs.validate_config), before anything is built."""
    env_class, config_fn, _ = _lookup(name)
    config = replace_config(config_fn(), overrides)
    validate_config(config)
    return env_class(config)


def has_expert(name: str) -> bool:
    """Whether task `name` was registered with a scripted demonstrator."""
    return _lookup(name)[2] is not None


def make_expert(name: str, env: MjxEnv) -> Any:
    """The scripted demonstrator of task `name`, timed to `env`'s control period.

    Raises:
      ValueError: the task was registered without one.
    """
    expert = _lookup(name)[2]
    if expert is None:
        raise ValueError(f"task {name!r} has no scripted expert: fit its prior to a demonstration (--demo FILE.npz)")
    return expert(control_dt=env.dt)


def _register_builtin() -> None:
    from envs import peg_insertion

    register(
        "peg_insertion", peg_insertion.PegInsertion, peg_insertion.default_config, peg_insertion.PegInsertionExpert
    )

    from envs import peg_insertion_arm

    register(
        "peg_insertion_arm",
        peg_insertion_arm.PegInsertionArm,
        peg_insertion_arm.default_config,
        peg_insertion_arm.PegInsertionArmExpert,
    )

    from envs import gear_insertion, rj45_insertion

    register(
        "gear_insertion",
        gear_insertion.GearInsertion,
        gear_insertion.default_config,
        gear_insertion.GearInsertionExpert,
    )
    register(
        "rj45_insertion",
        rj45_insertion.RJ45Insertion,
        rj45_insertion.default_config,
        rj45_insertion.RJ45InsertionExpert,
    )

    from envs import gear_insertion_arm, rj45_insertion_arm

    register(
        "gear_insertion_arm",
        gear_insertion_arm.GearInsertionArm,
        gear_insertion_arm.default_config,
        gear_insertion_arm.GearInsertionArmExpert,
    )
    register(
        "rj45_insertion_arm",
        rj45_insertion_arm.RJ45InsertionArm,
        rj45_insertion_arm.default_config,
        rj45_insertion_arm.RJ45InsertionArmExpert,
    )

    from envs import box_insertion_2d, cube_insertion_3d, lrot

    register(
        "box_insertion_2d",
        box_insertion_2d.BoxInsertion2D,
        box_insertion_2d.default_config,
        box_insertion_2d.BoxInsertion2DExpert,
    )
    register(
        "cube_insertion_3d",
        cube_insertion_3d.CubeInsertion3D,
        cube_insertion_3d.default_config,
        cube_insertion_3d.CubeInsertion3DExpert,
    )
    register("lrot", lrot.LRot, lrot.default_config, lrot.LRotExpert)

    from envs import friction_finger

    register(
        "friction_finger",
        friction_finger.FrictionFinger,
        friction_finger.default_config,
        friction_finger.FrictionFingerExpert,
    )

    from envs import reach_waypoints

    register(
        "reach_waypoints",
        reach_waypoints.ReachWaypoints,
        reach_waypoints.default_config,
        reach_waypoints.ReachWaypointsExpert,
    )

    from envs import bring_near

    register("bring_near", bring_near.BringNear, bring_near.default_config, bring_near.BringNearExpert)
    register(
        "bring_near_orient",
        bring_near.BringNear,
        bring_near.orient_config,
        functools.partial(bring_near.BringNearExpert, orient=True),
    )

    from envs import bimanual_insertion

    register(
        "bimanual_insertion",
        bimanual_insertion.BimanualInsertion,
        bimanual_insertion.default_config,
        bimanual_insertion.BimanualInsertionExpert,
    )

    from envs import placing

    register("placing", placing.Placing, placing.default_config, placing.PlacingExpert)


_register_builtin()

__all__ = [
    "ENTRY_POINT_GROUP",
    "EntryPointError",
    "MjxEnv",
    "State",
    "action_kind",
    "default_config",
    "has_expert",
    "load_entry_points",
    "make",
    "make_expert",
    "names",
    "register",
    "train_defaults",
    "validate_config",
]
