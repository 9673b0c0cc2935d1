"""The code examples of the README and docs/ run as written."""

import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _python_block(path, marker):
    """The first ```python block of ``path`` (relative to the repository) that contains ``marker``."""
    text = open(os.path.join(ROOT, path)).read()
    return next(b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if marker in b)


@pytest.mark.optimized
def test_embedding_example_runs_and_learns():
    block = _python_block("README.md", "make_learner")
    namespace = {}
    exec(compile(block, "README.md:embedding", "exec"), namespace)
    rewards = namespace["mean_reward"]
    # The point starts uniformly in [-1, 1] (mean reward -0.5); a trained policy walks it to 0.
    assert float(rewards[-1]) > float(rewards[0]) + 0.2


def test_readme_commands_match_ci():
    text = open(os.path.join(ROOT, "README.md")).read()
    ci = open(os.path.join(ROOT, ".ci", "run")).read()
    assert "python -m pytest -q" in text and "python -m pytest -q" in ci
    assert 'pip install -e ".[cpu,dev]"' in text and 'pip install -q -e ".[cpu,dev]"' in ci
    assert "python -m venv" in ci and 'rm -rf "$venv"' in ci  # a fresh environment, as a newcomer's


@pytest.mark.optimized
def test_vmapped_sweep_example_runs():
    block = _python_block(os.path.join("docs", "embedding.md"), "batch_axes(sweep)")
    namespace = {}
    exec(compile(block, "docs/embedding.md:sweep", "exec"), namespace)
    import numpy as np

    returns = np.asarray(namespace["metrics"]["episode_return"])
    assert returns.shape == (3, 50)
    assert np.all(np.isfinite(returns))
    # every learning rate learns something on cartpole (a random policy balances ~20 steps)
    assert np.all(returns[:, -5:].max(axis=1) > 60)


@pytest.mark.optimized
def test_training_example_runs(tmp_path):
    # the README's example as written, at a tenth of its length (its 200k steps are the quick start's)
    block = _python_block("README.md", "rl_jax.train(")
    assert "num_timesteps=200_000" in block and 'out="runs/cartpole"' in block
    block = block.replace("num_timesteps=200_000", "num_timesteps=20_000")
    namespace = {}
    exec(compile(block, "README.md:training", "exec"), namespace)
    summary = namespace["summary"]
    assert summary["env_steps"] == 18_432 and summary["algo"] == "ppo"  # 9 iterations of 2,048
    assert summary["eval_return_mean"] > 30  # a random policy balances about 20 steps
    assert (tmp_path / "runs" / "cartpole" / "summary.json").exists()  # relative to the working folder
