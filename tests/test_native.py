"""The native physics backend (envs/native.py): it is MuJoCo, step for step; thread count does
not change results; edits of the float32 fields reach the physics; and it agrees with MJX on the
same task and actions within float32 tolerance."""

from __future__ import annotations

import pickle

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.native import NativeEnv, available_cores
from rl_jax.wrappers import BatchedEnv


def _f64(physics):
    return np.asarray(physics.full_state).view(np.float64)


def test_native_is_mujoco_step_for_step():
    """ant (free joint, contacts, a position sensor): the float64 state after each env step is
    bit for bit what mj_step gives from the same state and ctrl, with the solver started cold
    at each env step (qacc_warmstart = 0) as mujoco.rollout does."""
    env = envs.make("ant", backend="native", num_threads=1).unwrapped
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    m = env.mj_model
    s = reset(jax.random.key(0))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = np.asarray(s.physics.qpos), np.asarray(s.physics.qvel)
    mujoco.mj_forward(m, d)
    np.testing.assert_array_equal(np.asarray(s.physics.sensordata), d.sensordata.astype(np.float32))
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    expected = np.empty(mujoco.mj_stateSize(m, full))
    rng = np.random.default_rng(0)
    contacts = 0
    for t in range(20):
        s = step(s, jnp.asarray(rng.uniform(-1, 1, env.action_size), jnp.float32))
        d.ctrl[:] = np.asarray(s.physics.ctrl)
        d.qacc_warmstart[:] = 0.0
        mujoco.mj_step(m, d, nstep=env.frame_skip)
        mujoco.mj_getState(m, d, expected, full)
        np.testing.assert_array_equal(_f64(s.physics), expected, err_msg=f"step {t}")
        np.testing.assert_array_equal(np.asarray(s.physics.qpos), d.qpos.astype(np.float32))
        np.testing.assert_array_equal(np.asarray(s.physics.sensordata), d.sensordata.astype(np.float32))
        assert float(s.physics.time) == pytest.approx(d.time, rel=1e-6)
        contacts = max(contacts, d.ncon)
    assert contacts > 0  # the feet touched the floor: contacts were part of it


@pytest.mark.parametrize("name", ["hopper", "ant"])
def test_results_do_not_depend_on_the_thread_count(name):
    """Batched steps with auto-resets (episodes of 4 steps) on 1 thread (the calling thread) and on a pool of 3: every leaf
    of the final state and of every step's observations and rewards is bitwise equal."""
    num_envs, steps = 6, 10

    def run(threads):
        env = envs.make(name, backend="native", num_threads=threads, episode_length=4)
        benv = BatchedEnv(env, num_envs)

        @jax.jit
        def go(key):
            def body(s, k):
                a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
                s = benv.step(s, a)
                return s, (s.obs, s.reward, s.done)

            return jax.lax.scan(body, benv.reset(key), jax.random.split(jax.random.key(1), steps))

        state, traj = go(jax.random.key(0))
        state = state.replace(info={k: v for k, v in state.info.items() if k != "reset_key"})
        return jax.device_get((state, traj))

    runs = [run(t) for t in (1, 3)]
    assert np.asarray(runs[0][1][2]).sum() >= num_envs  # episodes did end and reset
    for other in runs[1:]:
        for a, b in zip(jax.tree_util.tree_leaves(runs[0]), jax.tree_util.tree_leaves(other)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_edited_float32_fields_reach_the_physics():
    """physics.replace(qpos=..., qvel=...) wins over the exact state it came with."""
    env = envs.make("pendulum", backend="native").unwrapped
    s = env.reset(jax.random.key(0))
    s = s.replace(physics=s.physics.replace(qpos=jnp.array([0.3], jnp.float32), qvel=jnp.array([-0.5], jnp.float32)))
    s = jax.jit(env.step)(s, jnp.array([0.25], jnp.float32))
    d = mujoco.MjData(env.mj_model)
    d.qpos[:], d.qvel[:], d.ctrl[:] = np.float32(0.3), np.float32(-0.5), np.float32(0.25)
    mujoco.mj_step(env.mj_model, d, nstep=env.frame_skip)
    np.testing.assert_array_equal(_f64(s.physics)[1:3], np.r_[d.qpos, d.qvel])


# Short-horizon agreement of the two backends: MJX computes in float32 and carries the solver's
# warm start, native in float64 starting the solver cold each env step. Over 20 steps from the
# same reset with the same actions, observations and rewards agree within 1e-4 (seen: pendulum
# 3e-6, cartpole 3e-7, hopper 5e-6 including its ground contacts) and terminations exactly.
# Contact-rich 3-D tasks drift faster (ant: 1e-2 by step 20), so hopper stands for locomotion.
CROSS_STEPS = 20


@pytest.mark.parametrize("name", ["pendulum", "cartpole", "hopper"])
def test_native_and_mjx_trajectories_match(name, compiled_env):
    num = 2  # the contract tests' compiled batch functions (3-step time limit; physics runs on)
    runs = {}
    for backend in ("mjx", "native"):
        env, reset, step = compiled_env(name, backend)
        s = reset(jax.random.split(jax.random.key(5), num))
        keys = jax.random.split(jax.random.key(6), CROSS_STEPS)
        traj = []
        for k in keys:
            s = step(s, jax.random.uniform(k, (num, env.action_size), minval=-1.0, maxval=1.0))
            term = np.asarray(s.done) * (1 - np.asarray(s.info["truncation"]))
            traj.append((np.asarray(s.obs), np.asarray(s.reward), term))
        runs[backend] = traj
    for t, (a, b) in enumerate(zip(runs["mjx"], runs["native"])):
        np.testing.assert_allclose(a[0], b[0], rtol=1e-4, atol=1e-4, err_msg=f"{name} obs, step {t}")
        np.testing.assert_allclose(a[1], b[1], rtol=1e-4, atol=1e-4, err_msg=f"{name} reward, step {t}")
        np.testing.assert_array_equal(a[2], b[2], err_msg=f"{name} termination, step {t}")
    if name == "hopper":  # the comparison went through a fall, not only free flight
        assert max(np.abs(x[0][:, 6:]).max() for x in runs["native"]) > 0.5


def test_backend_choice_and_errors():
    assert envs.resolve_backend("auto") == ("native" if jax.default_backend() == "cpu" else "mjx")
    assert envs.make("cartpole", backend="mjx").unwrapped.backend == "mjx"
    env = envs.make("cartpole", backend="native", num_threads=3)
    assert env.unwrapped.num_threads == 3
    assert envs.describe_backend(env).startswith("native (MuJoCo ") and "3 threads" in envs.describe_backend(env)
    assert envs.make("cartpole", backend="native").unwrapped.num_threads == available_cores()
    with pytest.raises(ValueError, match="num_threads must be a positive integer, got 0"):
        envs.make("cartpole", backend="native", num_threads=0)
    with pytest.raises(ValueError, match="num_threads applies to the native backend only"):
        envs.make("cartpole", backend="mjx", num_threads=2)
    with pytest.raises(ValueError, match="brax:ant: brax and Playground envs run on their own MJX pipelines"):
        envs.make("brax:ant", backend="native")
    # what backend_for says steps an env is what the built env says (told before building it)
    for name, backend in (("cartpole", "auto"), ("cartpole", "native"), ("cartpole", "mjx"),
                          ("brax:inverted_pendulum", "auto")):
        assert envs.backend_for(name, backend) == envs.make(name, backend=backend).unwrapped.backend, (name, backend)
    with pytest.raises(ValueError, match="brax:ant: brax and Playground envs run on their own MJX pipelines"):
        envs.backend_for("brax:ant", "native")


def test_native_env_pickles_without_its_thread_pool():
    env = envs.make("pendulum", backend="native")
    s = jax.jit(env.step)(env.reset(jax.random.key(0)), jnp.ones((1,)))
    clone = pickle.loads(pickle.dumps(env))
    assert isinstance(clone.unwrapped, NativeEnv) and clone.unwrapped._engine is None
    s2 = jax.jit(clone.step)(clone.reset(jax.random.key(0)), jnp.ones((1,)))
    np.testing.assert_array_equal(np.asarray(s.physics.full_state), np.asarray(s2.physics.full_state))


def test_ppo_runs_unchanged_on_both_backends(small_trainer, small_init, small_run, small_hp):
    """The same small PPO (2 iterations, 8 cartpole envs with auto-resets) from the same seed on
    MJX and on native (conftest's trainer, on ``auto``: native on CPU): the physics agree to
    float32 rounding, so the trained parameters do too."""
    from rl_jax import ppo
    from tests.conftest import SMALL_CONFIG

    assert small_trainer.env.env.unwrapped.backend == envs.resolve_backend("auto")
    other = "mjx" if small_trainer.env.env.unwrapped.backend == "native" else "native"
    trainer = ppo.make_trainer(envs.make("cartpole", backend=other), SMALL_CONFIG)
    key = jax.random.key(0)
    s_other, m_other = jax.jit(lambda k: trainer.run(trainer.init(k, small_hp), small_hp, 2))(key)
    s_auto, m_auto = small_run(small_init(key, small_hp), small_hp)
    assert int(s_other.env_steps) == int(s_auto.env_steps) == 2 * SMALL_CONFIG.batch_size
    for a, b in zip(jax.tree_util.tree_leaves(s_other.learner.params), jax.tree_util.tree_leaves(s_auto.learner.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(m_other["policy_loss"], m_auto["policy_loss"], rtol=1e-3, atol=1e-5)
    assert float(m_auto["episodes"].sum()) > 0  # episodes ended and were reset


def test_compiled_step_calls_the_engine_in_place_not_through_pure_callback():
    """On CPU the step is one buffer callback (the engine writes XLA's buffers in place, about
    5 µs per call) and no pure_callback (about 100 µs per call, which made small batches
    callback-bound)."""
    env = envs.make("cartpole", backend="native", num_threads=1)
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), 4))
    hlo = jax.jit(jax.vmap(env.step)).lower(s, jnp.zeros((4, 1))).compile().as_text()
    assert "xla_buffer_python_cpu_callback" in hlo
    assert '"xla_python_cpu_callback"' not in hlo and "xla_ffi_python_cpu_callback" not in hlo


def test_pure_callback_path_equals_the_in_place_path(monkeypatch):
    """The path a program lowered for an accelerator takes (pure_callback, arrays returned)
    gives the same bits as the CPU path (buffers written in place), resets included."""
    import envs.native as native

    def run():
        env = BatchedEnv(envs.make("hopper", backend="native", num_threads=2, episode_length=8), 3)

        def body(s, k):
            s = env.step(s, jax.random.uniform(k, (3, env.action_size), minval=-1.0, maxval=1.0))
            return s, (s.obs, s.reward, s.done)

        return jax.jit(lambda k: jax.lax.scan(body, env.reset(k), jax.random.split(k, 30)))(jax.random.key(3))

    in_place = run()
    monkeypatch.setattr(native, "buffer_callback", None)
    returned = run()
    for a, b in zip(jax.tree_util.tree_leaves(in_place), jax.tree_util.tree_leaves(returned)):
        if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, b = jax.random.key_data(a), jax.random.key_data(b)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(jnp.sum(in_place[1][2])) >= 3  # episodes ended and the envs were reset


def test_two_devices_step_their_own_envs_and_equal_one_device(tmp_path):
    """Under a program sharded over 2 (forced host) devices, each device's engine call gets only
    its own half of the env batch (shard_map), not the gathered batch twice, and PPO trains to
    the parameters of the one-device run."""
    import json
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = str(tmp_path / "native_devices.json")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", PYTHONPATH=root)
    proc = subprocess.run([sys.executable, "-m", "tests.native_scenarios", out], cwd=root, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.load(open(out))
    assert res["param_diff"] < 1e-5
    assert res["step_batches"] == [4] * (2 * res["steps_expected"])
