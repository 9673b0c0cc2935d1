"""Small helpers shared by the algorithms."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def strip_weak_types(tree):
    """Returns ``tree`` with every weakly typed array made strongly typed.

    A jitted function whose inputs carry weak types (a Python scalar turned into an array) is
    compiled again when it later sees the strongly typed outputs of its own first call.
    """

    def strong(x):
        if isinstance(x, jax.Array) and getattr(x, "weak_type", False):
            return jnp.asarray(x, dtype=x.dtype)  # an explicit dtype makes the result strongly typed
        return x

    return jax.tree_util.tree_map(strong, tree)


def as_float_arrays(tree):
    """Float32 arrays for every leaf: traced hyperparameters with no weak types."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), tree)


def divisor_at_most(n: int, limit: int) -> int:
    """Largest divisor of ``n`` that is ``<= limit`` (at least 1)."""
    limit = max(1, min(n, limit))
    for d in range(limit, 0, -1):
        if n % d == 0:
            return d
    return 1


def batch_axes(tree):
    """``in_axes`` for ``jax.vmap``: 0 for leaves with a leading batch axis, None for scalars.

    Lets a sweep batch only some hyperparameters:
    ``jax.vmap(f, in_axes=(batch_axes(hp),))(hp.replace(learning_rate=jnp.array([1e-4, 1e-3])))``.
    """
    return jax.tree_util.tree_map(lambda x: 0 if jnp.ndim(x) > 0 else None, tree)


# The NaN guard: each compiled iteration reports these flags (1.0 where the quantity holds a NaN
# or an infinity) in its metrics; the host checks them between chunks, before a checkpoint.
NONFINITE_FLAGS = {"nonfinite_loss": "loss", "nonfinite_grad": "gradient", "nonfinite_params": "parameters"}


def nonfinite_flags(losses, grad_norms, params) -> dict:
    """``{"nonfinite_loss", "nonfinite_grad", "nonfinite_params"}``: float32 ``[]`` flags.

    ``losses`` and ``grad_norms`` are arrays (any shape) of this iteration's losses and global
    gradient norms (a NaN in any minibatch survives their mean); ``params`` is any pytree. The
    cost is one reduction per parameter array.
    """

    def bad(x):
        return jnp.logical_not(jnp.all(jnp.isfinite(x))).astype(jnp.float32)

    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(params)]
    params_ok = jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)
    return {
        "nonfinite_loss": bad(jnp.asarray(losses)),
        "nonfinite_grad": bad(jnp.asarray(grad_norms)),
        "nonfinite_params": jnp.logical_not(params_ok).astype(jnp.float32),
    }


def validate_if_concrete(hp):
    """``hp.validate()`` unless ``hp`` is being traced (values are unknown inside ``jit``).

    Lets ``trainer.init(key, hp)`` called eagerly refuse bad hyperparameters before anything is
    compiled; the CLI validates them itself before tracing.
    """
    if not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(hp)):
        hp.validate()
    return hp


def gated(pred, true_fn, false_fn, operand, *, select: bool | None = None):
    """``true_fn(operand)`` if the scalar ``pred`` holds, else ``false_fn(operand)``.

    On a CPU this is a ``lax.cond``: the branch not taken costs nothing. On other platforms
    both branches run and the result is selected: on a GPU, a conditional whose branch holds a
    loop costs more than the work it skips (SAC's updates behind their warm-up gate: about a
    tenth of an iteration at 128 envs, ``benchmarks/NOTES.md``). Both forms compute the same
    values (XLA may fuse them differently, so equal up to float rounding). ``select`` forces one
    form (``True``: select, ``False``: conditional) whatever the platform.
    """
    def by_cond(x):
        return jax.lax.cond(pred, true_fn, false_fn, x)

    def by_select(x):
        return jax.tree_util.tree_map(lambda a, b: jnp.where(pred, a, b), true_fn(x), false_fn(x))

    if select is not None:
        return (by_select if select else by_cond)(operand)
    return jax.lax.platform_dependent(operand, cpu=by_cond, default=by_select)
