"""Operating a run: exact resume, SIGINT/SIGKILL, the NaN guard, eval, render, policy export.

The CLI runs here are subprocesses sharing one JAX persistent compilation cache, so only the
first compiles; the others load its executables.
"""

import dataclasses
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rl_jax import checkpoint, cli, export, ppo, run, saved
from rl_jax.plan import TrainRequest, plan_run

# 600 iterations of a tiny PPO on cartpole: 25 chunks of 24 iterations, a checkpoint at the end
# of the first chunk past every 50 iterations (72, 144, ...), about 3 s of training.
ITERATIONS, PER_ITERATION = 600, 32
TINY = ["--env", "cartpole", "--set", "num_envs=4", "--set", "rollout_length=8", "--set", "num_epochs=1",
        "--set", "num_minibatches=2", "--set", "policy_hidden=(8,)", "--set", "value_hidden=(8,)",
        "--checkpoint-every", "50", "--eval-episodes", "2", "--no-progress"]
TINY_STEPS = str(ITERATIONS * PER_ITERATION)


@pytest.fixture(scope="module")
def cli_env(tmp_path_factory):
    env = dict(os.environ)
    env.update(JAX_COMPILATION_CACHE_DIR=str(tmp_path_factory.mktemp("jax_cache")),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    return env


def _cmd(*args):
    return [sys.executable, "-m", "rl_jax", *args]


def _run(cli_env, *args):
    return subprocess.run(_cmd(*args), capture_output=True, text=True, timeout=300, env=cli_env)


@pytest.fixture(scope="module")
def ref_run(cli_env, tmp_path_factory):
    """An uninterrupted run of the tiny config: the reference every interrupted run must equal."""
    out = tmp_path_factory.mktemp("ops") / "ref"
    r = _run(cli_env, "train", *TINY, "--num-timesteps", TINY_STEPS, "--out", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def _steps(run_dir):
    d = run_dir / "checkpoints"
    return sorted(int(n) for n in os.listdir(d) if n.isdigit()) if d.is_dir() else []


def _wait_for_checkpoint(proc, run_dir, after: int, timeout=240.0) -> int:
    t0 = time.time()
    while time.time() - t0 < timeout:
        steps = [s for s in _steps(run_dir) if s > after]
        if steps:
            return steps[-1]
        assert proc.poll() is None, f"the run ended before writing a checkpoint: {proc.communicate()}"
        time.sleep(0.02)
    raise AssertionError("no checkpoint appeared")


def _saved_state(run_dir, step):
    """The train state of a checkpoint as saved: {leaf name: array}, read without a template."""
    import orbax.checkpoint as ocp

    with ocp.CheckpointManager(os.path.abspath(run_dir / "checkpoints"), item_names=("state",)) as m:
        return m.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))["state"]


def _assert_same_state(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)


def test_sigint_then_sigkill_then_resume_ends_as_the_uninterrupted_run(ref_run, cli_env, tmp_path):
    out = tmp_path / "interrupted"
    # 1. Ctrl-C after the first checkpoint: a checkpoint of the iteration reached, a message, exit 130.
    proc = subprocess.Popen(_cmd("train", *TINY, "--num-timesteps", TINY_STEPS, "--out", str(out)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cli_env)
    first = _wait_for_checkpoint(proc, out, 0)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-3000:]
    stopped_at = _steps(out)[-1]
    assert first < stopped_at < ITERATIONS
    assert f"SIGINT: stopped at iteration {stopped_at} of {ITERATIONS}; checkpoint of iteration {stopped_at}" in stderr
    assert f"rl-jax train --resume {out}" in stderr and "Traceback" not in stderr
    assert not (out / "summary.json").exists()

    # 2. Resumed, then killed with SIGKILL once it has written a checkpoint of its own.
    proc = subprocess.Popen(_cmd("train", "--resume", str(out), "--no-progress"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cli_env)
    killed_after = _wait_for_checkpoint(proc, out, stopped_at)
    proc.send_signal(signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL, (stdout, stderr[-3000:])
    assert f"resuming from {out / 'checkpoints' / str(stopped_at)}: iteration {stopped_at}" in stdout
    assert not (out / "summary.json").exists()  # killed mid-way
    assert _steps(out)[-1] >= killed_after

    # 3. Resumed from what the kill left, to the end: every parameter, optimizer moment, normaliser
    # statistic, env state, key and counter equals the uninterrupted run's, bit for bit.
    r = _run(cli_env, "train", "--resume", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    assert _steps(out)[-1] == ITERATIONS
    _assert_same_state(_saved_state(out, ITERATIONS), _saved_state(ref_run, ITERATIONS))
    # the logs too: rows written after the last checkpoint by the killed run were replaced
    assert (out / "metrics.jsonl").read_text() == (ref_run / "metrics.jsonl").read_text()
    s, ref = json.loads((out / "summary.json").read_text()), json.loads((ref_run / "summary.json").read_text())
    assert s["env_steps"] == ref["env_steps"] == ITERATIONS * PER_ITERATION
    assert s["eval_return_mean"] == ref["eval_return_mean"] and s["resumed_from_iteration"] > stopped_at


def test_nan_guard_stops_and_keeps_the_last_good_checkpoint(ref_run, cli_env, tmp_path):
    run = tmp_path / "diverges"
    shutil.copytree(ref_run, run)
    before = _saved_state(run, ITERATIONS)
    # rewards × 1e30 overflow the value loss (float32) in the first resumed iteration
    r = _run(cli_env, "train", "--resume", str(run), "--num-timesteps", str(2 * ITERATIONS * PER_ITERATION),
             "--set", "reward_scale=1e30")
    assert r.returncode == 3, r.stderr[-3000:]
    assert "note: reward_scale changes from 1.0 to 1e+30 at iteration 600" in r.stdout
    # the loss overflows to inf, and so does the gradient norm; clipping by that norm then keeps
    # the parameters finite, so those are not named
    assert (f"stopped: non-finite loss and gradient at iteration {ITERATIONS + 1} "
            f"(env steps 19,201-19,232); training stopped; the last good checkpoint, iteration {ITERATIONS}, "
            f"is intact in {run / 'checkpoints'}") in r.stderr
    assert "Traceback" not in r.stderr
    assert _steps(run)[-1] == ITERATIONS
    _assert_same_state(_saved_state(run, ITERATIONS), before)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == ITERATIONS + 1 and rows[-1]["nonfinite_loss"] == 1.0
    assert all(r["nonfinite_loss"] == r["nonfinite_grad"] == r["nonfinite_params"] == 0.0 for r in rows[:-1])


def test_eval_of_the_saved_policy_reproduces_the_training_evaluation(ref_run, cli_env, tmp_path):
    summary = json.loads((ref_run / "summary.json").read_text())
    out = tmp_path / "eval.json"
    r = _run(cli_env, "eval", "--run", str(ref_run), "--json", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["episodes"] == summary["eval_episodes"] == 2
    for k in ("eval_return_mean", "eval_return_std", "eval_return_min", "eval_return_max", "eval_length_mean"):
        assert result[k] == summary[k], k
    assert f"evaluation (2 episodes, deterministic policy): return {summary['eval_return_mean']:.1f}" in r.stdout


def test_render_writes_videos_with_frames_of_the_right_size(ref_run, tmp_path):
    import imageio_ffmpeg
    from PIL import Image

    from rl_jax import render

    gif = saved.render_run(str(ref_run), str(tmp_path / "v.gif"), width=64, height=48, max_steps=6)
    steps = gif["steps"]
    assert 1 <= steps <= 6 and gif["frames"] == steps + 1  # the reset state, then one frame per step
    with Image.open(tmp_path / "v.gif") as im:
        assert im.size == (64, 48) and im.n_frames == steps + 1
        frames = []
        for i in range(im.n_frames):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB"), dtype=np.float32))
    assert all(f.std() > 1.0 for f in frames)  # something is drawn
    assert any(np.abs(frames[0] - f).max() > 0 for f in frames[1:])  # and it moves

    # the same frames as H.264 and as a still (one episode rendered, three files written)
    images = gif["images"]
    assert images.shape == (steps + 1, 48, 64, 3) and images.dtype == np.uint8
    render.write(str(tmp_path / "v.mp4"), images, gif["fps"])
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "v.mp4"))
    meta = next(reader)
    decoded = list(reader)
    assert meta["size"] == (64, 48) and len(decoded) == steps + 1 and len(decoded[0]) == 64 * 48 * 3
    assert render.write(str(tmp_path / "f.png"), images, gif["fps"])["frames"] == 1
    with Image.open(tmp_path / "f.png") as im:
        assert im.size == (64, 48)
    assert not list(tmp_path.glob("*partial*"))


def test_exported_policy_is_the_trainers_deterministic_policy(small_trainer, small_init, small_run, small_hp):
    from tests.conftest import SMALL_CONFIG

    state = small_init(jax.random.key(3), small_hp)
    state, _ = small_run(state, small_hp)  # normaliser statistics that are not the identity
    assert float(state.learner.obs_stats.count) > 1
    policy = export.make_policy("ppo", SMALL_CONFIG, small_trainer.env.action_size)
    params = export.policy_tree(small_trainer.policy_params(state))
    obs = jax.random.normal(jax.random.key(4), (32, small_trainer.env.observation_size)) * 3.0
    np.testing.assert_array_equal(np.asarray(jax.jit(policy)(params, obs)),
                                  np.asarray(jax.jit(small_trainer.mode)(state, obs)))


def _leaves(tree):
    return [np.asarray(jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x)
            for x in jax.tree_util.tree_leaves(tree)]


def _resume_is_exact(trainer, init, run, hp, tmp_path, chunks=3):
    """``chunks`` chunks straight through == the same with a save and a restore between chunks."""
    state = init(jax.random.key(0), hp)
    straight = state
    for _ in range(chunks):
        straight, _ = run(straight, hp)
    resumed = state
    with checkpoint.RunCheckpoints(str(tmp_path / "ckpt"), max_to_keep=2) as ckpts:
        for i in range(chunks):
            resumed, _ = run(resumed, hp)
            ckpts.save(i + 1, resumed, export.policy_tree(trainer.policy_params(resumed)), {"algo": "test"})
            like = jax.eval_shape(trainer.init, jax.random.key(0), hp)
            resumed = ckpts.restore_state(i + 1, like)
        assert ckpts.steps() == [chunks - 1, chunks]  # the last 2 are kept
    a, b = _leaves(straight), _leaves(resumed)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    return straight


def test_exact_resume_ppo(small_trainer, small_init, small_run, small_hp, tmp_path):
    _resume_is_exact(small_trainer, small_init, small_run, small_hp, tmp_path)


def test_exact_resume_sac_with_its_replay_buffer(small_sac, tmp_path):
    # 3 chunks of 3 iterations × 8 env steps into a 64-slot buffer: it wraps around, and updates
    # start once the 16 warm-up transitions are in
    trainer, hp, init, run = small_sac
    final = _resume_is_exact(trainer, init, run, hp, tmp_path)
    assert int(final.learner.num_updates) > 0 and int(final.replay.size) == 64
    assert int(final.env_steps) == 72 and int(final.replay.position) == 8
    # the SAC export is the trainer's deterministic policy too
    policy = export.make_policy("sac", trainer.config, trainer.env.action_size)
    obs = jax.random.normal(jax.random.key(1), (16, trainer.env.observation_size))
    np.testing.assert_array_equal(np.asarray(jax.jit(policy)(export.policy_tree(trainer.policy_params(final)), obs)),
                                  np.asarray(jax.jit(trainer.mode)(final, obs)))


def test_python_api_refuses_bad_hyperparameters_before_compiling(small_trainer, small_hp):
    with pytest.raises(ValueError, match=r"ppo hyperparameter learning_rate must be > 0, got -1.0"):
        small_trainer.init(jax.random.key(0), small_hp.replace(learning_rate=jnp.float32(-1.0)))
    with pytest.raises(ValueError, match=r"ppo config: num_minibatches \(3\) must divide the batch"):
        ppo.make_trainer(small_trainer.env.env, dataclasses.replace(small_trainer.config, num_minibatches=3))


def test_nan_flags_name_the_first_bad_iteration(small_trainer, small_init, small_run, small_hp):
    state = small_init(jax.random.key(0), small_hp)
    _, metrics = small_run(state, small_hp)
    assert run.first_nonfinite(jax.device_get(metrics)) is None
    leaves, treedef = jax.tree_util.tree_flatten(state.learner.params["value"])
    leaves[0] = leaves[0].at[0].set(jnp.nan)  # one NaN in one value-network weight
    params = dict(state.learner.params, value=jax.tree_util.tree_unflatten(treedef, leaves))
    bad = state.replace(learner=state.learner.replace(params=params))
    _, metrics = small_run(bad, small_hp)
    metrics = jax.device_get(metrics)
    assert metrics["nonfinite_params"].tolist() == [1.0, 1.0]
    assert metrics["nonfinite_loss"][0] == 1.0  # a NaN value function makes the value loss NaN
    index, what = run.first_nonfinite(metrics)
    assert index == 0 and what[0] == "loss" and "parameters" in what


# Each bad request gets exit code 2, a message naming the field, the value and what is allowed,
# and no traceback, before anything is compiled. ("REF" is the reference run's folder.)
BAD_OPERATIONS = [
    (["train", "--resume", "REF", "--algo", "sac"],
     "the checkpoint is of a ppo run on 'cartpole' (preset quick, seed 0); --algo sac does not match it"),
    (["train", "--resume", "REF", "--env", "pendulum"], "--env pendulum does not match it"),
    (["train", "--resume", "REF", "--seed", "3"], "--seed 3 does not match it"),
    (["train", "--resume", "REF", "--preset", "classic"], "--preset classic does not match it"),
    (["train", "--resume", "REF", "--set", "num_envs=2"],
     "--set num_envs=2 would change the checkpoint's num_envs=4; a resumed run keeps its static config"),
    (["train", "--resume", "REF", "--set", "env.episode_length=10"],
     "env options {'episode_length': 10} differ from the checkpoint's {}; a resumed run keeps its task"),
    (["train", "--resume", "REF"], "the checkpoint is at iteration 600 (19,200 env steps) and --num-timesteps "
                                   "19,200 asks for 600 iterations in all: nothing left to run"),
    (["train", "--resume", "REF", "--set", "gamma=2.0"], "ppo hyperparameter gamma must be in [0, 1], got 2.0"),
    (["train", "--resume", "NOWHERE"], "--resume NOWHERE: no checkpoint there"),
    (["train", "--out", "REF", "--num-timesteps", "5000"],
     "already holds the checkpoints of a run (REF/checkpoints); continue it with --resume REF, or pass --overwrite"),
    (["train", "--set", "gae_lambda=-0.1"], "ppo hyperparameter gae_lambda must be in [0, 1], got -0.1"),
    (["train", "--algo", "sac", "--env", "pendulum", "--set", "buffer_capacity=2000000000"],
     "replay buffer: capacity 2,000,000,000 needs 74.5 GiB (40 B per transition), more than 80% of the"),
    (["train", "--checkpoint-every", "0"], "--checkpoint-every must be an integer >= 1, got 0"),
    (["train", "--keep-checkpoints", "0"], "--keep-checkpoints must be an integer >= 1, got 0"),
    (["train", "--seed", "-1"], "--seed must be an integer in [0, 4294967296), got -1"),
    (["train", "--eval-episodes", "0"], "--eval-episodes must be an integer >= 1, got 0"),
    (["eval", "--run", "NOWHERE"], "'NOWHERE' is not a run directory: it has no config.json"),
    (["eval", "--run", "REF", "--episodes", "0"], "--episodes must be an integer >= 1, got 0"),
    (["eval", "--run", "REF", "--step", "5"], "has no checkpoint at iteration 5; it has [504, 576, 600]"),
    (["render", "--run", "REF", "--out", "v.avi"], "--out 'v.avi': unknown format '.avi'; allowed: ['.mp4', '.gif', '.png']"),
    (["render", "--run", "REF", "--out", "v.gif", "--width", "8"], "--width must be an integer in [16, 4097), got 8"),
    (["render", "--run", "REF", "--out", "v.mp4", "--width", "101"], "--width and --height must be even for .mp4"),
    (["render", "--run", "REF", "--out", "v.gif", "--fps", "0"], "--fps must be a number in (0, 240], got 0.0"),
    (["render", "--run", "REF", "--out", "v.gif", "--camera", "nope", "--max-steps", "1"],
     "camera 'nope' is not in the model; its cameras: []"),
]


@pytest.mark.parametrize("argv, message", BAD_OPERATIONS, ids=[" ".join(a[:4]) for a, _ in BAD_OPERATIONS])
def test_bad_operations_are_refused_with_a_clear_message(argv, message, ref_run, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = cli.main([str(ref_run) if a == "REF" else a for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert message.replace("REF", str(ref_run)) in err
    assert "Traceback" not in err


def test_resume_may_change_how_the_program_computes_but_not_what(ref_run, tmp_path):
    # physics_state (and SAC's update_gate) change the compiled program, not its shapes or
    # results: a run started on one machine may be resumed with another setting
    plan = plan_run(TrainRequest(resume=str(ref_run), num_timesteps=2 * int(TINY_STEPS),
                                 overrides={"physics_state": "live"}, out=str(tmp_path)))
    assert plan.config.physics_state == "live" and plan.start_iteration > 0
    with pytest.raises(cli.UserError, match="only physics_state, update_gate and hyperparameters may change"):
        plan_run(TrainRequest(resume=str(ref_run), num_timesteps=2 * int(TINY_STEPS), overrides={"num_epochs": 2},
                              out=str(tmp_path)))


def test_a_resumed_run_keeps_its_physics_backend_and_refuses_another(ref_run, tmp_path, monkeypatch):
    """A resumed run steps the physics its checkpoint was trained on, whatever the task's entry
    now names; a --backend that would step another (by the rule a new run follows, the entry
    included) is refused, before anything compiles."""
    from rl_jax import presets

    more = 2 * int(TINY_STEPS)
    saved_backend = json.loads((ref_run / "config.json").read_text())["backend"]
    other = "mjx" if saved_backend == "native" else "native"
    with pytest.raises(cli.UserError, match=f"trained on the {saved_backend} physics backend; --backend {other} "
                                            f"would be {other}"):
        plan_run(TrainRequest(resume=str(ref_run), num_timesteps=more, backend=other, out=str(tmp_path)))
    entry = dataclasses.replace(presets.task_preset("ppo", "quick", "cartpole"), backend=other)
    monkeypatch.setitem(presets.TASKS, "cartpole", {"ppo": {"quick": entry}})
    assert plan_run(TrainRequest(resume=str(ref_run), num_timesteps=more, out=str(tmp_path))).backend == saved_backend
    with pytest.raises(cli.UserError, match=f"--backend auto would be {other}"):
        plan_run(TrainRequest(resume=str(ref_run), num_timesteps=more, backend="auto", out=str(tmp_path)))


def _damage(step_dir):
    """Overwrites every data file of a checkpoint's train state, as a disk fault or a stray write might."""
    files = [p for p in (step_dir / "state").rglob("*") if p.is_file() and p.parent.name == "d"]
    assert files
    for p in files:
        p.write_bytes(b"\0" * 64)


def test_resume_skips_a_damaged_checkpoint_and_ends_as_the_uninterrupted_run(ref_run, cli_env, tmp_path):
    run = tmp_path / "damaged"
    shutil.copytree(ref_run, run)
    steps = _steps(run)  # [504, 576, 600]
    for name in ("summary.json", "policy"):  # as if the run had been stopped after its last checkpoint
        shutil.rmtree(run / name) if (run / name).is_dir() else (run / name).unlink()
    _damage(run / "checkpoints" / str(steps[-1]))
    (run / "checkpoints" / str(steps[-2]) / "meta" / "metadata").write_text("{not json")
    r = _run(cli_env, "train", "--resume", str(run))
    assert r.returncode == 0, r.stderr[-3000:]
    for step in steps[-2:]:
        assert f"note: checkpoint {run / 'checkpoints' / str(step)} is damaged and was skipped (" in r.stdout
    assert f"resuming from {run / 'checkpoints' / str(steps[0])}: iteration {steps[0]}" in r.stdout
    assert "Traceback" not in r.stderr
    # the damaged files are kept aside, and the iterations they held are trained again, exactly
    assert sorted(os.listdir(run / "damaged_checkpoints")) == sorted(str(s) for s in steps[-2:])
    _assert_same_state(_saved_state(run, ITERATIONS), _saved_state(ref_run, ITERATIONS))
    assert json.loads((run / "summary.json").read_text())["eval_return_mean"] == \
        json.loads((ref_run / "summary.json").read_text())["eval_return_mean"]


def test_resume_with_no_intact_checkpoint_says_so_in_one_line(ref_run, tmp_path, capsys):
    run = tmp_path / "all_damaged"
    shutil.copytree(ref_run, run)
    for step in _steps(run):
        _damage(run / "checkpoints" / str(step))
    assert cli.main(["train", "--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"--resume {run}: no intact checkpoint in {run / 'checkpoints'}: checkpoint" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_late_reads_of_a_damaged_checkpoint_print_nothing_and_other_errors_still_do(monkeypatch, capsys, caplog):
    """A damaged checkpoint's other reads may finish after orbax closed its event loop; Python
    reports each through the unraisable hook, and asyncio logs the reads whose errors nobody
    collected. Those are quietened, and only those."""
    monkeypatch.setattr(sys, "unraisablehook", sys.__unraisablehook__)
    checkpoint.quiet_aborted_reads()
    hook = sys.unraisablehook
    assert hook is not sys.__unraisablehook__
    checkpoint.quiet_aborted_reads()  # a second damaged checkpoint does not wrap the hook again
    assert sys.unraisablehook is hook

    class RaisesWhenCollected:  # Python hands an error raised in __del__ to the unraisable hook
        def __init__(self, error):
            self.error = error

        def __del__(self):
            raise self.error

    RaisesWhenCollected(RuntimeError("Event loop is closed"))
    assert capsys.readouterr().err == ""
    RaisesWhenCollected(ValueError("another error"))
    assert "ValueError: another error" in capsys.readouterr().err
    # asyncio's log of a read task whose error nobody collected is dropped; its other errors are kept
    log = logging.getLogger("asyncio")
    with caplog.at_level(logging.ERROR, logger="asyncio"):
        log.error("Task exception was never retrieved\nfuture: <Task finished name='Task-50'>")
        log.error("Future exception was never retrieved\nfuture: <Future finished>")
        log.error("Exception in callback something()")
    assert [r.getMessage() for r in caplog.records] == ["Exception in callback something()"]


def test_damaged_run_files_are_named_in_one_line(ref_run, tmp_path, capsys):
    run = tmp_path / "bad_config"
    shutil.copytree(ref_run, run)
    (run / "config.json").write_text('{"algo": "ppo", ')
    assert cli.main(["eval", "--run", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"error: {run / 'config.json'} cannot be read as a run's config" in err and "Traceback" not in err
    shutil.copy(ref_run / "config.json", run / "config.json")
    for p in (run / "policy").rglob("*"):
        if p.is_file() and p.parent.name == "d":
            p.write_bytes(b"\0" * 64)
    assert cli.main(["eval", "--run", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"{run / 'policy'} cannot be read, the policy there is damaged" in err and "Traceback" not in err
    # a result that cannot be written names the file, after the evaluation it could not save
    assert cli.main(["eval", "--run", str(ref_run), "--json", str(tmp_path / "no" / "such" / "eval.json")]) == 1
    err = capsys.readouterr().err
    assert f"error: cannot read or write {tmp_path / 'no' / 'such' / 'eval.json'}: No such file or directory" in err


@pytest.mark.parametrize("where", ["file", "unwritable", "resume_unwritable"])
def test_output_folders_are_checked_before_compiling(where, ref_run, tmp_path, capsys):
    # /proc takes no new files, for root too (whose permission bits a chmod cannot take away)
    argv = {"file": ["--out", str(tmp_path / "a_file")], "unwritable": ["--out", "/proc/rl_jax_run"],
            "resume_unwritable": ["--resume", str(ref_run), "--num-timesteps", str(2 * int(TINY_STEPS)),
                                  "--out", "/proc/rl_jax_run"]}[where]
    (tmp_path / "a_file").write_text("")
    assert cli.main(["train", *(TINY if where != "resume_unwritable" else ["--no-progress"]), *argv]) == 2
    err = capsys.readouterr().err
    message = ("is a file, not a folder" if where == "file"
               else "--out /proc/rl_jax_run: cannot write in /proc (read-only or no permission)")
    assert message in err and "Traceback" not in err
    assert (tmp_path / "a_file").read_text() == ""


SIGNAL_CHILD = """
import sys, time
import jax
from rl_jax import cli, distributed
real = distributed.Sharded.__init__
def slow(self, *a, **k):  # compiling: the parent's signal arrives in here
    print("compiling", flush=True)
    time.sleep(30)
    real(self, *a, **k)
distributed.Sharded.__init__ = slow
sys.argv = ["rl-jax"] + sys.argv[1:]
cli.run_main()
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_compiling_ends_with_130_and_a_message(sig, cli_env, tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", SIGNAL_CHILD, "train", *TINY, "--num-timesteps", TINY_STEPS,
                             "--out", str(tmp_path / "run")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=cli_env)
    line = ""
    while "compiling" not in line:
        line = proc.stdout.readline()
        assert line or proc.poll() is None, proc.communicate()
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    name = signal.Signals(sig).name
    assert proc.returncode == 130, (proc.returncode, stderr[-3000:])
    assert f"stopped: {name} before training began: nothing was trained and no checkpoint written" in stderr
    assert "Traceback" not in stderr
    assert not (tmp_path / "run" / "checkpoints").exists()
