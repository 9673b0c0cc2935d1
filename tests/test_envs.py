"""The env contract, checked for every registered task (compiled functions shared with
tests/test_locomotion.py through conftest), and auto-reset through BatchedEnv."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rl_jax.wrappers import BatchedEnv

from tests.conftest import CONTRACT_EPISODE_LENGTH as EPISODE_LENGTH

NUM_ENVS = 2
NEVER_TERMINATE = ("pendulum", "halfcheetah")


@pytest.fixture(scope="module", params=envs.names())
def stepped(request, compiled_env):
    """Every registered task: reset 2 envs, then step them to the time limit with random actions."""
    env, reset, step = compiled_env(request.param)
    s = reset(jax.random.split(jax.random.key(0), NUM_ENVS))
    states = [s]
    for k in jax.random.split(jax.random.key(1), EPISODE_LENGTH):
        a = jax.random.uniform(k, (NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0)
        s = step(s, a)
        states.append(s)
    return request.param, env, states


def test_shapes_and_finite_values(stepped):
    name, env, states = stepped
    assert env.observation_size > 0 and env.action_size > 0
    for s in states:
        assert s.obs.shape == (NUM_ENVS, env.observation_size), name
        assert s.reward.shape == (NUM_ENVS,) and s.done.shape == (NUM_ENVS,)
        assert s.info["truncation"].shape == (NUM_ENVS,)
        assert s.obs.dtype == jnp.float32 and s.reward.dtype == jnp.float32
        for leaf in jax.tree_util.tree_leaves((s.obs, s.reward, s.done, s.metrics)):
            assert np.all(np.isfinite(np.asarray(leaf))), name


def test_truncation_exactly_at_the_episode_limit(stepped):
    name, env, states = stepped
    assert env.episode_length == EPISODE_LENGTH
    ended = np.zeros(NUM_ENVS, bool)  # envs whose episode ended earlier (not reset here)
    for t, s in enumerate(states[1:], start=1):
        done = np.asarray(s.done) > 0
        trunc = np.asarray(s.info["truncation"]) > 0
        np.testing.assert_array_equal(np.asarray(s.info["steps"]), t)
        assert np.all(trunc <= done), "a truncation must also end the episode"
        if t < EPISODE_LENGTH:
            assert not trunc.any(), f"{name}: truncated before the time limit"
        else:
            # every episode still running ends here; it is a truncation unless the task
            # terminated on this very step
            assert np.all(done[~ended]), f"{name}: ran past the time limit"
            if name in NEVER_TERMINATE:
                assert np.all(trunc), f"{name}: the time limit must be a truncation"
        ended |= done


AUTO_RESET_TASKS = ["cartpole", "pendulum"]  # the wrapper is task-independent; two cheap tasks
STEPS = 7


@pytest.fixture(scope="module", params=AUTO_RESET_TASKS)
def rollout(request):
    env = envs.make(request.param, episode_length=EPISODE_LENGTH)
    benv = BatchedEnv(env, NUM_ENVS)

    @jax.jit
    def run(key):
        k_reset, k_act = jax.random.split(key)
        s0 = benv.reset(k_reset)

        def body(s, k):
            a = jax.random.uniform(k, (NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0)
            ns = benv.step(s, a)
            out = dict(obs=ns.obs, done=ns.done, truncation=ns.info["truncation"],
                       final_obs=ns.info["final_obs"], steps=ns.info["steps"],
                       final_length=ns.info["final_length"])
            return ns, out

        _, traj = jax.lax.scan(body, s0, jax.random.split(k_act, STEPS))
        return traj

    return run(jax.random.key(0))


def test_auto_reset_keeps_the_final_observation(rollout):
    traj = rollout
    done = np.asarray(traj["done"]) > 0
    trunc = np.asarray(traj["truncation"]) > 0
    length = np.asarray(traj["final_length"])
    steps = np.asarray(traj["steps"])
    assert np.all(trunc <= done)
    assert np.all(length[trunc] == EPISODE_LENGTH)
    assert np.all(length[done] <= EPISODE_LENGTH)
    assert np.all(done[length == EPISODE_LENGTH]), "an episode went past the time limit"
    if not (done & ~trunc).any():  # no early termination: the limit is hit at steps 3 and 6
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
