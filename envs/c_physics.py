"""MuJoCo's C engine as an opt-in physics backend under the compiled loop (CPU).

`CPhysics(mj_model).step(data)` is a drop-in for `mjx.step(mjx_model, data)` for the fields an
insertion env reads after a step: `time`, `qpos`, `qvel` and `qfrc_constraint`. Every other field of
the returned mjx.Data is the input's, unchanged (not recomputed). One `jax.pure_callback` with
`vmap_method="broadcast_all"` hands the whole batch (every env of every vmapped seed) to
`mujoco.rollout`, which steps it on all cores in C; MJX on CPU is ~15x slower than that.

`CPhysics.control_period` is what an insertion env steps with: a control period's physics steps, each under
the part's impedance law (`impedance_wrench`, the env's own law in numpy), in one host call. A callback
costs about as much as stepping 256 envs once, so one per period instead of one per physics step runs the
training loop 1.8x as fast (docs/performance.md §3.4).

qfrc_constraint is not in rollout's outputs, so the C model carries one contact sensor on the part
(reduce="netforce"): the part's net contact force F and torque T about the force-weighted point P.
For a model whose only constraints on the part are contacts (every insertion task) this is exactly
qfrc_constraint's content: [-F, R^T(-(T + (P - x) x F))] (free joint: world-frame force, body-frame
torque about the body origin x); checked against MjData.qfrc_constraint to 1e-13 relative.

The batch crosses to the host in float32 (MJX's dtype) and is stepped in float64.

Engines are shared by content (`shared`): every env of one process whose C model and variants are
alike steps the same CPhysics, so a program compiled for one of them is correct for all
(rlfd.compile_cache.compile_reusing reuses it; its host callback calls that engine).

Domain randomisation: given `variants` (MjModels of the same sizes, envs/randomise.py), `step(data,
variant)` steps each env with the MjModel its int index names; the set is fixed at construction, so C
physics randomises over those K models (an insertion env's MJX path swaps in the same K models' fields).
"""

from __future__ import annotations

import hashlib
import os
import threading

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout

S = mujoco.mjtState
# What rollout takes as per-step "control": every input of a step that is not state.
CONTROL_SPEC = (
    S.mjSTATE_CTRL | S.mjSTATE_QFRC_APPLIED | S.mjSTATE_XFRC_APPLIED | S.mjSTATE_MOCAP_POS | S.mjSTATE_MOCAP_QUAT
)
CONTACT_DATA = ("found", "force", "torque", "pos", "normal", "tangent")  # the sensor's fields, in this order


def with_part_contact_sensor(xml_path: str, part_body: str) -> mujoco.MjModel:
    """The model of `xml_path` plus one netforce contact sensor on `part_body` (sensors do not change
    the dynamics)."""
    spec = mujoco.MjSpec.from_file(str(xml_path))
    bits = sum(1 << int(getattr(mujoco.mjtConDataField, f"mjCONDATA_{f.upper()}")) for f in CONTACT_DATA)
    spec.add_sensor(
        type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=mujoco.mjtObj.mjOBJ_BODY, objname=part_body, intprm=[bits, 3, 1]
    )  # intprm: data fields, reduce=netforce, one slot
    return spec.compile()


class CPhysics:
    """Batched `mj_step` of a single-free-body scene through `mujoco.rollout` on `nthread` threads.

    Args:
        c_model: the model (from with_part_contact_sensor).
        nthread: rollout's threads (default: every core).
        variants: optional models of `c_model`'s sizes that `step(data, variant)` picks from per env.
    """

    def __init__(
        self, c_model: mujoco.MjModel, nthread: int | None = None, variants: list[mujoco.MjModel] | None = None
    ):
        m = self.model = c_model
        if m.nq != 7 or m.nv != 6 or m.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError("CPhysics steps one free body (nq 7, nv 6)")
        if mujoco.mj_stateSize(m, S.mjSTATE_FULLPHYSICS) != 1 + m.nq + m.nv:
            raise ValueError("CPhysics carries time, qpos, qvel only: the model has act, history or plugin state")
        if not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_WARMSTART:
            raise ValueError("CPhysics needs warmstart disabled: rollout returns no qacc_warmstart")
        if m.nsensordata != 16 or m.sensor_type[0] != mujoco.mjtSensor.mjSENS_CONTACT:
            raise ValueError("CPhysics needs the model of with_part_contact_sensor")
        self.variants = None
        if variants:
            size = lambda v: (v.nq, v.nv, v.ngeom, v.npair, v.nbody, v.nsensordata)  # noqa: E731
            if any(size(v) != size(m) for v in variants):
                raise ValueError("CPhysics variants must have the sizes of c_model")
            self.variants = np.empty(len(variants), dtype=object)  # gathered by index per step
            self.variants[:] = variants
        self.nthread = nthread or os.cpu_count() or 1
        self.key = content_key(m, variants, self.nthread)
        self._rollout = rollout.Rollout(nthread=self.nthread)
        self._datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        self._lock = threading.Lock()  # one rollout at a time on the shared thread pool and MjData
        self._buffer_cache: dict[int, dict] = {}

    def close(self) -> None:
        self._rollout.close()

    # ------------------------------------------------------------ host side
    def _load(self, n: int, time, qpos, qvel, controls) -> dict:
        """The buffers of batch size n with the batch's state (time, qpos, qvel) and its step inputs
        (`controls`, CONTROL_SPEC's arrays in its order) written in."""
        m = self.model
        b = self._buffers(n)
        state0, control = b["state0"], b["control"][:, 0]
        state0[:, 0] = time.reshape(n)
        state0[:, 1 : 1 + m.nq] = qpos.reshape(n, m.nq)
        state0[:, 1 + m.nq :] = qvel.reshape(n, m.nv)
        column = 0
        for a in controls:
            width = a.size // n if n else 0
            control[:, column : column + width] = a.reshape(n, width)
            column += width
        return b

    def _step_buffers(self, models: list, b: dict, n: int) -> None:
        """One mj_step of each of the n envs from b["state0"] under b["control"], into b["state"] and
        b["sensor"] (the caller holds the lock). One rollout task per thread: rollout's default (n / (10
        nthread) envs a task) queues ten times as many, whose dispatch costs more than a step of each; at 256
        in-contact peg envs on 2 cores a call took 1.9 ms by default, 0.9 ms with one task per thread."""
        self._rollout.rollout(
            models,
            self._datas,
            b["state0"],
            b["control"],
            control_spec=int(CONTROL_SPEC),
            nstep=1,
            state=b["state"],
            sensordata=b["sensor"],
            skip_checks=True,
            chunk_size=max(1, -(-n // self.nthread)),
        )

    def _buffers(self, n: int) -> dict:
        """Per batch size: rollout's inputs and outputs, allocated once (rollout then skips its checks)."""
        if n not in self._buffer_cache:
            m = self.model
            nstate, ncontrol = 1 + m.nq + m.nv, mujoco.mj_stateSize(m, int(CONTROL_SPEC))
            self._buffer_cache[n] = {
                "models": [m] * n,
                "state0": np.zeros((n, nstate)),
                "control": np.zeros((n, 1, ncontrol)),
                "state": np.zeros((n, 1, nstate)),
                "sensor": np.zeros((n, 1, m.nsensordata)),
            }
        return self._buffer_cache[n]

    def step_batch(self, time, qpos, qvel, ctrl, qfrc_applied, xfrc_applied, mocap_pos, mocap_quat, variant=None):
        """One mj_step of each env in the batch (leading dims anything), each with model `variants[variant]`
        where `variant` (int, the batch's leading dims) is given; numpy in, numpy out."""
        m = self.model
        lead = qpos.shape[:-1]
        n = int(np.prod(lead, dtype=np.int64))
        b = self._load(n, time, qpos, qvel, (ctrl, qfrc_applied, xfrc_applied, mocap_pos, mocap_quat))
        state0 = b["state0"]
        models = b["models"] if variant is None else self.variants[variant.reshape(n)].tolist()
        with self._lock:
            self._step_buffers(models, b, n)
        state = b["state"][:, 0]
        qfrc = constraint_force_from_sensor(b["sensor"][:, 0], state0[:, 1:4], state0[:, 4:8])
        as_out = lambda a: a.astype(np.float32).reshape(lead + a.shape[1:])  # noqa: E731
        return as_out(state[:, 0]), as_out(state[:, 1 : 1 + m.nq]), as_out(state[:, 1 + m.nq :]), as_out(qfrc)

    def control_period_batch(
        self,
        time,
        qpos,
        qvel,
        ctrl,
        qfrc_applied,
        xfrc_applied,
        mocap_pos,
        mocap_quat,
        target,
        gains,
        substeps,
        variant=None,
    ):
        """`substeps` mj_steps of each env under the part's impedance law (`impedance_wrench`, recomputed
        before every step from the state it acts on, as the JAX control loop does), in one host call: the
        state stays in float64 on the host between the steps. numpy in, numpy out.

        Args:
          target: [..., 7] the target pose (position, quaternion wxyz) of each env.
          gains: [..., 4] each env's IMPEDANCE_GAINS.
          substeps: int [...] (every entry the same): the steps of the period.

        Returns:
          time, qpos, qvel after the period; the constraint force on the part's free joint before each step's
          end ([..., substeps, 6], as qfrc_constraint) and the wrench commanded for each step ([..., substeps, 6]).
        """
        m = self.model
        lead = qpos.shape[:-1]
        n = int(np.prod(lead, dtype=np.int64))
        n_sub = int(np.asarray(substeps).reshape(-1)[0]) if n else 0
        b = self._load(n, time, qpos, qvel, (ctrl, qfrc_applied, xfrc_applied, mocap_pos, mocap_quat))
        state0, control = b["state0"], b["control"][:, 0]
        wrench = m.nu + m.nv + 6 * int(m.jnt_bodyid[0])  # the part's xfrc_applied columns
        target, gains = np.asarray(target, np.float64).reshape(n, 7), np.asarray(gains, np.float64).reshape(n, 4)
        models = b["models"] if variant is None else self.variants[variant.reshape(n)].tolist()
        command, sensor, pose = np.zeros((n, n_sub, 6)), np.zeros((n, n_sub, m.nsensordata)), np.zeros((n, n_sub, 7))
        with self._lock:
            for k in range(n_sub):
                pos, quat = state0[:, 1:4], state0[:, 4:8]
                command[:, k] = impedance_wrench(pos, quat, target[:, :3], target[:, 3:], gains)
                control[:, wrench : wrench + 6] = command[:, k]
                self._step_buffers(models, b, n)
                sensor[:, k], pose[:, k] = b["sensor"][:, 0], state0[:, 1:8]
                state0[:] = b["state"][:, 0]
        # The steps' constraint forces in one batch (numpy's per-call cost dominates at these sizes).
        sensor, pose = sensor.reshape(n * n_sub, -1), pose.reshape(n * n_sub, 7)
        qfrc = constraint_force_from_sensor(sensor, pose[:, :3], pose[:, 3:]).reshape(n, n_sub, 6)
        as_out = lambda a: a.astype(np.float32).reshape(lead + a.shape[1:])  # noqa: E731
        return (
            as_out(state0[:, 0]),
            as_out(state0[:, 1 : 1 + m.nq]),
            as_out(state0[:, 1 + m.nq :]),
            as_out(qfrc),
            as_out(command),
        )

    # ------------------------------------------------------------ traced side
    def control_period(self, data, target, gains, substeps: int, variant=None):
        """`substeps` physics steps of the impedance-controlled part in one host callback (where a scan of
        `step` under the same law makes one per step); works under jit and any number of vmaps.

        Args:
          data: the mjx.Data at the period's start.
          target: [7] the target pose of the part's frame (position, quaternion wxyz, unit).
          gains: [4] IMPEDANCE_GAINS.
          substeps: the physics steps of the period.
          variant: as in `step`.

        Returns:
          (data after the period, with time, qpos, qvel, qfrc_constraint and the part's xfrc_applied of its
          last step; qfrc_constraint before each step's end [substeps, nv]; the commanded wrenches [substeps, 6]).
        """
        f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)  # noqa: E731
        nq, nv = self.model.nq, self.model.nv
        out_shapes = (f32(), f32(nq), f32(nv), f32(substeps, nv), f32(substeps, 6))
        args = (data.time, data.qpos, data.qvel, data.ctrl, data.qfrc_applied, data.xfrc_applied)
        args += (data.mocap_pos, data.mocap_quat, target, gains, jnp.full((), substeps, jnp.int32))
        if variant is not None:
            if self.variants is None:
                raise ValueError("CPhysics.control_period: a variant index needs the variants given at construction")
            args += (jnp.asarray(variant, jnp.int32),)
        time, qpos, qvel, qfrc, command = jax.pure_callback(
            self.control_period_batch, out_shapes, *args, vmap_method="broadcast_all"
        )
        part = int(self.model.jnt_bodyid[0])
        data = data.replace(
            time=time,
            qpos=qpos,
            qvel=qvel,
            qfrc_constraint=qfrc[-1],
            xfrc_applied=data.xfrc_applied.at[part].set(command[-1]),
        )
        return data, qfrc, command

    def step(self, data, variant=None):
        """`mjx.step` for time, qpos, qvel, qfrc_constraint; works under jit and any number of vmaps.
        `variant`: the index (int32, per env) of the variant model to step with (needs `variants`)."""
        f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)  # noqa: E731
        out_shapes = (f32(), f32(self.model.nq), f32(self.model.nv), f32(self.model.nv))
        args = (data.time, data.qpos, data.qvel, data.ctrl, data.qfrc_applied, data.xfrc_applied)
        args += (data.mocap_pos, data.mocap_quat)
        if variant is not None:
            if self.variants is None:
                raise ValueError("CPhysics.step: a variant index needs the variants given at construction")
            args += (jnp.asarray(variant, jnp.int32),)
        time, qpos, qvel, qfrc = jax.pure_callback(self.step_batch, out_shapes, *args, vmap_method="broadcast_all")
        return data.replace(time=time, qpos=qpos, qvel=qvel, qfrc_constraint=qfrc)


def content_key(c_model: mujoco.MjModel, variants=None, nthread: int | None = None) -> str:
    """A digest of everything a step depends on: the model's and each variant's MJB bytes, and the thread
    count (rollout's results do not depend on it; its thread pool does)."""
    h = hashlib.sha256(str(nthread).encode())
    for m in [c_model, *(variants or [])]:
        buffer = np.empty(mujoco.mj_sizeModel(m), np.uint8)
        mujoco.mj_saveModel(m, None, buffer)
        h.update(buffer)
    return h.hexdigest()


_shared: dict[str, CPhysics] = {}
_shared_lock = threading.Lock()


def shared(c_model: mujoco.MjModel, variants: list[mujoco.MjModel] | None = None) -> CPhysics:
    """This process's one CPhysics for `c_model` and `variants` (by content, CPhysics.key), made on first
    use and kept open for the process's life: envs built alike share its thread pool, and the programs
    compiled for them can be reused (rlfd.compile_cache.compile_reusing)."""
    key = content_key(c_model, variants, os.cpu_count() or 1)
    with _shared_lock:
        if key not in _shared:
            _shared[key] = CPhysics(c_model, variants=variants)
        return _shared[key]


def constraint_force_from_sensor(sensor: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """qfrc_constraint (n, 6) of the free body from its netforce contact sensor rows (n, 16) and its
    pre-step pose: the sensor gives the force the part exerts (contact frame), hence the minus."""
    found, normal, tangent = sensor[:, :1], sensor[:, 10:13], sensor[:, 13:16]
    binormal = _cross(normal, tangent)

    def to_world(v):  # contact-frame vector -> world
        return v[:, :1] * normal + v[:, 1:2] * tangent + v[:, 2:3] * binormal

    force_w = -to_world(sensor[:, 1:4])
    torque_w = -to_world(sensor[:, 4:7]) + _cross(sensor[:, 7:10] - pos, force_w)
    out = np.concatenate([force_w, rotate_inverse(quat, torque_w)], axis=1)
    return np.where(found > 0, out, 0.0)


# The impedance law's per-env numbers, in this order (envs/insertion.py builds them from its config).
IMPEDANCE_GAINS = ("stiffness_pos", "stiffness_rot", "max_force", "gravity_compensation")


def impedance_wrench(pos, quat, target_pos, target_quat, gains) -> np.ndarray:
    """The part's commanded wrench [n, 6] (world force, world torque), batched in numpy: envs/insertion.py's
    `InsertionEnv._impedance_wrench`, a Cartesian spring toward the target plus gravity compensation, the
    force's norm clipped at max_force, the torque the rotation vector of target * quat^-1 (jaxlie's log:
    the shorter way round)."""
    kp, kr, max_force, weight = (gains[:, i : i + 1] for i in range(4))
    force = kp * (target_pos - pos)
    force[:, 2:3] += weight
    norm = np.sqrt(np.sum(force * force, axis=1, keepdims=True))
    force *= np.minimum(1.0, max_force / np.maximum(norm, 1e-9))
    w0, v0 = target_quat[:, :1], target_quat[:, 1:]
    w1, v1 = quat[:, :1], -quat[:, 1:]  # the inverse (conjugate) of the part's quaternion
    w = w0 * w1 - np.sum(v0 * v1, axis=1, keepdims=True)
    v = w0 * v1 + w1 * v0 + _cross(v0, v1)
    v = np.where(w < 0, -v, v)  # q and -q are one rotation: take the angle below pi
    norm_v = np.sqrt(np.sum(v * v, axis=1, keepdims=True))
    small = norm_v <= 1e-12  # the first-order term, as jaxlie's Taylor branch
    angle_over_norm = np.where(
        small, 2.0 / np.maximum(np.abs(w), 1e-300), 2.0 * np.arctan2(norm_v, np.abs(w)) / np.maximum(norm_v, 1e-300)
    )
    return np.concatenate([force, kr * angle_over_norm * v], axis=1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b for (n, 3) arrays (np.cross is several times slower at these sizes)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def rotate_inverse(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(quat)^T v, batched; quat wxyz, normalised first as MuJoCo's kinematics does."""
    quat = quat / np.sqrt(np.sum(quat * quat, axis=1, keepdims=True))
    w, u = quat[:, :1], -quat[:, 1:]  # the conjugate's vector part
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)
