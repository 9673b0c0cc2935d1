"""Checkpoints with orbax: a deployable policy, and the whole train state of a run.

Two kinds:

* :func:`save` / :func:`load` / :func:`load_tree`: one pytree in one directory (the final
  ``policy/`` of a run).
* :class:`RunCheckpoints`: the whole train state (params, optimizer state, normaliser
  statistics, RNG key, env state, replay buffer, counters) every N iterations, under
  ``<run>/checkpoints/<iteration>/``, through orbax's ``CheckpointManager``. Each step holds
  three items: ``state`` (the train state's leaves, bit for bit), ``policy`` (what
  :mod:`rl_jax.export` needs, readable without building a trainer) and ``meta`` (JSON: algo,
  task, config, hyperparameters, iteration, env steps, ...), so that ``--resume`` can refuse a
  checkpoint of another run before building anything.

Writes are atomic: orbax writes a step into a temporary directory and renames it when it is
complete, so a run killed mid-write (SIGKILL) leaves the previous steps intact and an
unfinished temporary directory that is ignored (and cleaned up when the run is resumed). The
last ``max_to_keep`` steps are kept. Saving is synchronous: when :meth:`RunCheckpoints.save`
returns, the step is on disk.

The train state is stored as its flat list of leaves (typed PRNG keys as their raw key data),
restored into the structure of a template built by the same trainer; resuming therefore
continues exactly (bit for bit on CPU) where the saved run stood.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any, Dict, List, Optional

import jax
import numpy as np
import orbax.checkpoint as ocp

FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoints"


def _this_process() -> ocp.options.MultiprocessingOptions:
    """For trees this process holds whole: with several processes (rl_jax.distributed) only
    process 0 writes, after gathering the state, and must not wait for the others; each
    process reads for itself."""
    p = jax.process_index()
    return ocp.options.MultiprocessingOptions(primary_host=p, active_processes={p})


def save(path: str, tree: Any) -> str:
    """Writes ``tree`` to the directory ``path`` (replacing it); returns the absolute path."""
    path = os.path.abspath(path)
    with ocp.StandardCheckpointer(multiprocessing_options=_this_process()) as ckptr:
        ckptr.save(path, tree, force=True)
        ckptr.wait_until_finished()
    return path


def load(path: str, like: Any) -> Any:
    """Reads the pytree at ``path`` into the structure, shapes and dtypes of ``like``."""
    path = os.path.abspath(path)
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, like)
    with ocp.StandardCheckpointer(multiprocessing_options=_this_process()) as ckptr:
        return ckptr.restore(path, abstract)


def load_tree(path: str) -> Any:
    """Reads the pytree at ``path`` as saved (nested dicts of arrays), with no template."""
    path = os.path.abspath(path)
    with ocp.StandardCheckpointer(multiprocessing_options=_this_process()) as ckptr:
        return ckptr.restore(path)


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _leaf_names(n: int) -> List[str]:
    return [f"{i:05d}" for i in range(n)]


def flatten_state(tree: Any) -> tuple[Dict[str, np.ndarray], List[str]]:
    """``({"00000": leaf, ...}, [key path of each leaf])`` with PRNG keys as their key data."""
    with_paths = jax.tree_util.tree_flatten_with_path(tree)[0]
    paths = [jax.tree_util.keystr(p) for p, _ in with_paths]
    leaves = [np.asarray(jax.random.key_data(x) if _is_key(x) else x) for _, x in with_paths]
    return dict(zip(_leaf_names(len(leaves)), leaves)), paths


def _nonempty(flat: Dict[str, Any]) -> Dict[str, Any]:
    """orbax refuses arrays of size 0 (MJX data has some); their shape and dtype say it all."""
    return {k: v for k, v in flat.items() if int(np.prod(v.shape)) > 0}


def key_impls(tree: Any) -> List[Optional[str]]:
    """Per leaf: the PRNG implementation's name of a key array, None for other arrays."""
    return [str(jax.random.key_impl(x)) if _is_key(x) else None for x in jax.tree_util.tree_leaves(tree)]


def unflatten_state(flat: Dict[str, Any], like: Any, impls: List[Optional[str]]) -> Any:
    """Inverse of :func:`flatten_state` into the structure of ``like`` (arrays or shape structs)."""
    like_leaves, treedef = jax.tree_util.tree_flatten(like)
    out = []
    for name, ref, impl in zip(_leaf_names(len(like_leaves)), like_leaves, impls):
        x = flat[name] if name in flat else np.zeros(ref.shape, ref.dtype)  # size 0: not stored
        out.append(jax.random.wrap_key_data(x, impl=impl) if _is_key(ref) else jax.numpy.asarray(x))
    return jax.tree_util.tree_unflatten(treedef, out)


def _abstract_flat(like: Any) -> Dict[str, jax.ShapeDtypeStruct]:
    leaves = jax.tree_util.tree_leaves(like)
    specs = []
    for x in leaves:
        if _is_key(x):
            x = jax.eval_shape(jax.random.key_data, x)
        specs.append(jax.ShapeDtypeStruct(x.shape, x.dtype))
    return dict(zip(_leaf_names(len(leaves)), specs))


def state_from_flat(flat: Dict[str, Any], meta: Dict[str, Any], like: Any, where: str) -> Any:
    """A checkpoint's flat leaves (:meth:`RunCheckpoints.read_state`) in the structure of
    ``like``; raises ``ValueError`` naming the first leaf whose shape or dtype differs."""
    abstract = _abstract_flat(like)
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(like)[0]]
    if len(abstract) != len(meta["leaf_shapes"]):
        raise ValueError(f"checkpoint {where} holds a train state of {len(meta['leaf_shapes'])} arrays; "
                         f"this trainer's has {len(abstract)}")
    for path, spec, shape, dtype in zip(paths, abstract.values(), meta["leaf_shapes"], meta["leaf_dtypes"]):
        if list(spec.shape) != shape or str(spec.dtype) != dtype:
            raise ValueError(f"checkpoint {where}: train state leaf {path} is {dtype}{shape}; "
                             f"this trainer expects {spec.dtype}{list(spec.shape)}")
    flat = {k: np.asarray(v) for k, v in flat.items()}
    return unflatten_state(flat, like, meta["key_impls"])


def quiet_aborted_reads() -> None:
    """For reads that may meet a damaged checkpoint, called before them. When one read fails,
    tensorstore may still complete its other requests, at once or at exit, and hand their
    results to orbax's event loop, closed by then: Python reports each as an unraisable
    ``RuntimeError('Event loop is closed')`` traceback, and asyncio logs the tasks whose error
    nobody read. Those are dropped; every other error is reported as usual."""
    if not getattr(sys.unraisablehook, "_rl_jax_quiet", False):
        previous = sys.unraisablehook

        def hook(unraisable):
            if not _is_closed_loop(unraisable.exc_value):
                previous(unraisable)

        hook._rl_jax_quiet = True
        sys.unraisablehook = hook
    asyncio_log = logging.getLogger("asyncio")
    if _LOST_TASK_ERRORS not in asyncio_log.filters:
        asyncio_log.addFilter(_LOST_TASK_ERRORS)


def _is_closed_loop(e: BaseException) -> bool:
    return isinstance(e, RuntimeError) and str(e) == "Event loop is closed"


class _LostTaskErrors(logging.Filter):
    """asyncio's "Task exception was never retrieved" (and its Future form): the error of a
    read that another read's failure had already ended."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).split("\n", 1)[0].endswith("exception was never retrieved")


_LOST_TASK_ERRORS = _LostTaskErrors()


def short_error(e: BaseException, limit: int = 160) -> str:
    """The first line of an exception, cut to ``limit`` characters: orbax's and tensorstore's
    messages about a damaged file run to pages."""
    text = (str(e).strip().splitlines() or [""])[0] or type(e).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def find_checkpoint_dir(path: str) -> Optional[str]:
    """``path`` itself or ``path/checkpoints`` if either holds run checkpoints, else None."""
    for d in (os.path.join(path, CHECKPOINT_DIR), path):
        if os.path.isdir(d) and any(n.isdigit() for n in os.listdir(d)):
            return d
    return None


class RunCheckpoints:
    """The train-state checkpoints of one run, in ``directory`` (``<run>/checkpoints``)."""

    def __init__(self, directory: str, max_to_keep: int = 3, read_only: bool = False):
        self.directory = os.path.abspath(directory)
        # (orbax's own read_only mode logs warnings on every open: a reader here just never saves)
        self.read_only = read_only
        if not read_only:
            # made here, not by orbax: some releases (0.11.5 among them) refuse create=True beside
            # active_processes
            os.makedirs(self.directory, exist_ok=True)
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep,
            enable_async_checkpointing=False,  # a returned save is on disk: safe to exit or be killed
            create=False,
            cleanup_tmp_directories=not read_only,  # leftovers of a write cut short by a kill
            multiprocessing_options=_this_process(),  # several processes: 0 writes, each reads alone
        )
        self._mngr = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "policy", "meta"))

    def steps(self) -> List[int]:
        return sorted(self._mngr.all_steps())

    def latest_step(self) -> Optional[int]:
        return self._mngr.latest_step()

    def save(self, step: int, state: Any, policy: Any, meta: Dict[str, Any]) -> None:
        """Writes the train ``state``, its deployable ``policy`` pytree and JSON ``meta`` as ``step``."""
        if self.read_only:
            raise ValueError(f"{self.directory} was opened read-only")
        flat, paths = flatten_state(state)
        meta = dict(meta, format_version=FORMAT_VERSION, step=int(step), leaf_paths=paths,
                    leaf_shapes=[list(v.shape) for v in flat.values()],
                    leaf_dtypes=[str(v.dtype) for v in flat.values()], key_impls=key_impls(state))
        policy = jax.tree_util.tree_map(np.asarray, policy)
        self._mngr.save(int(step), args=ocp.args.Composite(
            state=ocp.args.StandardSave(_nonempty(flat)),
            policy=ocp.args.StandardSave(policy),
            meta=ocp.args.JsonSave(meta),
        ), force=True)
        self._mngr.wait_until_finished()

    def meta(self, step: Optional[int] = None) -> Dict[str, Any]:
        step = self.latest_step() if step is None else step
        return self._mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]

    def policy(self, step: Optional[int] = None) -> Any:
        """The ``policy`` item of ``step`` (default: the latest) as nested dicts of arrays."""
        step = self.latest_step() if step is None else step
        return self._mngr.restore(step, args=ocp.args.Composite(policy=ocp.args.StandardRestore()))["policy"]

    def read_state(self, step: int) -> Dict[str, Any]:
        """The train state of ``step`` as saved (its flat leaves, no template): reading it
        whole is also what tells an intact checkpoint from a damaged one."""
        return self._mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))["state"]

    def restore_state(self, step: int, like: Any) -> Any:
        """The train state of ``step`` in the structure of ``like`` (a state or its ``eval_shape``)."""
        return state_from_flat(self.read_state(step), self.meta(step), like, f"{self.directory}/{step}")

    def close(self) -> None:
        self._mngr.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
