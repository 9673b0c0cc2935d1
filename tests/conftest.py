"""Shared, session-scoped compiled functions: JAX compiles are the slow part of this suite.

Compile mode. The suite is compile-bound on a small CPU, so by default it compiles with most of
XLA's optimisations off (``jax_disable_most_optimizations``; also set in the environment, so the
subprocesses it starts inherit it): most of a test's time is compiling, and these compile
faster (benchmarks/NOTES.md, "The test suite's time"). Such programs run slower (20 humanoid
steps: 2.4×) and round differently. The
tests that compile fast check shapes, plumbing, exact resume and the agreement of two programs
compiled the same way. Those against Gymnasium's or MuJoCo's own numbers keep their tolerances,
and passed in one run where everything compiled fast. Learning tests are marked
``@pytest.mark.optimized`` and compile as a user's training does: a different rounding takes
unstable training elsewhere (seed 0 of the quick cartpole PPO evaluated 284 instead of 478), and
a learning test must check the program users run. A marked test builds its own programs. A
session fixture it uses keeps the mode the fixture compiled in; so does everything a higher-scoped
fixture compiled or ran during its setup. ``RL_JAX_TEST_OPTIMIZED=1`` compiles the whole suite the
default way.
"""

import contextlib
import os
import shutil
import tempfile

import jax
import pytest

import envs
from rl_jax import ppo, sac
from rl_jax.utils import as_float_arrays

FAST_COMPILE_FLAG = "jax_disable_most_optimizations"
FAST_COMPILE_ENV = FAST_COMPILE_FLAG.upper()


def fast_compile_on() -> bool:
    value = os.environ.get("RL_JAX_TEST_OPTIMIZED", "").strip().lower()
    if value in ("", "0", "false", "no"):
        return True
    if value in ("1", "true", "yes"):
        return False
    raise pytest.UsageError(f"RL_JAX_TEST_OPTIMIZED must be one of 1, true, yes, 0, false, no or empty, got {value!r}")


CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"
_OWN_CACHE = []  # the cache folder this session made (and removes at its end), if any


def _share_compiled_programs(config) -> None:
    """One persistent compilation cache for the whole run: the two test processes and every
    subprocess a test starts compile many of the same programs (the shared fixtures, the CLI's
    tiny trainings), and each then compiles a program only once. The controlling process makes
    the folder before the workers start, so they inherit it; a cache folder given by the caller
    is used as it is. Programs compiled in under a second are not worth a file."""
    if CACHE_ENV not in os.environ and not hasattr(config, "workerinput"):
        os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix="rl_jax_test_compile_cache_")
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
        _OWN_CACHE.append(os.environ[CACHE_ENV])
    if CACHE_ENV in os.environ:
        jax.config.update("jax_compilation_cache_dir", os.environ[CACHE_ENV])
        jax.config.update("jax_persistent_cache_min_compile_time_secs",
                          float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")))


def pytest_unconfigure(config):
    for folder in _OWN_CACHE:
        shutil.rmtree(folder, ignore_errors=True)


def pytest_configure(config):
    _share_compiled_programs(config)
    config.addinivalue_line("markers", "optimized: compiled with XLA's default optimisations, as a user's "
                                       "training is (learning tests); the rest of the suite compiles fast")
    fast = fast_compile_on()
    if fast:
        os.environ[FAST_COMPILE_ENV] = "1"
    else:
        os.environ.pop(FAST_COMPILE_ENV, None)  # one the caller's environment set, too
    jax.config.update(FAST_COMPILE_FLAG, fast)


# Two test processes (pytest-xdist, `-n 2 --dist loadgroup` in pyproject.toml): a 2-core machine
# runs this compile-bound suite in one process at about 1.2 cores. Each process compiles its own
# session fixtures, so a file's tests stay together, and the files that share the MJX envs'
# compiled steps (15-35 s each here) share a group.
SHARED_GROUPS = {"test_envs.py": "mjx_envs", "test_locomotion.py": "mjx_envs", "test_native.py": "mjx_envs"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        item.add_marker(pytest.mark.xdist_group(SHARED_GROUPS.get(item.path.name, item.path.name)))


@contextlib.contextmanager
def default_compile():
    """What compiles inside this block (here or in a subprocess started here) gets XLA's default
    optimisations. The flag is read when XLA compiles, not when a function is traced, and is not
    part of jit's cache key: a program already compiled and cached keeps the mode it was
    compiled in. So rl_jax.sweep's program cache is set aside for the block and put back after."""
    from rl_jax import sweep

    flag, env = jax.config.values[FAST_COMPILE_FLAG], os.environ.pop(FAST_COMPILE_ENV, None)
    programs, inits = dict(sweep._PROGRAMS), dict(sweep._INITS)
    sweep.clear_program_cache()
    jax.config.update(FAST_COMPILE_FLAG, False)
    try:
        yield
    finally:
        jax.config.update(FAST_COMPILE_FLAG, flag)
        if env is not None:
            os.environ[FAST_COMPILE_ENV] = env
        sweep.clear_program_cache()
        sweep._PROGRAMS.update(programs)
        sweep._INITS.update(inits)


@pytest.fixture(autouse=True)
def _in_an_empty_folder(tmp_path, monkeypatch):
    """Every test runs in a folder of its own: a default output (``runs/...``) lands there, and
    nothing a user left in their working folder (a quick start's ``runs/``) is read."""
    monkeypatch.chdir(tmp_path)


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
