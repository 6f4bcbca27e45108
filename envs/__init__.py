"""The task registry: `envs.make(name, **overrides)`, `envs.names()`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from envs.base import MjxEnv, State, replace_config, validate_config

_REGISTRY: dict[str, tuple[Callable[..., MjxEnv], Callable[[], Any], Callable[..., Any]]] = {}


def register(
    name: str, env_class: Callable[..., MjxEnv], default_config: Callable[[], Any], expert: Callable[..., Any]
) -> None:
    """Adds a task, also one defined outside this package."""
    _REGISTRY[name] = (env_class, default_config, expert)


def names() -> list[str]:
    """Registered task names, computed when asked so late registrations show."""
    return sorted(_REGISTRY)


def _lookup(name: str):
    if name not in _REGISTRY:
        raise ValueError(f"unknown env {name!r}; valid: {', '.join(names())}")
    return _REGISTRY[name]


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


def make_expert(name: str, env: MjxEnv) -> Any:
    """The scripted demonstrator of task `name`, timed to `env`'s control period."""
    return _lookup(name)[2](control_dt=env.dt)


def _register_builtin() -> None:
    from envs import peg_insertion

    register(
        "peg_insertion", peg_insertion.PegInsertion, peg_insertion.default_config, peg_insertion.PegInsertionExpert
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


_register_builtin()

__all__ = [
    "MjxEnv",
    "State",
    "action_kind",
    "default_config",
    "make",
    "make_expert",
    "names",
    "register",
    "train_defaults",
    "validate_config",
]
