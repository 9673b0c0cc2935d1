"""A saved run played back: its policy's deterministic returns, and a video of an episode.

    from rl_jax import saved
    result = saved.evaluate_run("runs/cartpole", episodes=32)
    saved.render_run("runs/cartpole", "cartpole.mp4")

By default the run's own evaluation seed and episode count are used, so ``evaluate_run``
reproduces the evaluation the training ended with.
"""

from __future__ import annotations

import os
from typing import Any, Dict, Optional

from rl_jax.config import UserError, check_int, make_env


def load_run(run_dir: str, step: Optional[int] = None):
    """``(config.json, policy, params, env)`` of a run folder; raises :class:`UserError`."""
    from rl_jax import export

    try:
        run = export.read_run_config(run_dir)
        policy, params = export.load_policy(run_dir, step)
    except ValueError as e:
        raise UserError(str(e)) from None
    return run, policy, params, make_env(run["env"], run["env_overrides"], run.get("backend", "mjx"))


def evaluate_run(run_dir: str, episodes: Optional[int] = None, seed: Optional[int] = None,
                 step: Optional[int] = None) -> Dict[str, Any]:
    """Deterministic returns of the policy saved in ``run_dir`` (``rl-jax eval``)."""
    import jax

    from rl_jax import evaluation

    if episodes is not None:
        check_int("--episodes", episodes, 1)
    if seed is not None:
        check_int("--seed", seed, 0, 2**32)
    run, policy, params, env = load_run(run_dir, step)
    episodes = run.get("eval_episodes", 16) if episodes is None else episodes
    seed = run["seed"] if seed is None else seed
    ev = evaluation.evaluate_policy(env, policy, params, jax.random.fold_in(jax.random.key(seed), 1), episodes)
    return {"run": run_dir, "algo": run["algo"], "env": run["env"], "episodes": episodes, "seed": seed, "step": step,
            **evaluation.describe_returns(ev["return"], ev["length"]), "returns": ev["return"].tolist()}


def render_run(run_dir: str, out: str, width: int = 480, height: int = 360, max_steps: Optional[int] = None,
               seed: Optional[int] = None, step: Optional[int] = None, fps: Optional[float] = None,
               camera: Optional[str] = None) -> Dict[str, Any]:
    """Writes a video (``.mp4``, ``.gif``) or a still (``.png``) of one deterministic episode.

    Returns what was written, the episode (steps, return, fps) and its frames (``images``).
    """
    import jax

    from rl_jax import render

    ext = os.path.splitext(out)[1].lower()
    if ext not in render.FORMATS:
        raise UserError(f"--out {out!r}: unknown format {ext or '(none)'!r}; allowed: {list(render.FORMATS)}")
    check_int("--width", width, 16, render.MAX_SIZE + 1)
    check_int("--height", height, 16, render.MAX_SIZE + 1)
    if ext == ".mp4" and (width % 2 or height % 2):
        raise UserError(f"--width and --height must be even for .mp4 (H.264, yuv420p), got {width}×{height}")
    if max_steps is not None:
        check_int("--max-steps", max_steps, 1)
    if seed is not None:
        check_int("--seed", seed, 0, 2**32)
    if fps is not None and not (isinstance(fps, (int, float)) and 0 < fps <= 240):
        raise UserError(f"--fps must be a number in (0, 240], got {fps!r}")
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise UserError(f"--out {out!r}: the folder {folder} does not exist")
    run, policy, params, env = load_run(run_dir, step)
    seed = run["seed"] if seed is None else seed
    try:
        frames, episode = render.render_episode(env, policy, params, jax.random.fold_in(jax.random.key(seed), 2),
                                                width, height, max_steps, camera)
        written = render.write(out, frames, fps or episode["fps"])
    except render.RenderError as e:
        raise UserError(str(e)) from None
    return dict(written, **episode, out=out, images=frames)
