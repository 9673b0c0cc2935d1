"""Videos of a policy: one deterministic episode, drawn by MuJoCo's renderer without a display.

    frames, episode = render_episode(env, policy, params, key, width=480, height=360)
    write("cartpole.mp4", frames, episode["fps"])      # or .gif, or .png (one still)

The episode runs in JAX (the env's own physics, the exported ``policy(params, obs)`` of
:mod:`rl_jax.export`); its ``qpos``/``qvel`` are then copied into a native ``mujoco.MjData`` of the
task's model, one frame per env step, and drawn off-screen. The OpenGL context is headless:
``MUJOCO_GL`` (``egl`` or ``osmesa``) picks it when set, otherwise EGL is tried, then OSMesa,
then GLFW (which needs a display). On a machine with no GPU, EGL runs on Mesa's software
rasteriser (``libegl1`` and ``libgl1-mesa-dri`` from the distribution).

``.mp4`` is H.264 through the ffmpeg binary that the ``imageio-ffmpeg`` wheel ships; ``.gif``
is written with Pillow; ``.png`` is the still of the episode's middle frame. Files are written
under a temporary name and renamed, so a video is either complete or absent.
"""

from __future__ import annotations

import copy
import os
from typing import Any, Callable, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from rl_jax import evaluation

FORMATS = (".mp4", ".gif", ".png")
MAX_SIZE = 4096
MAX_FPS = 60.0


class RenderError(RuntimeError):
    """Rendering is impossible here or for this env; the message says why and what to do."""


def mujoco_model(env):
    """The ``mujoco.MjModel`` behind ``env`` (ours, brax's or Playground's)."""
    u = env.unwrapped
    model = getattr(u, "mj_model", None)
    if model is None and hasattr(u, "brax_env"):
        model = getattr(getattr(u.brax_env, "sys", None), "mj_model", None)
    if model is None:
        raise RenderError(f"cannot render {type(u).__name__}: it exposes no MuJoCo model (mj_model)")
    return model


def rollout(env, policy: Callable, params: Any, key: jax.Array, max_steps: int) -> Dict[str, np.ndarray]:
    """One deterministic episode of ``max_steps`` steps at most (cut at its first ``done``).

    Returns ``qpos [T+1, nq]``, ``qvel [T+1, nv]`` (the reset state first) and ``reward [T]``.
    """

    def step(state, _):
        nstate = env.step(state, policy(params, state.obs))
        return nstate, (nstate.physics.qpos, nstate.physics.qvel, nstate.reward, nstate.done)

    @jax.jit
    def run(params, key):
        state = env.reset(key)
        _, (qpos, qvel, reward, done) = jax.lax.scan(step, state, None, length=max_steps)
        return (jnp.concatenate([state.physics.qpos[None], qpos]), jnp.concatenate([state.physics.qvel[None], qvel]),
                reward, done)

    qpos, qvel, reward, done = (np.asarray(x) for x in run(params, key))
    ends = np.flatnonzero(done > 0)
    steps = int(ends[0]) + 1 if len(ends) else max_steps
    return {"qpos": qpos[: steps + 1], "qvel": qvel[: steps + 1], "reward": reward[:steps]}


def _gl_context(width: int, height: int):
    chosen = os.environ.get("MUJOCO_GL", "").lower().strip()
    names = [chosen] if chosen in ("egl", "osmesa", "glfw") else ["egl", "osmesa", "glfw"]
    errors = []
    for name in names:
        try:
            if name == "egl":
                from mujoco.egl import GLContext
            elif name == "osmesa":
                from mujoco.osmesa import GLContext
            else:
                from mujoco.glfw import GLContext
            ctx = GLContext(width, height)
            ctx.make_current()
            return ctx
        except Exception as e:  # each backend fails in its own way (ImportError, RuntimeError, ...)
            errors.append(f"{name}: {type(e).__name__}: {e}")
    raise RenderError(
        "no OpenGL backend for headless rendering works here (" + "; ".join(errors) + "). Install one "
        "(Debian/Ubuntu: apt-get install libegl1 libgl1-mesa-dri for EGL, or libosmesa6 for OSMesa) "
        "and set MUJOCO_GL=egl or MUJOCO_GL=osmesa"
    )


class Renderer:
    """Off-screen frames ``[height, width, 3]`` uint8 of a model's states."""

    def __init__(self, model, width: int, height: int, camera: Optional[str] = None):
        import mujoco

        model = copy.copy(model)  # the off-screen buffer size is set on a copy, not the env's model
        model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
        model.vis.global_.offheight = max(height, model.vis.global_.offheight)
        if model.nlight == 0:  # models without lights (ours): a brighter headlight than MuJoCo's default
            model.vis.headlight.ambient[:] = 0.35
            model.vis.headlight.diffuse[:] = 0.8
        self.model, self.width, self.height = model, width, height
        self._ctx = _gl_context(width, height)
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._opt, self._pert, self._cam = mujoco.MjvOption(), mujoco.MjvPerturb(), mujoco.MjvCamera()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._data = mujoco.MjData(model)
        mujoco.mjv_defaultFreeCamera(model, self._cam)
        if camera is not None:
            cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam_id < 0:
                names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
                self.close()
                raise RenderError(f"camera {camera!r} is not in the model; its cameras: {names}")
            self._cam.type, self._cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, cam_id
        elif model.njnt and model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE:
            # a free-floating body (locomotion): follow it from the side, at a few body lengths
            self._cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            self._cam.trackbodyid = int(model.jnt_bodyid[0])
            self._cam.distance, self._cam.elevation, self._cam.azimuth = 4.0, -15.0, 90.0

    def frame(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        import mujoco

        self._data.qpos[:] = qpos
        self._data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self._data)
        mujoco.mjv_updateScene(self.model, self._data, self._opt, self._pert, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, self._rect, self._con)
        return np.flipud(rgb)  # OpenGL's rows run bottom-up

    def close(self) -> None:
        if getattr(self, "_con", None) is not None:
            self._con.free()
            self._con = None
        if getattr(self, "_ctx", None) is not None:
            self._ctx.free()
            self._ctx = None


def render_episode(env, policy: Callable, params: Any, key: jax.Array, width: int = 480, height: int = 360,
                   max_steps: Optional[int] = None, camera: Optional[str] = None) -> Tuple[np.ndarray, Dict]:
    """Frames ``[N, height, width, 3]`` of one deterministic episode, and what it was.

    Frames are shown in real time at ``fps`` (``1 / env.dt``, every k-th step when that is
    above 60 frames per second).
    """
    model = mujoco_model(env)
    max_steps = max_steps or evaluation.step_cap(env)
    dt = float(getattr(env, "dt", model.opt.timestep))
    stride = max(1, int(round((1.0 / dt) / MAX_FPS)))
    renderer = Renderer(model, width, height, camera)  # first: a missing GL or camera fails fast
    try:
        episode = rollout(env, policy, params, key, max_steps)
        frames = np.stack([renderer.frame(q, v) for q, v in zip(episode["qpos"][::stride], episode["qvel"][::stride])])
    finally:
        renderer.close()
    steps = len(episode["reward"])
    return frames, {"steps": steps, "return": float(episode["reward"].sum()), "fps": 1.0 / (dt * stride)}


def write(path: str, frames: np.ndarray, fps: float) -> Dict[str, Any]:
    """Writes ``frames [N, H, W, 3]`` uint8 as ``.mp4``, ``.gif`` or ``.png`` (the middle frame)."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in FORMATS:
        raise RenderError(f"unknown video format {ext!r}; allowed: {list(FORMATS)}")
    n, h, w, _ = frames.shape
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.partial{ext}"
    if ext == ".png":
        from PIL import Image

        Image.fromarray(frames[n // 2]).save(tmp, format="PNG")
        n = 1
    elif ext == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        # GIF delays are in hundredths of a second
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], loop=0,
                       duration=max(20, int(round(100.0 / fps)) * 10))
    else:
        import imageio_ffmpeg

        import warnings

        with warnings.catch_warnings():  # ffmpeg is started by fork+exec, which JAX warns about
            warnings.simplefilter("ignore", RuntimeWarning)
            writer = imageio_ffmpeg.write_frames(tmp, (w, h), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                                 macro_block_size=2, ffmpeg_log_level="error")
            writer.send(None)
        for f in frames:
            writer.send(np.ascontiguousarray(f))
        writer.close()
    os.replace(tmp, path)
    return {"frames": n, "width": w, "height": h, "fps": fps}
