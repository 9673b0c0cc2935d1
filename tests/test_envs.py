"""The env contract, checked for every registered task (one compiled function per task)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rl_jax.wrappers import BatchedEnv

EPISODE_LENGTH = 3
STEPS = 7
NUM_ENVS = 2


def _rollout(name):
    env = envs.make(name, episode_length=EPISODE_LENGTH)
    benv = BatchedEnv(env, NUM_ENVS)

    @jax.jit
    def run(key):
        k_reset, k_act = jax.random.split(key)
        s0 = benv.reset(k_reset)

        def body(s, k):
            a = jax.random.uniform(k, (NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0)
            ns = benv.step(s, a)
            out = dict(obs=ns.obs, reward=ns.reward, done=ns.done, truncation=ns.info["truncation"],
                       final_obs=ns.info["final_obs"], steps=ns.info["steps"],
                       final_length=ns.info["final_length"])
            return ns, out

        _, traj = jax.lax.scan(body, s0, jax.random.split(k_act, STEPS))
        return s0, traj

    return env, run(jax.random.key(0))


@pytest.fixture(scope="module", params=envs.names())
def rollout(request):
    return (request.param,) + _rollout(request.param)


def test_shapes_and_finite_values(rollout):
    name, env, (s0, traj) = rollout
    assert env.observation_size > 0 and env.action_size > 0
    assert s0.obs.shape == (NUM_ENVS, env.observation_size)
    assert traj["obs"].shape == (STEPS, NUM_ENVS, env.observation_size)
    assert traj["reward"].shape == (STEPS, NUM_ENVS)
    assert traj["done"].shape == (STEPS, NUM_ENVS)
    for k, v in traj.items():
        assert np.all(np.isfinite(np.asarray(v))), (name, k)
    assert s0.obs.dtype == jnp.float32 and traj["reward"].dtype == jnp.float32


def test_truncation_at_episode_limit_and_auto_reset(rollout):
    name, env, (s0, traj) = rollout
    done = np.asarray(traj["done"]) > 0
    trunc = np.asarray(traj["truncation"]) > 0
    length = np.asarray(traj["final_length"])
    steps = np.asarray(traj["steps"])
    # A truncation happens exactly when an episode reaches the limit without terminating.
    assert np.all(trunc <= done)
    assert np.all(length[trunc] == EPISODE_LENGTH)
    assert np.all(length[done] <= EPISODE_LENGTH)
    reached = length == EPISODE_LENGTH
    assert np.all(done[reached]), "an episode went past the time limit"
    # Without early terminations the limit is hit at steps 3 and 6.
    if not (done & ~trunc).any():
        assert trunc[EPISODE_LENGTH - 1].all() and trunc[2 * EPISODE_LENGTH - 1].all()
    # After a done the env is reset: counter back to 0 and the next obs is not the final one.
    assert np.all(steps[done] == 0)
    assert np.all(steps[~done] > 0)
    final_obs, obs = np.asarray(traj["final_obs"]), np.asarray(traj["obs"])
    np.testing.assert_array_equal(final_obs[~done], obs[~done])
    assert np.all(np.any(final_obs[done] != obs[done], axis=-1))


def test_unknown_task_and_option():
    with pytest.raises(ValueError, match="unknown env 'nope'.*registered tasks are"):
        envs.make("nope")
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['frameskip'\] for env 'cartpole'; allowed"):
        envs.make("cartpole", frameskip=3)
    with pytest.raises(ValueError, match="episode_length must be a positive integer"):
        envs.make("cartpole", episode_length=0)
    with pytest.raises(ValueError, match="unknown backend 'warp'"):
        envs.make("cartpole", backend="warp")


def test_action_is_mapped_onto_ctrlrange():
    from envs.base import ctrl_from_action

    env = envs.make("pendulum").unwrapped
    np.testing.assert_allclose(ctrl_from_action(env.mj_model, jnp.array([-1.0])), [-1.0])
    np.testing.assert_allclose(ctrl_from_action(env.mj_model, jnp.array([3.0])), [1.0])  # clipped
