"""Offscreen videos of rollouts with `mujoco.Renderer` (EGL by default, OSMesa with MUJOCO_GL=osmesa).

The GL backend is chosen when mujoco is first imported (MUJOCO_GL), and an unusable backend makes that
import fail: `import_mujoco_for_rendering` picks EGL unless MUJOCO_GL is set and names what to install.
Training never needs GL.
"""

from __future__ import annotations

import os
import pathlib
import warnings

import numpy as np

# Debian packages that provide each backend's library.
_PACKAGES = {"egl": "libegl1 libgl1-mesa-dri", "osmesa": "libosmesa6", "glfw": "libglfw3 (and a display)"}


class RenderError(RuntimeError):
    """Offscreen rendering is unavailable; the message names what to install."""


def import_mujoco_for_rendering():
    """Imports mujoco with a headless GL backend (EGL unless MUJOCO_GL says otherwise)."""
    import sys

    if "mujoco" not in sys.modules:
        os.environ.setdefault("MUJOCO_GL", "egl")
    backend = os.environ.get("MUJOCO_GL", "glfw").lower() or "glfw"
    try:
        import mujoco
    except Exception as e:  # mujoco loads the backend's library on import
        raise RenderError(
            f"importing mujoco with MUJOCO_GL={backend} failed ({type(e).__name__}: "
            f"{str(e).splitlines()[0][:120]}); on Debian/Ubuntu: apt-get install "
            f"{_PACKAGES.get(backend, _PACKAGES['egl'])}, or set MUJOCO_GL=egl / osmesa"
        ) from None
    return mujoco


def make_renderer(mj_model, width: int, height: int):
    import mujoco

    mj_model.vis.global_.offwidth = max(int(mj_model.vis.global_.offwidth), width)
    mj_model.vis.global_.offheight = max(int(mj_model.vis.global_.offheight), height)
    backend = os.environ.get("MUJOCO_GL", "glfw").lower() or "glfw"
    try:
        return mujoco.Renderer(mj_model, height=height, width=width)
    except Exception as e:  # each backend fails differently when its library is missing
        package = _PACKAGES.get(backend, "libegl1 libgl1-mesa-dri")
        raise RenderError(
            f"offscreen rendering with MUJOCO_GL={backend} failed ({type(e).__name__}: "
            f"{str(e).splitlines()[0][:120] if str(e) else 'no message'}); on Debian/Ubuntu: "
            f"apt-get install {package}, or set MUJOCO_GL=egl / osmesa"
        ) from None


def _marker(scene, pos, rgba, size):
    """A small sphere drawn into the scene (not part of the physics)."""
    import mujoco

    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(
        scene.geoms[scene.ngeom],
        mujoco.mjtGeom.mjGEOM_SPHERE,
        np.array([size, 0, 0]),
        np.asarray(pos, np.float64),
        np.eye(3).ravel(),
        np.asarray(rgba, np.float32),
    )
    scene.ngeom += 1


def task_view(task) -> tuple[np.ndarray | None, float]:
    """The task's camera for render_frames: (look-at point or None to follow the hole, distance in m)."""
    lookat = None if task.render_lookat is None else np.asarray(task.render_lookat, np.float64)
    return lookat, task.render_distance


def render_frames(
    mj_model,
    frames: dict[str, np.ndarray],
    width: int,
    height: int,
    lookat: np.ndarray | None = None,
    distance: float = 0.28,
) -> np.ndarray:
    """Images (N, H, W, 3) of the states in `frames`, seen from `distance` (m) at `lookat` (default: just
    above the first mocap body): `qpos` (N, nq), `mocap_pos` (N, nmocap, 3),
    `mocap_quat` (N, nmocap, 4), optional `target` (N, 3) (the commanded pose, drawn green),
    `estimate` (N, 3) (where the prior aims, drawn blue) and `success` (N,) (a bar at the top:
    green once the episode succeeds, grey before)."""
    import mujoco

    renderer = make_renderer(mj_model, width, height)
    data = mujoco.MjData(mj_model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance, camera.azimuth, camera.elevation = distance, 135.0, -30.0
    images = []
    try:
        for i in range(len(frames["qpos"])):
            data.qpos[:] = frames["qpos"][i]
            if mj_model.nmocap:
                data.mocap_pos[:] = frames["mocap_pos"][i]
                data.mocap_quat[:] = frames["mocap_quat"][i]
            mujoco.mj_forward(mj_model, data)
            camera.lookat[:] = lookat if lookat is not None else frames["mocap_pos"][i][0] + np.array([0, 0, 0.03])
            renderer.update_scene(data, camera)
            if "target" in frames:
                _marker(renderer.scene, frames["target"][i], (0.1, 0.8, 0.2, 0.8), 0.003)
            if "estimate" in frames:
                _marker(renderer.scene, frames["estimate"][i], (0.2, 0.4, 1.0, 0.8), 0.003)
            image = renderer.render().copy()
            if "success" in frames:
                image[: max(4, height // 60)] = (40, 200, 60) if frames["success"][i] > 0 else (90, 90, 90)
            images.append(image)
    finally:
        renderer.close()
    return np.stack(images)


def write_video(path: str | pathlib.Path, images: np.ndarray, fps: float) -> pathlib.Path:
    """An .mp4 (H.264 through imageio-ffmpeg's bundled ffmpeg) or a .gif; written beside, then renamed."""
    import imageio.v2 as imageio

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    with warnings.catch_warnings():
        # imageio-ffmpeg starts ffmpeg with fork+exec; jax warns about any fork, but exec follows at once.
        warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
        if path.suffix.lower() == ".gif":
            imageio.mimwrite(tmp, list(images), duration=1000.0 / fps, loop=0)
        else:
            imageio.mimwrite(tmp, list(images), fps=fps, codec="libx264", quality=7, macro_block_size=8)
    tmp.replace(path)
    return path
