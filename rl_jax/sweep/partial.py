"""A chunk saved part way (``<out>/partial/``): its state, its metrics so far and the physics
that stepped it, so that a stopped sweep resumes inside the chunk on the same backend."""

from __future__ import annotations

import hashlib
import json
import os
from typing import Dict, Optional

import numpy as np

from rl_jax.sweep.program import Program
from rl_jax.sweep.results import _read_json, atomic_write_json
from rl_jax.sweep.spec import SweepError


def _partial_dir(out: str, padded, program: "Program", num_iterations: int) -> str:
    """Where a running chunk's checkpoint lives: named by its runs and program shape."""
    conf0 = padded[0][0]
    # a fused program's state has other shapes than its runs' own programs would: its own folder
    # (an unfused chunk keeps the name earlier versions gave it)
    ident = json.dumps([[c.config_id, s] for c, s in padded] + [program.chunk, program.segment_iterations,
                                                                 num_iterations] + ([conf0.static_key] if conf0.fused else []))
    return os.path.join(out, "partial", hashlib.sha1(ident.encode()).hexdigest()[:16])


PHYSICS_FILE = "physics.json"


def _physics_record(env) -> Dict[str, str]:
    """What steps ``env``: its backend (``native``, ``mjx``, ``brax``, ...) and its one-line description."""
    import envs

    inner = env.unwrapped
    return {"backend": str(getattr(inner, "backend", "") or type(inner).__name__),
            "physics": envs.describe_backend(env)}


def _check_partials(out: str, record: Dict[str, str], log) -> None:
    """Refuses to resume a chunk saved part way (``<out>/partial/``) under another physics backend
    than this call's: MuJoCo's float64 C engine on a CPU and MJX's float32 on a GPU are different
    dynamics, and a run trained half on each belongs to neither experiment. A description that
    differs within one backend (thread count, MuJoCo version) is logged, not refused."""
    root = os.path.join(out, "partial")
    if not os.path.isdir(root):
        return
    for name in sorted(os.listdir(root)):
        path = os.path.join(root, name)
        if not os.path.isdir(path):
            continue
        saved = _read_json(os.path.join(path, PHYSICS_FILE))
        if saved is None:
            log(f"note: {path} was saved by an rl_jax that did not record its physics; resuming it under "
                f"{record['physics']}")
        elif saved.get("backend") != record["backend"]:
            raise SweepError(
                f"{path} holds a chunk saved part way under physics {saved.get('physics')!r} (backend "
                f"{saved.get('backend')!r}); this call steps {record['physics']!r} (backend {record['backend']!r}). "
                "A run trained half on each belongs to neither experiment: resume it where its backend runs, or "
                f"delete {path} to train that chunk again from its start here")
        elif saved.get("physics") != record["physics"]:
            log(f"note: resuming {path}, saved under {saved.get('physics')}, under {record['physics']}")


def _save_partial(path: str, state, pieces, times, physics: Optional[Dict[str, str]] = None) -> None:
    """Saves a running chunk after the compiled calls timed in ``times`` (one entry per call,
    earlier invocations' included). ``pieces`` hold the metrics of those calls but not one piece
    per call: a resumed chunk's saved calls come back as one, so the count is ``len(times)``."""
    from rl_jax.checkpoint import RunCheckpoints

    os.makedirs(path, exist_ok=True)
    if physics is not None:
        atomic_write_json(os.path.join(path, PHYSICS_FILE), physics)
    # the metrics of the calls so far first (atomically), then the state: a state on disk
    # always has its metrics beside it
    calls_done = len(times)
    tmp = os.path.join(path, "metrics.tmp.npz")
    np.savez(tmp, **{k: np.concatenate([np.asarray(p[k]) for p in pieces], axis=1) for k in pieces[0]})
    os.replace(tmp, os.path.join(path, "metrics.npz"))
    with RunCheckpoints(os.path.join(path, "checkpoints"), max_to_keep=1) as ckpt:
        # (the "policy" item must hold a leaf: the call count serves; a chunk's runs keep no policy)
        ckpt.save(calls_done, state, {"calls_done": np.int32(calls_done)},
                  {"calls_done": calls_done, "times": list(times)})


def _load_partial(path: str, like, seg: int):
    """``(state, metrics so far, times, compiled calls done)`` of a saved running chunk, or None."""
    from rl_jax.checkpoint import RunCheckpoints

    if not os.path.isdir(os.path.join(path, "checkpoints")) or not os.path.exists(os.path.join(path, "metrics.npz")):
        return None
    with RunCheckpoints(os.path.join(path, "checkpoints"), read_only=True) as ckpt:
        step = ckpt.latest_step()
        if step is None:
            return None
        meta = ckpt.meta(step)
        state = ckpt.restore_state(step, like)
    with np.load(os.path.join(path, "metrics.npz")) as z:
        metrics = {k: z[k][:, : step * seg] for k in z.files}  # (a crash may leave one call more)
    short = {k: v.shape[1] for k, v in metrics.items() if v.shape[1] != step * seg}
    if len(meta["times"]) != step or short:
        # (a save that counted a resumed chunk's metric pieces as calls wrote too small a count:
        # more call times than calls, the state and the metrics of the later call)
        raise SweepError(
            f"{path} holds a chunk saved after {step} compiled calls of {seg} iterations, but with "
            f"{len(meta['times'])} call times and metrics of {short or step * seg} iterations; it cannot be resumed "
            f"as saved: delete {path} to train that chunk again from its start")
    return state, [metrics], list(meta["times"]), step
