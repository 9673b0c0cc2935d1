"""A replay buffer that lives on the device, inside the train state.

The buffer is a stateless spec (:class:`ReplayBuffer`: capacity and item layout, static) plus a
state pytree (:class:`ReplayState`: fixed-size arrays and two counters, traced), so inserting
and sampling are pure functions that compile into the training loop, and the whole buffer is
saved and restored with the rest of the train state.

Whole env batches are written circularly: ``insert`` of ``n`` items writes slots
``pos, pos+1, ..., pos+n-1 (mod capacity)``. ``sample`` draws indices uniformly from the
``size`` slots written so far, so no slot is sampled before it holds data.

With ``lanes > 1`` (SAC passes its ``num_envs``), the same slots are stored as a grid
``[capacity // lanes, lanes, ...]``: slot ``i`` is row ``i // lanes``, lane ``i % lanes``, and an
env batch of ``lanes`` items fills one row, env ``b`` always in lane ``b``. Inserting and sampling
mean exactly what they mean for the flat layout (same slots, same sampled indices), but the lane
axis can be sharded along with the env axis: each device keeps one shard of the buffer, its own
envs write into it without communication, and a uniform sample over the whole buffer gathers
each item from the device that holds it (:mod:`rl_jax.distributed`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class Experience:
    """One stored transition; in the buffer every leaf has a leading ``[capacity]`` axis.

    ``next_obs`` is the observation reached before any auto-reset; ``termination`` and
    ``truncation`` are kept apart so that a time limit keeps the bootstrap.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    termination: jax.Array
    truncation: jax.Array


@struct.dataclass
class ReplayState:
    data: Any  # pytree of [capacity, ...] arrays
    position: jax.Array  # next slot to write, int32 []
    size: jax.Array  # number of slots holding data, int32 []


def _bytes_of(item_spec) -> int:
    return sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree_util.tree_leaves(item_spec))


def available_memory_bytes(device=None) -> int | None:
    """Free memory of ``device`` (accelerators: its allocator's limit minus use; CPU: free RAM)."""
    device = device or jax.devices()[0]
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
        return None
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:  # pragma: no cover
        return None


def format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TiB"


class ReplayBuffer:
    """Spec of a buffer of ``capacity`` items shaped like ``item_spec`` (a pytree of arrays or
    ``jax.ShapeDtypeStruct``, one item without a batch axis)."""

    def __init__(self, capacity: int, item_spec: Any, lanes: int = 1):
        if not isinstance(capacity, int) or isinstance(capacity, bool) or capacity <= 0:
            raise ValueError(f"replay buffer: capacity must be a positive integer, got {capacity!r}")
        if not isinstance(lanes, int) or lanes <= 0 or capacity % lanes:
            raise ValueError(f"replay buffer: lanes must be a positive divisor of capacity {capacity}, got {lanes!r}")
        if capacity >= 2**31:
            raise ValueError(f"replay buffer: capacity must be below 2**31 (int32 indices), got {capacity}")
        self.capacity = capacity
        self.lanes = lanes
        self.item_spec = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)), item_spec)
        self.item_bytes = _bytes_of(self.item_spec)

    @property
    def nbytes(self) -> int:
        """Device memory the buffer's arrays take, known before allocating them."""
        return self.capacity * self.item_bytes

    def check_fits(self, device=None, fraction: float = 0.8, extra_bytes: int = 0) -> None:
        """Raises ``ValueError`` if the buffer (plus ``extra_bytes``, e.g. a vmapped batch of
        buffers) would take more than ``fraction`` of the free memory of ``device``."""
        free = available_memory_bytes(device)
        need = self.nbytes + extra_bytes
        if free is not None and need > fraction * free:
            largest = max(0, int((fraction * free - extra_bytes) // self.item_bytes))
            raise ValueError(
                f"replay buffer: capacity {self.capacity:,} needs {format_bytes(need)} "
                f"({format_bytes(self.item_bytes)} per transition), more than {fraction:.0%} of the "
                f"{format_bytes(free)} free on {device or jax.devices()[0]}; "
                f"use buffer_capacity <= {largest:,}"
            )

    @property
    def _slots_shape(self) -> tuple:
        return (self.capacity,) if self.lanes == 1 else (self.capacity // self.lanes, self.lanes)

    def init(self) -> ReplayState:
        data = jax.tree_util.tree_map(lambda s: jnp.zeros(self._slots_shape + s.shape, s.dtype), self.item_spec)
        return ReplayState(data=data, position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))

    def insert(self, state: ReplayState, items: Any) -> ReplayState:
        """Writes a batch of ``n`` items at the next ``n`` slots, wrapping.

        Leaves are ``[n, ...]``, or ``[k, lanes, ...]`` (``k`` env-batch steps, env-major within a
        step, as a collect scan gives them; this is slot order ``k * lanes + lane``).
        """
        spec_rank = jax.tree_util.tree_leaves(self.item_spec)[0].ndim
        lead = jax.tree_util.tree_leaves(items)[0].shape[: -spec_rank or None]
        if len(lead) == 2 and self.lanes == 1:  # flatten the step and env axes into slots
            items = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), items)
        elif len(lead) == 1 and self.lanes > 1:
            if lead[0] % self.lanes:
                raise ValueError(f"replay buffer: inserts must be whole rows of {self.lanes} lanes, got {lead[0]} items")
            items = jax.tree_util.tree_map(lambda x: x.reshape((-1, self.lanes) + x.shape[1:]), items)
        elif len(lead) == 2 and lead[1] != self.lanes:
            raise ValueError(f"replay buffer: items [k, lanes, ...] need lanes = {self.lanes}, got {lead[1]}")
        lead = jax.tree_util.tree_leaves(items)[0].shape[:1]
        n = lead[0] * self.lanes
        if n > self.capacity:
            raise ValueError(f"replay buffer: cannot insert {n} items into capacity {self.capacity}")
        rows = self.capacity // self.lanes
        # position is a multiple of lanes (whole rows are written), so row r starts at slot r * lanes
        idx = (state.position // self.lanes + jnp.arange(lead[0], dtype=jnp.int32)) % rows
        data = jax.tree_util.tree_map(lambda buf, x: buf.at[idx].set(x.astype(buf.dtype)), state.data, items)
        return ReplayState(
            data=data,
            position=(state.position + n) % self.capacity,
            size=jnp.minimum(state.size + n, self.capacity),
        )

    def sample_indices(self, state: ReplayState, key: jax.Array, batch_size: int) -> jax.Array:
        """Uniform over the written slots (``[0, size)``); ``size`` must be > 0."""
        return jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))

    def sample(self, state: ReplayState, key: jax.Array, batch_size: int) -> Any:
        return self._gather(state, self.sample_indices(state, key, batch_size))

    def sample_with_successor(self, state: ReplayState, key: jax.Array, batch_size: int, stride: int):
        """``(items, successors)``: items drawn uniformly from the written slots that have a
        written slot ``stride`` later, and the items in those later slots. With ``stride`` the
        number of envs that insert one item each per env step (SAC's ``num_envs``), the successor
        is the same env's next transition: ``stride`` slots later in write order, wrapping, and
        never a slot about to be overwritten (the newest ``stride`` slots are not drawn). Needs
        ``size > stride``; where the item ended an episode, its successor starts the next one."""
        n = jnp.maximum(state.size - stride, 1)
        start = (state.position - state.size) % self.capacity  # the oldest slot, in write order
        idx = self._add(start, jax.random.randint(key, (batch_size,), 0, n))
        return self._gather(state, idx), self._gather(state, self._add(idx, stride))

    def _add(self, a, b):
        """``(a + b) % capacity`` for ``0 <= a, b < capacity`` without int32 overflow (capacity may be
        up to 2**31 - 1)."""
        d = a - (self.capacity - b)
        return jnp.where(d < 0, d + self.capacity, d)

    def _gather(self, state: ReplayState, idx: jax.Array) -> Any:
        if self.lanes == 1:
            return jax.tree_util.tree_map(lambda buf: buf[idx], state.data)
        row, lane = idx // self.lanes, idx % self.lanes
        return jax.tree_util.tree_map(lambda buf: buf[row, lane], state.data)

