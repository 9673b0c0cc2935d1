"""``physics_state="live"``: a batched step that keeps current only the physics fields a later
step reads (rl_jax.wrappers). The observations, rewards, dones and live fields must be those
of the full step; the other fields pass through unchanged; the trainers take the option."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rl_jax import ppo, sac
from rl_jax.wrappers import BatchedEnv

from tests.conftest import SMALL_CONFIG, SMALL_SAC_CONFIG

B, T = 3, 7


def _names(tree):
    return [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]


def test_live_step_equals_full_step_on_mjx():
    # brax's inverted pendulum on MJX, episodes of 3 steps: the 7 steps cross two auto-resets
    env = envs.make("brax:inverted_pendulum", episode_length=3)
    full, live = BatchedEnv(env, B), BatchedEnv(env, B, physics_state="live")
    state = jax.jit(full.reset)(jax.random.key(0))
    mask = live.live_physics(state, jnp.zeros((B, env.action_size)))
    names = _names(state.physics)
    assert mask is not None and len(mask) == len(names)
    kept = {n for n, m in zip(names, mask) if m}
    # what the next step integrates from is live; most of MJX's Data is recomputed, not read
    assert {".qpos", ".qvel"} <= kept and len(kept) < len(names) / 4, kept
    # "auto": live off the CPU for MJX (on a CPU the smaller program can be the slower one)
    assert BatchedEnv(env, B, physics_state="auto").live == (jax.default_backend() != "cpu")

    def scan(benv):
        def body(s, k):
            ns = benv.step(s, jax.random.uniform(k, (B, env.action_size), minval=-1.0, maxval=1.0))
            return ns, (ns.obs, ns.reward, ns.done, ns.info["final_obs"])
        return jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.key(1), T)))

    (end_full, ys_full), (end_live, ys_live) = scan(full)(state), scan(live)(state)
    assert float(jnp.sum(ys_full[2])) >= 2 * B  # the resets happened
    for a, b in zip(ys_full, ys_live):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    leaves = zip(names, mask, jax.tree_util.tree_leaves(state.physics), jax.tree_util.tree_leaves(end_full.physics),
                 jax.tree_util.tree_leaves(end_live.physics))
    moved = 0
    for name, m, start, a, b in leaves:
        if m:
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6, err_msg=name)
        else:  # passed through from the state the rollout started from
            np.testing.assert_array_equal(np.asarray(b), np.asarray(start), err_msg=name)
            moved += not np.array_equal(np.asarray(a), np.asarray(start))
    assert moved > 0  # the full step did change fields that the live one left alone
    np.testing.assert_array_equal(np.asarray(end_full.info["episode_length"]), np.asarray(end_live.info["episode_length"]))


def test_live_step_on_the_native_backend():
    # cartpole on the host MuJoCo: the callback integrates from full_state; its copies of time,
    # ctrl and sensordata are outputs no later step reads
    env = envs.make("cartpole")
    full, live = BatchedEnv(env, B), BatchedEnv(env, B, physics_state="live")
    state = full.reset(jax.random.key(0))
    mask = live.live_physics(state, jnp.zeros((B, env.action_size)))
    kept = {n for n, m in zip(_names(state.physics), mask) if m}
    assert ".full_state" in kept and ".time" not in kept and ".ctrl" not in kept, kept
    assert not BatchedEnv(env, B, physics_state="auto").live  # the callback computes every field anyway
    a, b = state, state
    for t in range(4):
        action = jnp.full((B, env.action_size), 0.5 - 0.3 * t, jnp.float32)
        a, b = full.step(a, action), live.step(b, action)
        np.testing.assert_array_equal(np.asarray(a.obs), np.asarray(b.obs))
        np.testing.assert_array_equal(np.asarray(a.reward), np.asarray(b.reward))
    np.testing.assert_array_equal(np.asarray(b.physics.ctrl), np.asarray(state.physics.ctrl))
    assert not np.array_equal(np.asarray(a.physics.ctrl), np.asarray(state.physics.ctrl))


def test_physics_state_is_validated_and_reaches_the_trainers():
    env = envs.make("cartpole")
    with pytest.raises(ValueError, match=r"physics_state must be one of \['full', 'live', 'auto'\], got 'some'"):
        BatchedEnv(env, 2, physics_state="some")
    with pytest.raises(ValueError, match=r"ppo config: physics_state must be one of \['full', 'live', 'auto'\]"):
        ppo.make_trainer(env, dataclasses.replace(SMALL_CONFIG, physics_state="lean"))
    with pytest.raises(ValueError, match=r"sac config: physics_state must be one of \['full', 'live', 'auto'\]"):
        sac.make_trainer(envs.make("pendulum"), dataclasses.replace(SMALL_SAC_CONFIG, physics_state=True))
    for mode in ("full", "live"):
        assert ppo.make_trainer(env, dataclasses.replace(SMALL_CONFIG, physics_state=mode)).env.physics_state == mode
        sac_trainer = sac.make_trainer(envs.make("pendulum"), dataclasses.replace(SMALL_SAC_CONFIG, physics_state=mode))
        assert sac_trainer.env.live == (mode == "live")
    assert ppo.make_trainer(env, SMALL_CONFIG).env.physics_state == "auto"  # the default


def test_live_step_under_vmap_over_seeds():
    # a sweep vmaps the trainer over seeds: the analysis then sees one seed's shapes
    env = envs.make("cartpole")
    full, live = BatchedEnv(env, B), BatchedEnv(env, B, physics_state="live")
    states = jax.vmap(full.reset)(jax.random.split(jax.random.key(0), 2))
    action = jnp.tile(jnp.linspace(-1.0, 1.0, B)[None, :, None], (2, 1, env.action_size)).astype(jnp.float32)
    a, b = jax.vmap(full.step)(states, action), jax.vmap(live.step)(states, action)
    np.testing.assert_array_equal(np.asarray(a.obs), np.asarray(b.obs))
    np.testing.assert_array_equal(np.asarray(b.physics.ctrl), np.asarray(states.physics.ctrl))  # passed through
    assert len(live._live) == 1


def test_live_step_falls_back_to_the_full_step_with_a_warning(monkeypatch):
    from rl_jax import wrappers

    def broken(*args, **kwargs):
        raise NotImplementedError("no dead-code pass here")

    monkeypatch.setattr(wrappers, "_used_inputs", broken)
    env = envs.make("cartpole")
    live = BatchedEnv(env, B, physics_state="live")
    state = live.reset(jax.random.key(0))
    action = jnp.full((B, env.action_size), 0.5, jnp.float32)
    with pytest.warns(RuntimeWarning, match="could not be found .NotImplementedError: no dead-code pass here.; every "
                                            "field is kept current"):
        s = live.step(state, action)
    full = BatchedEnv(env, B).step(state, action)
    np.testing.assert_array_equal(np.asarray(s.physics.ctrl), np.asarray(full.physics.ctrl))
    np.testing.assert_array_equal(np.asarray(s.obs), np.asarray(full.obs))
