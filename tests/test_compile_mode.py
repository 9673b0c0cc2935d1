"""The suite's compile mode (tests/conftest.py): fast by default, the default XLA pipeline for
tests marked ``optimized``, in this process and in the subprocesses a test starts."""

import os
import subprocess
import sys

import jax
import pytest

from tests.conftest import FAST_COMPILE_ENV, FAST_COMPILE_FLAG, fast_compile_on

CHILD = "import jax; from jax._src import compiler; print(compiler._DISABLE_MOST_OPTIMIZATIONS.value)"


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
