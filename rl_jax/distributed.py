"""Data parallelism across devices and hosts with JAX's own sharding and distributed runtime.

Every batch in a train state has a leading env axis (``../shared/DESIGN.md``, "Devices"), so
running on ``N`` devices is a *sharding* of that axis over a one-axis :class:`jax.sharding.Mesh`
named ``"env"``; the trainers themselves are unchanged:

* ``env_state`` (every leaf ``[num_envs, ...]``) is split over the devices: each device steps
  its own ``num_envs / N`` envs;
* the SAC replay buffer is stored as ``[capacity / num_envs, num_envs, ...]`` (see
  :mod:`rl_jax.replay`) and its env (lane) axis is split the same way: one buffer shard per
  device, written by that device's envs without communication;
* so is PPO's per-env discounted return (``learner.return_stats.trace``) with
  ``normalize_rewards``;
* everything else (parameters, optimiser state, normaliser statistics, RNG key, counters) is
  replicated.

``trainer.run`` is compiled once with these ``in_shardings``/``out_shardings`` (GSPMD). The
program keeps the meaning of the one-device program, so the compiler inserts the communication
where the math needs it: gradients of losses averaged over a sharded batch are all-reduced
inside the update, the observation normaliser's sums over the batch are all-reduced before the
exact (Chan et al.) merge, and a uniformly sampled replay batch gathers each item from the
device that holds it. :func:`constrain_batch` (called by the learners on their minibatches)
tells the compiler to split the gradient computation itself over the devices. Random numbers
use one key for the whole batch; with ``jax_threefry_partitionable`` (on by default) they do not
depend on the sharding, so a run on ``N`` devices equals the one-device run with the same total
batch up to float reduction order.

Sweeps are the other kind of parallelism: independent runs (a ``vmap`` over seeds and
hyperparameter values) are placed along a mesh axis named ``"run"`` (:func:`sweep_run`), with no
communication between them.

Several hosts: every process runs the same command; :func:`initialize` calls
``jax.distributed.initialize`` first, and the mesh then spans the devices of all processes. Only
process 0 writes logs and checkpoints (:func:`is_writer`); :func:`save_state` gathers the state
and writes full (unsharded) arrays, so :func:`restore_state` can place a checkpoint on any
device count.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
from typing import Any, Callable, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec as P

AXIS = "env"  # the data-parallel mesh axis: the env batch
SWEEP_AXIS = "run"  # the mesh axis of independent runs in a sweep

# The mesh a program is being traced for, for constrain_batch. Not jax.set_mesh: under it, eager
# constants an env creates while being traced would be placed on every device of the mesh, and
# across processes such arrays cannot be closed over.
_TRACING_MESH: contextvars.ContextVar = contextvars.ContextVar("rl_jax_tracing_mesh", default=None)


@contextlib.contextmanager
def tracing_for(mesh: Mesh):
    """While tracing a program for ``mesh``: :func:`constrain_batch` then splits batches over it."""
    token = _TRACING_MESH.set(mesh)
    try:
        yield
    finally:
        _TRACING_MESH.reset(token)


def tracing_mesh() -> Optional[Mesh]:
    """The mesh of the program being traced (:func:`tracing_for`) if its ``"env"`` axis spans
    several devices, else None: where a batch is to be split over devices."""
    mesh = _TRACING_MESH.get()
    if mesh is None or AXIS not in mesh.axis_names or mesh.shape[AXIS] == 1:
        return None
    return mesh


# ---------------------------------------------------------------------------------------------
# Processes and meshes.


def initialize(coordinator_address: Optional[str] = None, num_processes: Optional[int] = None,
               process_id: Optional[int] = None, auto: bool = False) -> bool:
    """Starts JAX's distributed runtime if asked to; returns whether it was started.

    Arguments left ``None`` are read from ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and
    ``JAX_PROCESS_ID``. It starts when a coordinator address is known or ``auto`` is set (then
    ``jax.distributed.initialize`` detects SLURM, Open MPI, Kubernetes or Cloud TPU itself).
    Must run before anything else touches a JAX device.
    """
    env = os.environ
    coordinator_address = coordinator_address or env.get("JAX_COORDINATOR_ADDRESS") or None
    if num_processes is None and env.get("JAX_NUM_PROCESSES"):
        num_processes = _env_int("JAX_NUM_PROCESSES")
    if process_id is None and env.get("JAX_PROCESS_ID"):
        process_id = _env_int("JAX_PROCESS_ID")
    if coordinator_address is None and not auto:
        if num_processes not in (None, 1) or process_id not in (None, 0):
            raise ValueError(
                "--num-processes/--process-id need --coordinator-address (or JAX_COORDINATOR_ADDRESS), "
                "the host:port of process 0"
            )
        return False
    if coordinator_address is not None and (num_processes is None or process_id is None):
        raise ValueError(
            f"--coordinator-address {coordinator_address} needs --num-processes and --process-id "
            "(or JAX_NUM_PROCESSES and JAX_PROCESS_ID)"
        )
    if num_processes is not None and (num_processes < 1 or not 0 <= (process_id or 0) < num_processes):
        raise ValueError(
            f"--process-id must be in [0, --num-processes); got process id {process_id} of {num_processes}"
        )
    jax.distributed.initialize(coordinator_address=coordinator_address, num_processes=num_processes,
                               process_id=process_id)
    return True


def _env_int(name: str) -> int:
    try:
        return int(os.environ[name])
    except ValueError:
        raise ValueError(f"environment variable {name} must be an integer, got {os.environ[name]!r}") from None


def is_writer() -> bool:
    """True on the one process that writes logs and checkpoints (process 0)."""
    return jax.process_index() == 0


def any_process(flag: bool) -> bool:
    """True on every process if ``flag`` is true on any; a collective with several processes.

    The training loop asks this after every compiled chunk, so that a Ctrl-C or SIGTERM that
    reaches one process stops them all at the same chunk: a process that left the loop alone
    would wait in the checkpoint's gather while the others waited in the next chunk's
    all-reduce.
    """
    if jax.process_count() == 1:
        return bool(flag)
    from jax.experimental import multihost_utils

    return bool(np.any(multihost_utils.process_allgather(np.asarray([flag], np.int32))))


def make_mesh(num_devices: Optional[int] = None, axis: str = AXIS) -> Mesh:
    """A one-axis mesh over ``num_devices`` local devices of every process (default: all).

    With several processes the mesh holds ``num_devices × process_count`` devices.
    """
    local = jax.local_device_count()
    if num_devices is None:
        num_devices = local
    if not isinstance(num_devices, int) or isinstance(num_devices, bool) or not 1 <= num_devices <= local:
        raise ValueError(
            f"--devices must be an integer in [1, {local}] (the {jax.default_backend()} devices this "
            f"process sees), got {num_devices!r}"
        )
    by_process = {}
    for d in jax.devices():
        by_process.setdefault(d.process_index, []).append(d)
    devices = [d for p in sorted(by_process) for d in sorted(by_process[p], key=lambda d: d.id)[:num_devices]]
    return jax.make_mesh((len(devices),), (axis,), axis_types=(AxisType.Auto,), devices=devices)


def check_config(config, mesh: Mesh, trainer=None) -> None:
    """Raises ``ValueError`` naming the field when ``config`` cannot be split over ``mesh``."""
    n = mesh.size
    if config.num_envs % n:
        raise ValueError(
            f"config: num_envs ({config.num_envs}) must be a multiple of the number of devices ({n}) "
            f"to give every device the same number of envs"
        )
    buffer = getattr(trainer, "buffer", None)
    if n > 1 and buffer is not None and buffer.lanes != config.num_envs:
        raise ValueError(
            f"sac config: buffer_capacity ({config.buffer_capacity}) must be a multiple of num_envs "
            f"({config.num_envs}) to keep one replay-buffer shard per device"
        )


# ---------------------------------------------------------------------------------------------
# Shardings of a train state.


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def state_shardings(trainer, state, mesh: Mesh):
    """Shardings for a PPO or SAC ``TrainState`` (arrays or ``jax.ShapeDtypeStruct``) on ``mesh``.

    ``env_state`` and PPO's per-env discounted returns are split along their env axis, the
    replay buffer along its lane axis (when it has one lane per env), everything else is
    replicated.
    """
    rep = replicated(mesh)
    by_env = NamedSharding(mesh, P(AXIS))
    out = jax.tree_util.tree_map(lambda _: rep, state)
    out = out.replace(env_state=jax.tree_util.tree_map(lambda _: by_env, state.env_state))
    returns = getattr(getattr(state, "learner", None), "return_stats", None)
    if returns is not None:  # PPO's per-env discounted returns (normalize_rewards) lie with their envs
        out = out.replace(learner=out.learner.replace(return_stats=out.learner.return_stats.replace(trace=by_env)))
    buffer = getattr(trainer, "buffer", None)
    if buffer is not None and buffer.lanes > 1 and buffer.lanes % mesh.size == 0:
        by_lane = NamedSharding(mesh, P(None, AXIS))
        out = out.replace(replay=out.replay.replace(data=jax.tree_util.tree_map(lambda _: by_lane, state.replay.data)))
    return out


def constrain_batch(tree, axis: int = 0):
    """Asks the compiler to split ``axis`` of every leaf over the data-parallel devices.

    A no-op outside :func:`tracing_for` (as in :class:`Sharded`) a mesh with an ``"env"`` axis, and for
    leaves whose ``axis`` does not divide evenly, so the learners call it unconditionally.
    Called on a minibatch, it makes each device compute the loss and gradient of its part of
    the minibatch; the gradient (a mean over the minibatch) is then all-reduced.
    """
    mesh = tracing_mesh()
    if mesh is None:
        return tree
    size = mesh.shape[AXIS]
    sharding = NamedSharding(mesh, P(*([None] * axis + [AXIS])))

    def one(x):
        if x.ndim <= axis or x.shape[axis] % size:
            return x
        return jax.lax.with_sharding_constraint(x, sharding)

    return jax.tree_util.tree_map(one, tree)


def per_device(fn: Callable, mesh: Mesh, in_specs=None, check_vma: bool = True) -> Callable:
    """``fn`` (batched along a leading axis of every input and output) as one ``shard_map`` over
    the one-axis ``mesh`` when it spans several devices, else ``fn`` itself: each device computes
    its own slice of the batch, and nothing (a host physics callback's inputs included) is
    gathered onto every device. ``in_specs`` replaces the inputs' leading-axis spec (``P()`` for
    an input every device takes whole). ``check_vma=False`` where ``fn`` is a whole trainer: the
    checker cannot type what a host callback returns as varying along the axis, and independent
    runs need no collective for it to check."""
    if mesh.size == 1:
        return fn
    (axis,) = mesh.axis_names
    return jax.shard_map(fn, mesh=mesh, in_specs=P(axis) if in_specs is None else in_specs, out_specs=P(axis),
                         check_vma=check_vma)


# ---------------------------------------------------------------------------------------------
# Compiled, sharded programs.


class Sharded:
    """A trainer's ``init`` and ``run`` compiled for ``mesh``; see the module docstring.

    ``init(key, hp)`` returns a state laid out with :attr:`shardings`; ``run(state, hp)``
    (``num_iterations`` iterations, compiled once, the state donated) returns the next state, laid
    out the same, and the stacked metrics (replicated: every process can read them).
    """

    def __init__(self, trainer, mesh: Mesh, hp, num_iterations: int, key: Optional[jax.Array] = None,
                 donate: bool = True):
        check_config(trainer.config, mesh, trainer)
        self.trainer, self.mesh, self.num_iterations = trainer, mesh, num_iterations
        key = jax.random.key(0) if key is None else key
        self.abstract = jax.eval_shape(trainer.init, key, hp)
        self.shardings = state_shardings(trainer, self.abstract, mesh)
        rep = replicated(mesh)
        self._rep = rep
        self._init = jax.jit(trainer.init, in_shardings=(rep, rep), out_shardings=self.shardings)
        run = jax.jit(lambda s, h: trainer.run(s, h, num_iterations), in_shardings=(self.shardings, rep),
                      out_shardings=(self.shardings, rep), donate_argnums=(0,) if donate else ())
        with tracing_for(mesh):
            self._run = run.lower(self.abstract, hp).compile()

    def init(self, key: jax.Array, hp) -> Any:
        return self._init(self.replicate(key), self.replicate(hp))

    def run(self, state, hp) -> Tuple[Any, Any]:
        return self._run(state, self.replicate(hp))

    def replicate(self, tree):
        """The same value on every device of the mesh (every process must pass the same value)."""
        return place(tree, self._rep)

    def place(self, state):
        """A state from anywhere (a checkpoint, a one-device run) laid out for this mesh."""
        return place(state, self.shardings)


def place(tree, shardings):
    """``jax.device_put`` that also works across processes (each passes the same full value)."""
    if jax.process_count() == 1:
        return jax.device_put(tree, shardings)
    if isinstance(shardings, jax.sharding.Sharding):
        shardings = jax.tree_util.tree_map(lambda _: shardings, tree)

    def one(x, s):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return x if x.sharding == s else jax.device_put(x, s)
        if _is_key(x):
            impl = jax.random.key_impl(x)
            return jax.random.wrap_key_data(one(np.asarray(jax.random.key_data(x)), s), impl=impl)
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, s, lambda idx: x[idx])

    return jax.tree_util.tree_map(one, tree, shardings)


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def gather(tree):
    """Every leaf whole, as an array on this process's first local device (on every process)."""
    device = jax.local_devices()[0]

    def one(x):
        if not isinstance(x, jax.Array):
            return x
        if _is_key(x):
            impl = jax.random.key_impl(x)
            return jax.random.wrap_key_data(one(jax.random.key_data(x)), impl=impl)
        if x.is_fully_addressable:
            return jax.device_put(x, device)
        if x.is_fully_replicated:
            return jax.device_put(x.addressable_data(0), device)
        from jax.experimental import multihost_utils

        return jax.device_put(multihost_utils.process_allgather(x, tiled=True), device)

    return jax.tree_util.tree_map(one, tree)


# ---------------------------------------------------------------------------------------------
# Sweeps: independent runs placed across devices.


def sweep_run(trainer, num_iterations: int, hp, keys: jax.Array, mesh: Optional[Mesh] = None):
    """``len(keys)`` independent runs (``vmap`` over seeds, and over ``hp`` fields that have a
    leading axis of the same length), split along ``mesh``'s axis: ``N`` devices run ``N`` times
    as many runs at once. The number of runs must be a multiple of the mesh size.

    The runs are initialised one by one with one compiled ``trainer.init`` and stacked, since
    XLA's CPU runtime can deadlock on a vmapped init (``benchmarks/NOTES.md``); only
    ``trainer.run`` is vmapped. Returns ``(states, metrics)`` with a leading run axis, as the one-device ``vmap`` does.
    """
    from rl_jax.utils import batch_axes

    mesh = mesh or make_mesh(axis=SWEEP_AXIS)
    (axis,) = mesh.axis_names
    runs = keys.shape[0]
    if runs % mesh.size:
        raise ValueError(f"sweep: the number of runs ({runs}) must be a multiple of the number of devices ({mesh.size})")
    hp_axes = batch_axes(hp)
    by_run = NamedSharding(mesh, P(axis))
    hp_shardings = jax.tree_util.tree_map(lambda a: by_run if a == 0 else replicated(mesh), hp_axes,
                                          is_leaf=lambda a: a is None)

    init = jax.jit(trainer.init)
    states = []
    for i in range(runs):
        hp_i = jax.tree_util.tree_map(lambda x, a: x if a is None else x[i], hp, hp_axes)
        states.append(init(keys[i], hp_i))
    states = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)

    runs_fn = jax.vmap(lambda s, h: trainer.run(s, h, num_iterations), in_axes=(0, hp_axes))
    hp_specs = jax.tree_util.tree_map(lambda sh: sh.spec, hp_shardings)
    runs_fn = per_device(runs_fn, mesh, in_specs=(P(axis), hp_specs), check_vma=False)
    run = jax.jit(runs_fn, in_shardings=(by_run, hp_shardings), out_shardings=by_run, donate_argnums=0)
    return run(place(states, by_run), place(hp, hp_shardings))


# ---------------------------------------------------------------------------------------------
# Checkpoints that restore on any device count.


def _key_impl(x):
    """The PRNG implementation of a key array or of a key ``jax.ShapeDtypeStruct``."""
    return jax.random.key_impl(x) if isinstance(x, jax.Array) else x.dtype._impl


def _leaf_name(i: int) -> str:
    return f"{i:05d}"


def save_state(path: str, state) -> str:
    """Writes the whole ``state`` (sharded or not) with orbax as full arrays, from process 0 only.

    Every process must call it (the gather is collective); the others return once it is written.
    Leaves are stored as host arrays by position (PRNG keys as their key data): orbax refuses
    device arrays held by one process of several, and arrays of size 0 (which carry nothing).
    """
    from jax.experimental import multihost_utils

    from rl_jax import checkpoint

    path = os.path.abspath(path)
    leaves = jax.tree_util.tree_leaves(gather(state))
    flat = {}
    for i, x in enumerate(leaves):
        x = np.asarray(jax.random.key_data(x) if _is_key(x) else x)
        if x.size:
            flat[_leaf_name(i)] = x
    if is_writer():
        checkpoint.save(path, flat)
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(f"rl_jax save_state {path}")
    return path


def restore_state(path: str, like, shardings=None):
    """Reads a checkpoint of :func:`save_state` into the structure of ``like`` (arrays or
    ``jax.ShapeDtypeStruct``, e.g. ``jax.eval_shape(trainer.init, key, hp)``), whatever device
    count wrote it: whole on this process's first device, then laid out with ``shardings`` if
    given (e.g. ``Sharded(...).shardings``). Every process reads the whole checkpoint itself."""
    from rl_jax import checkpoint

    leaves, treedef = jax.tree_util.tree_flatten(like)
    specs = [jax.eval_shape(jax.random.key_data, x) if _is_key(x) else x for x in leaves]
    abstract = {_leaf_name(i): jax.ShapeDtypeStruct(x.shape, x.dtype)
                for i, x in enumerate(specs) if int(np.prod(x.shape))}
    flat = checkpoint.load(path, abstract)
    device = jax.local_devices()[0]
    out = []
    for i, (x, spec) in enumerate(zip(leaves, specs)):
        data = flat.get(_leaf_name(i), np.zeros(spec.shape, spec.dtype))
        data = jax.device_put(np.asarray(data), device)
        out.append(jax.random.wrap_key_data(data, impl=_key_impl(x)) if _is_key(x) else data)
    tree = jax.tree_util.tree_unflatten(treedef, out)
    return tree if shardings is None else place(tree, shardings)
