"""The training CLI as a user runs it: outputs, exact step count, and clear errors."""

import json
import os
import subprocess
import sys

import pytest

from rl_jax import cli


def _run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "rl_jax", *args], capture_output=True, text=True, timeout=600, **kw)


def test_sac_train_writes_the_same_outputs(tmp_path):
    out = tmp_path / "sac"
    r = _run("train", "--algo", "sac", "--env", "pendulum", "--preset", "quick", "--num-timesteps", "1500",
             "--set", "warmup_steps=1000", "--set", "actor_hidden=(16,16)", "--set", "critic_hidden=(16,16)",
             "--set", "buffer_capacity=5000", "--eval-episodes", "2", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "1,500 env steps = 375 iterations × 4" in r.stdout
    assert "evaluation (2 episodes, deterministic policy)" in r.stdout  # --no-progress hides the bar only
    assert "step/s" not in r.stdout
    assert "replay buffer: 5,000 transitions × 40 B = 195.3 KiB" in r.stdout
    for name in ("metrics.jsonl", "metrics.csv", "curve.png", "config.json", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    assert os.listdir(out / "tb") and os.listdir(out / "policy")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env_steps"] == 1500 and summary["algo"] == "sac"
    rows = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 375
    # no gradient update before the warm-up's 1000 random steps are in the buffer
    assert all(r["critic_loss"] == 0.0 for r in rows if r["replay_size"] < 1000)
    assert all(r["critic_loss"] > 0.0 for r in rows if r["replay_size"] >= 1000)


def test_train_writes_every_output(tmp_path):
    out = tmp_path / "run"
    r = _run("train", "--env", "pendulum", "--preset", "quick", "--num-timesteps", "5000",
             "--set", "num_envs=8", "--set", "rollout_length=16", "--set", "policy_hidden=(16,16)",
             "--set", "env.episode_length=50", "--eval-episodes", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    # 5000 // (8 × 16) = 39 iterations = 4992 steps, stated up front and in the summary
    assert "4,992 env steps = 39 iterations × 128 (asked for 5,000)" in r.stdout
    assert "physics native (MuJoCo" in r.stdout  # backend auto on a CPU, printed at the start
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


def test_set_parses_inf_and_none():
    assert cli.parse_set(["max_grad_norm=inf", "target_entropy=None", "policy_hidden=(8,8)", "objective=is"]) == {
        "max_grad_norm": float("inf"), "target_entropy": None, "policy_hidden": (8, 8), "objective": "is"}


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
    (["--set", "active_epochs=9"], "active_epochs must be at most num_epochs (4)"),
    (["--set", "active_epochs=1.5"], "active_epochs must be a whole number >= 1"),
    (["--set", "lr_schedule=linear", "--set", "active_epochs=2"], "active_epochs must be num_epochs (4) or unset"),
    (["--set", "env.frameskip=2"], "unknown option(s) ['frameskip'] for env 'cartpole'"),
    (["--num-timesteps", "100"], "--num-timesteps 100 is less than one iteration of ppo (2048 env steps"),
    (["--algo", "sac", "--set", "buffer_capacity=0"], "buffer_capacity must be a positive integer"),
    (["--algo", "sac", "--set", "buffer_capacity=3000000000"], "replay buffer: capacity must be below 2**31"),
    (["--algo", "sac", "--set", "tau=2.0"], "tau must be in (0, 1]"),
    (["--algo", "sac", "--set", "rollout_length=5"], "unknown --set key 'rollout_length'"),
    (["--set", "noequals"], "--set expects key=value"),
    (["--backend", "warp"], "unknown backend 'warp'; allowed: ['auto', 'mjx', 'native']"),
    (["--set", "max_grad_norm=-inf"], "max_grad_norm must be > 0"),
    (["--set", "obs_clip=0"], "obs_clip must be a number > 0 (inf: no clip), got 0"),
    (["--set", "adam_eps=inf"], "adam_eps must be a finite number > 0"),
    (["--set", "behaviour_stats=new"], "behaviour_stats must be one of ['collected', 'updated']"),
    (["--num-timesteps", "3000000000"], "env step counters are int32"),
    (["--algo", "sac", "--set", "buffer_capacity=500"], "more than buffer_capacity (500) can hold"),
])
def test_bad_input_gives_a_clear_error_before_compiling(args, message, capsys):
    code = cli.main(["train", "--no-progress", *args])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert "Traceback" not in err


def test_a_start_prints_nothing_about_mjx_optional_backends():
    r = _run("list")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Failed to import" not in r.stdout + r.stderr  # mjx's optional Warp backend, which rl_jax never uses
    assert r.stdout.startswith("tasks: ")


def test_the_python_api_refuses_unknown_fields_and_bad_values_before_compiling():
    import rl_jax

    with pytest.raises(rl_jax.UserError, match=r"unknown training field\(s\) \['lr'\]; allowed: \['algo', "):
        rl_jax.train(lr=0.1)
    with pytest.raises(rl_jax.UserError, match="--num-timesteps 100 is less than one iteration of ppo"):
        rl_jax.train(rl_jax.TrainRequest(num_timesteps=100))
    with pytest.raises(rl_jax.UserError, match="overrides must be a mapping"):
        rl_jax.train(overrides=["gamma=0.9"])
