"""The native physics backend: MuJoCo's own C engine, called from inside the compiled program.

``envs.make(name, backend="native")`` (the default on CPU through ``backend="auto"``) runs the
same :class:`envs.base.Task` as the MJX backend: same MJCF, observation, reward and
termination. Only the physics differs: each env step of the whole env batch is one
``jax.pure_callback`` into ``mujoco.rollout``, which steps every env ``frame_skip`` times with
the control held, on a persistent pool of ``num_threads`` threads (default: the cores this
process may use), each thread reusing its own ``MjData``. The callback is declared with
``vmap_method="broadcast_all"``, so ``jax.vmap`` over envs (and over seeds on top) becomes one
batched call, not a loop; the training loop stays one compiled program, and on CPU it is many
times faster than MJX (see ``benchmarks/native_ceiling.py``).

The physics state stays a JAX pytree, :class:`NativePhysics`: the fields a task may read
(``qpos``, ``qvel``, ``act``, ``time``, ``ctrl``, ``sensordata``) as float32, plus
``full_state``, MuJoCo's float64 ``mjSTATE_FULLPHYSICS`` vector kept bit for bit as pairs of
uint32 (JAX without x64 has no float64). The physics therefore runs in float64 from step to
step exactly as MuJoCo itself would, never rounded through float32, and a trajectory is the
one ``mujoco.mj_step`` gives from the same state and controls. A float32 field changed in JAX
(``physics.replace(qpos=...)``, as a test or a curriculum might do) wins over ``full_state``:
wherever ``qpos``, ``qvel`` or ``act`` differ from the rounding of the exact state, the float32
value is used.

Properties that differ from MJX and from a hand-written ``mj_step`` loop:

* the constraint solver starts cold (``qacc_warmstart`` = 0) at every env step and warm within
  its ``frame_skip`` substeps, because ``mujoco.rollout`` takes a warm start in but gives none
  back. With converging solvers this changes a trajectory by about 1e-12 per step (measured on
  Gymnasium's models, which then diverge only as fast as the dynamics are chaotic);
* a reset evaluates the sensors at the new state (``mj_forward``'s sensordata) by one
  zero-length step of a copy of the model (``timestep`` 0, Euler), so resets are threaded too;
  qpos and qvel are taken as given (not normalised);
* if MuJoCo raises a warning during an env's step (a diverging simulation, a full contact
  buffer), its remaining substeps are skipped, as ``mujoco.rollout`` does;
* results are identical for any thread count: each env is stepped independently from its own
  full state, and every input the rollout does not set is cleared for each env.

The backend runs where the callback runs, on the host CPU; under ``backend="auto"`` an
accelerator gets MJX instead.
"""

from __future__ import annotations

import copy
import os
import threading
from typing import Dict, List, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import rollout as mj_rollout

from envs.base import Task, TaskEnv

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS
_CTRL = mujoco.mjtState.mjSTATE_CTRL


def available_cores() -> int:
    """Cores this process may run on (the default thread count of the native backend)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


@struct.dataclass
class NativePhysics:
    """Physics state of one env on the native backend (leaves gain leading batch axes under vmap).

    Attributes:
      qpos, qvel, act, time, ctrl, sensordata: float32 copies of MuJoCo's fields of the same
        name, what tasks read. ``ctrl`` is the control applied in the step that led here.
      full_state: uint32 ``[2 * nstate]``, the float64 ``mjSTATE_FULLPHYSICS`` vector (time,
        qpos, qvel, act and any history/plugin state) bit for bit; the physics continues from it.
    """

    qpos: jax.Array
    qvel: jax.Array
    act: jax.Array
    time: jax.Array
    ctrl: jax.Array
    sensordata: jax.Array
    full_state: jax.Array


def _state_layout(model: mujoco.MjModel) -> Dict[str, Tuple[int, int]]:
    """(offset, size) of time, qpos, qvel and act in the mjSTATE_FULLPHYSICS vector.

    MuJoCo lays the components out in the order of their mjtState bits.
    """
    parts = [("time", mujoco.mjtState.mjSTATE_TIME), ("qpos", mujoco.mjtState.mjSTATE_QPOS),
             ("qvel", mujoco.mjtState.mjSTATE_QVEL), ("act", mujoco.mjtState.mjSTATE_ACT)]
    layout, offset = {}, 0
    for name, bit in parts:
        size = mujoco.mj_stateSize(model, bit)
        layout[name] = (offset, size)
        offset += size
    return layout


class _Engine:
    """Host side of the backend: the thread pool, one MjData per thread, and the two callbacks.

    Not a pytree and never traced; the callbacks receive and return numpy arrays whose leading
    axes are any batch shape (flattened to one env axis here).
    """

    def __init__(self, model: mujoco.MjModel, frame_skip: int, num_threads: int):
        self.model = model
        self.frame_skip = frame_skip
        self.num_threads = num_threads
        self.nstate = mujoco.mj_stateSize(model, _FULL)
        self.layout = _state_layout(model)
        self.nsensordata = int(model.nsensordata)
        self.packed_size = model.nq + model.nv + model.na + 1 + self.nsensordata
        # A copy that evaluates the sensors of a state without moving it (reset).
        self.probe_model = copy.deepcopy(model)
        self.probe_model.opt.timestep = 0.0
        self.probe_model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        # nthread 0: the calling thread does the work (no hand-off when one thread is asked for)
        pool_threads = num_threads if num_threads > 1 else 0
        self.pool = mj_rollout.Rollout(nthread=pool_threads)
        self.datas = [mujoco.MjData(model) for _ in range(max(1, pool_threads))]
        self.probe_datas = [mujoco.MjData(self.probe_model) for _ in range(max(1, pool_threads))]
        fresh = mujoco.MjData(model)
        self.template = np.empty(self.nstate)  # default history/plugin state of a fresh MjData
        mujoco.mj_getState(model, fresh, self.template, _FULL)
        self._models: Dict[Tuple[int, int], List[mujoco.MjModel]] = {}
        self._lock = threading.Lock()  # one rollout at a time per pool

    def _model_list(self, which: int, n: int) -> List[mujoco.MjModel]:
        key = (which, n)
        if key not in self._models:
            self._models[key] = [self.probe_model if which else self.model] * n
        return self._models[key]

    def _run(self, which, state0, nstep, control_spec, control):
        n = state0.shape[0]
        state = np.empty((n, nstep, self.nstate))
        sensordata = np.empty((n, nstep, self.nsensordata)) if self.nsensordata else None
        with self._lock:
            self.pool.rollout(
                self._model_list(which, n), self.probe_datas if which else self.datas, state0, control,
                control_spec=control_spec, skip_checks=True, nstep=nstep, state=state, sensordata=sensordata,
            )
        return state, sensordata

    def _put(self, state, name, values):
        off, size = self.layout[name]
        if size:
            state[:, off : off + size] = values
        return state

    def _merge_edits(self, state, packed):
        """``state`` with the float32 qpos/qvel/act of ``packed`` wherever they are not the
        rounding of ``state`` (a field changed in JAX); a copy if anything changed, never the
        callback's input buffer itself."""
        m = self.model
        start, copied = 0, False
        for name, size in (("qpos", m.nq), ("qvel", m.nv), ("act", m.na)):
            off = self.layout[name][0]
            values = packed[:, start : start + size]
            start += size
            with np.errstate(over="ignore", invalid="ignore"):
                edited = state[:, off : off + size].astype(np.float32) != values
            if edited.any():
                if not copied:
                    state, copied = state.copy(), True
                block = state[:, off : off + size]
                block[edited] = values[edited]
        return state

    def reset(self, qpos, qvel):
        """qpos [..., nq], qvel [..., nv] float32 -> (full_state bits, sensordata float32)."""
        batch = qpos.shape[:-1]
        qpos = np.asarray(qpos, np.float32).reshape(-1, self.model.nq)
        qvel = np.asarray(qvel, np.float32).reshape(-1, self.model.nv)
        n = qpos.shape[0]
        state = np.tile(self.template, (n, 1))
        state[:, 0] = 0.0  # time
        state = self._put(state, "qpos", qpos)
        state = self._put(state, "qvel", qvel)
        state = self._put(state, "act", 0.0)
        if self.nsensordata:
            # control_spec 0: the rollout clears ctrl (and every other input) itself
            _, sensordata = self._run(1, state, 1, 0, None)
            sensordata = sensordata[:, 0].astype(np.float32)
        else:
            sensordata = np.zeros((n, 0), np.float32)
        bits = state.view(np.uint32)
        return bits.reshape(batch + bits.shape[1:]), sensordata.reshape(batch + sensordata.shape[1:])

    def step(self, bits, packed):
        """One env step of every env in the batch; see :meth:`NativeEnv._physics_step`.

        ``bits`` [..., 2 nstate] uint32; ``packed`` [..., nq + nv + na + nu] float32, the task's
        view of qpos, qvel, act and the new ctrl (one argument each way: every argument of a
        callback costs about 15 µs). Returns bits and [..., nq + nv + na + 1 + nsensordata]
        float32: qpos, qvel, act, time, sensordata after the step.
        """
        batch = bits.shape[:-1]
        m = self.model
        state = np.ascontiguousarray(bits).reshape(-1, 2 * self.nstate).view(np.float64)
        n = state.shape[0]
        packed = np.asarray(packed).reshape(n, -1)
        state = self._merge_edits(state, packed)
        ctrl = packed[:, m.nq + m.nv + m.na :].astype(np.float64)
        control = np.repeat(ctrl.reshape(n, 1, m.nu), self.frame_skip, axis=1)
        states, sensordata = self._run(0, state, self.frame_skip, _CTRL, control)
        last = np.ascontiguousarray(states[:, -1])
        out = np.empty((n, self.packed_size), np.float32)
        start = 0
        for name in ("qpos", "qvel", "act", "time"):
            off, size = self.layout[name]
            out[:, start : start + size] = last[:, off : off + size]
            start += size
        if self.nsensordata:
            out[:, start:] = sensordata[:, -1]
        bits = last.view(np.uint32)
        return bits.reshape(batch + bits.shape[1:]), out.reshape(batch + out.shape[1:])


class NativeEnv(TaskEnv):
    """Runs a :class:`Task` on MuJoCo's C engine through ``mujoco.rollout`` (see the module docstring).

    Args:
      task: the task definition.
      num_threads: threads of the rollout pool (default: :func:`available_cores`). Results do
        not depend on it.
    """

    backend = "native"

    def __init__(self, task: Task, num_threads: int | None = None):
        if num_threads is None:
            num_threads = available_cores()
        if isinstance(num_threads, bool) or not isinstance(num_threads, int) or num_threads <= 0:
            raise ValueError(f"num_threads must be a positive integer, got {num_threads!r}")
        self.num_threads = num_threads
        super().__init__(task)

    def _setup(self):
        m = self.mj_model
        self._engine = None
        self._sizes = (m.nq, m.nv, m.na, m.nu, m.nsensordata, mujoco.mj_stateSize(m, _FULL))

    @property
    def engine(self) -> _Engine:
        """The host-side engine, built on first use (and again after unpickling)."""
        if self._engine is None:
            self._engine = _Engine(self.mj_model, self.frame_skip, self.num_threads)
        return self._engine

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_engine"] = None  # a thread pool does not pickle
        return state

    def describe(self) -> str:
        return f"native (MuJoCo {mujoco.__version__} C engine, {self.num_threads} threads)"

    def _physics_reset(self, qpos, qvel):
        nq, nv, na, nu, nsens, nstate = self._sizes
        shapes = (jax.ShapeDtypeStruct((2 * nstate,), jnp.uint32), jax.ShapeDtypeStruct((nsens,), jnp.float32))
        bits, sensordata = jax.pure_callback(
            lambda q, v: self.engine.reset(q, v), shapes, qpos, qvel, vmap_method="broadcast_all"
        )
        return NativePhysics(
            qpos=qpos, qvel=qvel, act=jnp.zeros((na,), jnp.float32), time=jnp.zeros((), jnp.float32),
            ctrl=jnp.zeros((nu,), jnp.float32), sensordata=sensordata, full_state=bits,
        )

    def _physics_step(self, prev: NativePhysics, ctrl):
        """``frame_skip`` MuJoCo steps with ``ctrl`` held, for the whole batch in one callback."""
        nq, nv, na, nu, nsens, nstate = self._sizes
        ctrl = jnp.asarray(ctrl, jnp.float32)
        packed = jnp.concatenate([prev.qpos, prev.qvel, prev.act, ctrl])
        shapes = (jax.ShapeDtypeStruct((2 * nstate,), jnp.uint32),
                  jax.ShapeDtypeStruct((nq + nv + na + 1 + nsens,), jnp.float32))
        bits, out = jax.pure_callback(
            lambda b, p: self.engine.step(b, p), shapes, prev.full_state, packed, vmap_method="broadcast_all"
        )
        qpos, qvel, act = out[:nq], out[nq : nq + nv], out[nq + nv : nq + nv + na]
        time, sensordata = out[nq + nv + na], out[nq + nv + na + 1 :]
        return NativePhysics(qpos=qpos, qvel=qvel, act=act, time=time, ctrl=ctrl,
                             sensordata=sensordata, full_state=bits)
