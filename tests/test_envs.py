"""The env contract, checked for every registered task on both physics backends (compiled
functions shared with tests/test_locomotion.py and tests/test_native.py through conftest), and
auto-reset through BatchedEnv."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rl_jax.wrappers import BatchedEnv

from tests.conftest import BACKENDS
from tests.conftest import CONTRACT_EPISODE_LENGTH as EPISODE_LENGTH

NUM_ENVS = 2
NEVER_TERMINATE = ("pendulum", "halfcheetah")


@pytest.fixture(scope="module", params=[(n, b) for n in envs.names() for b in BACKENDS], ids=lambda p: "-".join(p))
def stepped(request, compiled_env):
    """Every registered task on each backend: reset 2 envs, then step them to the time limit
    with random actions."""
    name, backend = request.param
    env, reset, step = compiled_env(name, backend)
    assert env.unwrapped.backend == backend
    s = reset(jax.random.split(jax.random.key(0), NUM_ENVS))
    states = [s]
    for k in jax.random.split(jax.random.key(1), EPISODE_LENGTH):
        a = jax.random.uniform(k, (NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0)
        s = step(s, a)
        states.append(s)
    return name, env, states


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


@pytest.fixture(scope="module", params=[(n, b) for n in AUTO_RESET_TASKS for b in BACKENDS], ids=lambda p: "-".join(p))
def rollout(request):
    name, backend = request.param
    env = envs.make(name, backend=backend, episode_length=EPISODE_LENGTH)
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
    with pytest.raises(ValueError, match=r"unknown backend 'warp'; allowed: \['auto', 'mjx', 'native'\]"):
        envs.make("cartpole", backend="warp")


def test_action_is_mapped_onto_ctrlrange():
    from envs.base import ctrl_from_action

    env = envs.make("pendulum").unwrapped
    np.testing.assert_allclose(ctrl_from_action(env.mj_model, jnp.array([-1.0])), [-1.0])
    np.testing.assert_allclose(ctrl_from_action(env.mj_model, jnp.array([3.0])), [1.0])  # clipped


def test_inverted_pendulum_is_braxs_definition(brax_inverted_pendulum):
    """Our inverted_pendulum (native physics) against brax's own env (MJX) from the same state
    with the same actions: observations to float32 tolerance, reward 1 and the same
    termination step (|θ| > 0.2), so benchmarks/ppo_vs_brax.py --backend native trains the same task."""
    b, b_reset, b_step = brax_inverted_pendulum
    ours = envs.make("inverted_pendulum", backend="native").unwrapped
    assert (ours.observation_size, ours.action_size, ours.dt) == (4, 1, pytest.approx(b.dt))
    bs = b_reset(jax.random.key(0))
    s = ours.reset(jax.random.key(0))
    s = s.replace(physics=s.physics.replace(qpos=bs.pipeline_state.qpos, qvel=bs.pipeline_state.qvel))
    o_step = jax.jit(ours.step)
    for t in range(40):
        a = jnp.array([0.8 * np.sin(t / 4.0)], jnp.float32)
        bs, s = b_step(bs, a), o_step(s, a)
        np.testing.assert_allclose(np.asarray(s.obs), np.asarray(bs.obs), rtol=1e-4, atol=1e-5)
        assert float(s.reward) == float(bs.reward) == 1.0
        assert float(s.done) == float(bs.done), t
        if float(bs.done):
            break
    assert float(bs.done) == 1.0  # the termination rule was reached and agreed on
