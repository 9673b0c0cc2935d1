"""The training CLI as a user runs it: outputs, exact step count, and clear errors."""

import json
import os
import subprocess
import sys

import pytest

from rl_jax import cli


def _run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "rl_jax", *args], capture_output=True, text=True, timeout=600, **kw)


def test_train_writes_every_output(tmp_path):
    out = tmp_path / "run"
    r = _run("train", "--env", "pendulum", "--preset", "quick", "--num-timesteps", "5000",
             "--set", "num_envs=8", "--set", "rollout_length=16", "--set", "policy_hidden=(16,16)",
             "--set", "env.episode_length=50", "--eval-episodes", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    # 5000 // (8 × 16) = 39 iterations = 4992 steps, stated up front and in the summary
    assert "4,992 env steps = 39 iterations × 128 (asked for 5,000)" in r.stdout
    assert "evaluation (3 episodes, deterministic policy)" in r.stdout
    for name in ("metrics.jsonl", "metrics.csv", "curve.png", "config.json", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    assert os.listdir(out / "tb") and os.listdir(out / "policy")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env_steps"] == 4992 and summary["iterations"] == 39
    rows = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 39 and rows[-1]["env_steps"] == 4992
    config = json.loads((out / "config.json").read_text())
    assert config["config"]["num_envs"] == 8 and config["config"]["policy_hidden"] == [16, 16]
    assert config["env_overrides"] == {"episode_length": 50}
    # the saved policy loads back and matches the trained one's structure
    from rl_jax import checkpoint
    import jax
    restored = checkpoint.load(str(out / "policy"), jax.tree_util.tree_map(lambda x: x, _policy_like(config)))
    assert restored["params"]["policy"]["params"]["log_std"].shape == (1,)


def _policy_like(config):
    import envs
    import jax
    from rl_jax import ppo
    cfg = ppo.PPOConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in config["config"].items()})
    learner = ppo.make_learner(cfg, envs.make("pendulum").observation_size, 1)
    s = learner.init(jax.random.key(0), ppo.PPOHyperparams())
    return {"params": s.params, "obs_stats": s.obs_stats}


@pytest.mark.parametrize("args, message", [
    (["--env", "nope"], "unknown env 'nope'"),
    (["--algo", "dqn"], "unknown --algo 'dqn'; allowed: ['ppo', 'sac']"),
    (["--preset", "huge"], "unknown preset 'huge' for ppo; allowed: ['classic', 'parallel', 'quick']"),
    (["--set", "lr=0.1"], "unknown --set key 'lr'; allowed:"),
    (["--set", "num_minibatches=3"], "num_minibatches (3) must divide the batch"),
    (["--set", "learning_rate=-1"], "learning_rate must be > 0"),
    (["--set", "gamma=1.5"], "gamma must be in [0, 1]"),
    (["--set", "num_envs=0"], "num_envs must be a positive integer"),
    (["--set", "num_envs=2.5"], "--set num_envs: expected an integer"),
    (["--set", "objective=trpo"], "objective must be one of"),
    (["--set", "env.frameskip=2"], "unknown option(s) ['frameskip'] for env 'cartpole'"),
    (["--num-timesteps", "100"], "--num-timesteps 100 is less than one iteration of ppo (2048 env steps"),
    (["--algo", "sac", "--set", "buffer_capacity=0"], "buffer_capacity must be a positive integer"),
    (["--algo", "sac", "--set", "buffer_capacity=3000000000"], "replay buffer: capacity must be below 2**31"),
    (["--algo", "sac", "--set", "tau=2.0"], "tau must be in (0, 1]"),
    (["--algo", "sac", "--set", "rollout_length=5"], "unknown --set key 'rollout_length'"),
    (["--set", "noequals"], "--set expects key=value"),
])
def test_bad_input_gives_a_clear_error_before_compiling(args, message, capsys):
    code = cli.main(["train", "--no-progress", *args])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert "Traceback" not in err
