"""The suite's compile mode (tests/conftest.py): fast by default, the default XLA pipeline for
tests marked ``optimized``, in this process and in the subprocesses a test starts."""

import os
import subprocess
import sys

import jax
import pytest

from tests.conftest import FAST_COMPILE_ENV, FAST_COMPILE_FLAG, fast_compile_on

CHILD = f"import jax; print(jax.config.values[{FAST_COMPILE_FLAG!r}])"


def _child_flag() -> str:
    return subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=120,
                          check=True).stdout.strip()


def test_unmarked_tests_compile_fast_here_and_in_subprocesses():
    expected = fast_compile_on()
    assert jax.config.values[FAST_COMPILE_FLAG] is expected
    assert (os.environ.get(FAST_COMPILE_ENV) == "1") is expected
    assert _child_flag() == str(expected)


@pytest.mark.optimized
def test_optimized_tests_compile_the_default_way_here_and_in_subprocesses():
    assert jax.config.values[FAST_COMPILE_FLAG] is False
    assert FAST_COMPILE_ENV not in os.environ
    assert _child_flag() == "False"


def test_the_fast_mode_is_back_after_an_optimized_test():
    test_unmarked_tests_compile_fast_here_and_in_subprocesses()


def test_the_escape_hatch_overrides_an_inherited_fast_setting():
    """RL_JAX_TEST_OPTIMIZED=1 wins over a JAX_DISABLE_MOST_OPTIMIZATIONS=1 already in the
    environment, and a value it does not know is an error that names the allowed ones."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, RL_JAX_TEST_OPTIMIZED="1", PYTHONPATH=root)
    env[FAST_COMPILE_ENV] = "1"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", __file__, "-k", "unmarked"],
                       capture_output=True, text=True, timeout=300, cwd=root, env=env)
    assert r.returncode == 0, r.stdout[-2000:]
    env["RL_JAX_TEST_OPTIMIZED"] = "maybe"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", __file__, "-k", "unmarked"],
                       capture_output=True, text=True, timeout=300, cwd=root, env=env)
    assert r.returncode != 0 and "RL_JAX_TEST_OPTIMIZED must be one of 1, true, yes, 0, false, no" in r.stdout + r.stderr
