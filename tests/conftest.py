"""Shared, session-scoped compiled functions: JAX compiles are the slow part of this suite.

Compile mode. The suite is compile-bound on a small CPU, so by default it compiles with most of
XLA's optimisations off (``jax_disable_most_optimizations``; also set in the environment, so the
subprocesses it starts inherit it). On the 2-core CPU that cut the contract, CLI and multi-device
tests' time by 14 % (benchmarks/NOTES.md, "The test suite's time"). Such programs run a little slower
and round a little differently; what the tests check does not depend on it: shapes, plumbing,
exact resume, and the agreement of two programs, which are both compiled the same way. Learning
tests are marked ``@pytest.mark.optimized`` and compile as a user's training does: a different
rounding takes unstable training elsewhere (seed 0 of the quick cartpole PPO evaluated 284
instead of 478), and a learning test must check the program users run. ``RL_JAX_TEST_OPTIMIZED=1``
compiles the whole suite the default way.
"""

import contextlib
import os

import jax
import pytest

import envs
from rl_jax import ppo, sac
from rl_jax.utils import as_float_arrays

FAST_COMPILE_FLAG = "jax_disable_most_optimizations"
FAST_COMPILE_ENV = FAST_COMPILE_FLAG.upper()


def fast_compile_on() -> bool:
    return os.environ.get("RL_JAX_TEST_OPTIMIZED", "") in ("", "0")


def pytest_configure(config):
    config.addinivalue_line("markers", "optimized: compiled with XLA's default optimisations, as a user's "
                                       "training is (learning tests); the rest of the suite compiles fast")
    if fast_compile_on():
        os.environ[FAST_COMPILE_ENV] = "1"
        jax.config.update(FAST_COMPILE_FLAG, True)


@contextlib.contextmanager
def default_compile():
    """What compiles inside this block (here or in a subprocess started here) gets XLA's default
    optimisations. The flag is read when XLA compiles, not when a function is traced, and is not
    part of jit's cache key."""
    flag, env = jax.config.values[FAST_COMPILE_FLAG], os.environ.pop(FAST_COMPILE_ENV, None)
    jax.config.update(FAST_COMPILE_FLAG, False)
    try:
        yield
    finally:
        jax.config.update(FAST_COMPILE_FLAG, flag)
        if env is not None:
            os.environ[FAST_COMPILE_ENV] = env


@pytest.fixture(autouse=True)
def _compile_mode(request):
    if request.node.get_closest_marker("optimized") is None:
        yield
    else:
        with default_compile():
            yield


# A tiny PPO on cartpole: enough to exercise every stage, fast to compile and run.
SMALL_CONFIG = ppo.PPOConfig(num_envs=8, rollout_length=16, num_epochs=2, num_minibatches=4,
                             policy_hidden=(16, 16), value_hidden=(16, 16))
SMALL_HP = ppo.PPOHyperparams(learning_rate=1e-3)


# A tiny SAC on pendulum, shared by the SAC tests and the resume tests.
SMALL_SAC_CONFIG = sac.SACConfig(num_envs=4, steps_per_iteration=2, updates_per_iteration=2, batch_size=16,
                                 buffer_capacity=64, warmup_steps=16, actor_hidden=(16, 16), critic_hidden=(16, 16))
SMALL_SAC_HP = sac.SACHyperparams(learning_rate=1e-3, alpha_learning_rate=1e-3, tau=0.1)


@pytest.fixture(scope="session")
def small_sac():
    """``(trainer, hp, jit(init), jit(run of 3 iterations))``, compiled once for the session."""
    trainer = sac.make_trainer(envs.make("pendulum"), SMALL_SAC_CONFIG)
    hp = as_float_arrays(SMALL_SAC_HP)
    return trainer, hp, jax.jit(trainer.init), jax.jit(lambda s, hp: trainer.run(s, hp, 3))


@pytest.fixture(scope="session")
def cartpole_env():
    return envs.make("cartpole")


@pytest.fixture(scope="session")
def small_trainer(cartpole_env):
    return ppo.make_trainer(cartpole_env, SMALL_CONFIG)


@pytest.fixture(scope="session")
def small_hp():
    return as_float_arrays(SMALL_HP)


@pytest.fixture(scope="session")
def small_init(small_trainer):
    return jax.jit(small_trainer.init)


@pytest.fixture(scope="session")
def small_run(small_trainer):
    """``run(state, hp)`` of 2 iterations, compiled once for the whole session."""
    return jax.jit(lambda s, hp: small_trainer.run(s, hp, 2))


# Per task and physics backend: (env with a 3-step time limit, jit(vmap(reset)),
# jit(vmap(step))), compiled once for the session: the contract, locomotion and cross-backend
# tests share them (an MJX step of a locomotion task takes 15-35 s to compile here; a native
# one about a second).
CONTRACT_EPISODE_LENGTH = 3
BACKENDS = ("mjx", "native")


@pytest.fixture(scope="session")
def compiled_env():
    cache = {}

    def get(name, backend):
        if (name, backend) not in cache:
            env = envs.make(name, backend=backend, episode_length=CONTRACT_EPISODE_LENGTH)
            cache[name, backend] = (env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step)))
        return cache[name, backend]

    return get


@pytest.fixture(scope="session")
def brax_inverted_pendulum():
    """brax's own inverted_pendulum env (MJX) and its jitted reset and step, compiled once:
    tests/test_locomotion.py (the adapter) and tests/test_envs.py (our copy of its definition)
    both compare with it."""
    from brax import envs as brax_envs

    env = brax_envs.get_environment("inverted_pendulum", backend="mjx")
    return env, jax.jit(env.reset), jax.jit(env.step)
