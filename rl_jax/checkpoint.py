"""Saving and loading pytrees with orbax (writes are atomic: orbax renames a finished tmp dir)."""

from __future__ import annotations

import os
from typing import Any

import jax
import orbax.checkpoint as ocp


def _this_process() -> ocp.options.MultiprocessingOptions:
    """For a tree this process holds whole: with several processes (rl_jax.distributed) only
    process 0 writes, after gathering the state, and must not wait for the others."""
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
