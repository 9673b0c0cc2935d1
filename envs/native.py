"""The native physics backend: MuJoCo's own C engine, called from inside the compiled program.

``envs.make(name, backend="native")`` (the default on CPU through ``backend="auto"``) runs the
same :class:`envs.base.Task` as the MJX backend: same MJCF, observation, reward and
termination. Only the physics differs: each env step of the whole env batch is one host
callback into ``mujoco.rollout``, which steps every env ``frame_skip`` times with the control
held, on a persistent pool of ``num_threads`` threads (default: the cores this process may
use), each thread reusing its own ``MjData``. On CPU the callback is a
``jax.experimental.buffer_callback``: the engine reads XLA's input buffers and writes its output
buffers in place, about 5 µs per call, where ``jax.pure_callback`` (used in a program lowered
for an accelerator) costs about 100 µs, enough to make batches of tens of small envs
callback-bound. The callback is declared with ``vmap_method="broadcast_all"``, so ``jax.vmap``
over envs (and over seeds on top) becomes one batched call, not a loop; the training loop stays
one compiled program, and on CPU it is many times faster than MJX (see
``benchmarks/native_ceiling.py``). Under a program sharded over several devices,
:class:`rl_jax.wrappers.BatchedEnv` wraps the call in ``shard_map`` so that each device steps its
own envs.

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

try:  # jax >= 0.7
    from jax.experimental.buffer_callback import buffer_callback
except ImportError:  # pragma: no cover
    buffer_callback = None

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
        self.nfields = model.nq + model.nv + model.na
        self.packed_size = 1 + self.nfields + self.nsensordata
        # time, qpos, qvel and act lead the state vector, in that order: one slice copies them
        assert [self.layout[k][0] for k in ("time", "qpos", "qvel", "act")] == [
            0, 1, 1 + model.nq, 1 + model.nq + model.nv], self.layout
        self._buffers: Dict[int, tuple] = {}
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

    def _merge_edits(self, state, packed):
        """``state`` with the float32 qpos/qvel/act of ``packed`` wherever they are not the
        rounding of ``state`` (a field changed in JAX); a copy if anything changed, never the
        callback's input buffer itself."""
        k = self.nfields
        values = packed[:, :k]
        with np.errstate(over="ignore", invalid="ignore"):
            edited = state[:, 1 : 1 + k].astype(np.float32) != values
        if edited.any():
            state = state.copy()
            block = state[:, 1 : 1 + k]
            block[edited] = values[edited]
        return state

    def reset_into(self, out_bits, out_sensordata, qpos, qvel) -> None:
        """qpos [..., nq], qvel [..., nv] float32 -> writes the full-state bits [..., 2 nstate]
        and the sensordata at that state [..., nsensordata] into the output buffers."""
        m = self.model
        qpos = np.asarray(qpos).reshape(-1, m.nq)
        n = qpos.shape[0]
        state = np.asarray(out_bits).reshape(n, 2 * self.nstate).view(np.float64)
        state[...] = self.template
        state[:, 0] = 0.0  # time
        state[:, 1 : 1 + m.nq] = qpos
        state[:, 1 + m.nq : 1 + m.nq + m.nv] = np.asarray(qvel).reshape(n, m.nv)
        state[:, 1 + m.nq + m.nv : 1 + self.nfields] = 0.0  # act
        if self.nsensordata:
            # control_spec 0: the rollout clears ctrl (and every other input) itself
            _, sensordata = self._run(1, state, 1, 0, None)
            np.asarray(out_sensordata).reshape(n, -1)[...] = sensordata[:, 0]

    def reset(self, qpos, qvel):
        """:meth:`reset_into` returning new arrays (for ``jax.pure_callback`` off the CPU)."""
        batch = qpos.shape[:-1]
        out_bits = np.empty(batch + (2 * self.nstate,), np.uint32)
        out_sensordata = np.zeros(batch + (self.nsensordata,), np.float32)
        self.reset_into(out_bits, out_sensordata, qpos, qvel)
        return out_bits, out_sensordata

    def _scratch(self, n: int):
        """Per-batch-size buffers the rollout writes into (reused: no allocation per step)."""
        bufs = self._buffers.get(n)
        if bufs is None:
            m = self.model
            bufs = (np.empty((n, self.frame_skip, m.nu)), np.empty((n, self.frame_skip, self.nstate)),
                    np.empty((n, self.frame_skip, self.nsensordata)) if self.nsensordata else None)
            self._buffers[n] = bufs
        return bufs

    def step_into(self, out_bits, out_values, bits, packed) -> None:
        """One env step of every env in the batch, written into the output buffers in place.

        ``bits`` [..., 2 nstate] uint32, the exact float64 state; ``packed`` [..., nq + nv + na
        + nu] float32, the task's view of qpos, qvel and act and the new ctrl. Writes
        ``out_bits`` (the state after the step) and ``out_values`` [..., 1 + nq + nv + na +
        nsensordata] float32: time, qpos, qvel, act and sensordata after the step. One argument
        per direction and no copies XLA must make: the per-step cost is the physics itself.
        """
        bits = np.asarray(bits)
        n = bits.size // (2 * self.nstate)
        state = np.ascontiguousarray(bits).reshape(n, 2 * self.nstate).view(np.float64)
        packed = np.asarray(packed).reshape(n, -1)
        state = self._merge_edits(state, packed)
        # The whole step holds the lock: the scratch buffers are shared by every call with this
        # batch size, and under several devices each device calls from its own thread.
        with self._lock:
            control, states, sensordata = self._scratch(n)
            control[...] = packed[:, None, self.nfields :]
            self.pool.rollout(self._model_list(0, n), self.datas, state, control, control_spec=_CTRL,
                              skip_checks=True, nstep=self.frame_skip, state=states, sensordata=sensordata)
            last = states[:, -1]
            np.asarray(out_bits).reshape(n, 2 * self.nstate).view(np.float64)[...] = last
            values = np.asarray(out_values).reshape(n, -1)
            values[:, : 1 + self.nfields] = last[:, : 1 + self.nfields]  # time, qpos, qvel, act
            if self.nsensordata:
                values[:, 1 + self.nfields :] = sensordata[:, -1]

    def step(self, bits, packed):
        """:meth:`step_into` returning new arrays (for ``jax.pure_callback`` off the CPU)."""
        batch = bits.shape[:-1]
        out_bits = np.empty(bits.shape, np.uint32)
        out_values = np.empty(batch + (self.packed_size,), np.float32)
        self.step_into(out_bits, out_values, bits, packed)
        return out_bits, out_values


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
        bits, sensordata = _host_call(lambda: self.engine.reset_into, lambda: self.engine.reset, shapes,
                                      jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32))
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
                  jax.ShapeDtypeStruct((1 + nq + nv + na + nsens,), jnp.float32))
        bits, out = _host_call(lambda: self.engine.step_into, lambda: self.engine.step, shapes,
                               prev.full_state, packed)
        time, qpos, qvel, act = out[0], out[1 : 1 + nq], out[1 + nq : 1 + nq + nv], out[1 + nq + nv : 1 + nq + nv + na]
        sensordata = out[1 + nq + nv + na :]
        return NativePhysics(qpos=qpos, qvel=qvel, act=act, time=time, ctrl=ctrl,
                             sensordata=sensordata, full_state=bits)


def _host_call(into, returning, shapes, *args):
    """Calls the engine on the host from inside a compiled program, batched under ``vmap``.

    On CPU, ``buffer_callback``: the engine reads XLA's input buffers and writes its output
    buffers in place (about 5 µs per call here, against about 100 µs for ``pure_callback``,
    which copies every argument and result through Python objects). Elsewhere (a program
    lowered for an accelerator), ``pure_callback``, which moves the data to the host and back.
    ``into`` and ``returning`` are thunks so the engine (a thread pool) is built at run time.
    """

    def on_cpu(*a):
        return buffer_callback(lambda ctx, out, *xs: into()(*out, *xs), shapes, vmap_method="broadcast_all")(*a)

    def elsewhere(*a):
        return jax.pure_callback(lambda *xs: returning()(*xs), shapes, *a, vmap_method="broadcast_all")

    if buffer_callback is None:
        return elsewhere(*args)
    return jax.lax.platform_dependent(*args, cpu=on_cpu, default=elsewhere)
