"""Data parallelism across devices and processes (rl_jax.distributed).

This pytest process already runs JAX on one CPU device, so the scenarios run in subprocesses
(tests/distributed_scenarios.py): two with two forced host devices (the trainers, and the sweep
launcher), and two processes joined over loopback by ``jax.distributed``. Each scenario is run once per session and several tests
read what it measured.

Tolerance: a sharded program sums over the batch in another order than the one-device program
(per device, then across devices), so results agree to float32 rounding, not bit for bit. After
6 PPO iterations (24 Adam steps) the parameters agree to within 1e-5 while training moved them
by more than 1e-2; training on the wrong data (e.g. one device's half of the batch) would move
them apart by about the learning rate per step, orders of magnitude more.
"""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from rl_jax import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ATOL = 1e-5


def _env(**extra):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("XLA_FLAGS", None)
    env.update(extra)
    return env


def _two_device_scenario(name, tmp_path_factory):
    """Runs ``tests.distributed_scenarios NAME`` with two forced host devices; returns its JSON
    and the path of its output (arrays, if any, are next to it in an ``.npz``)."""
    out = str(tmp_path_factory.mktemp(name) / "res.json")
    proc = subprocess.run(
        [sys.executable, "-m", "tests.distributed_scenarios", name, out], cwd=ROOT, capture_output=True,
        text=True, timeout=600, env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"),
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    with open(out) as f:
        return json.load(f), out


@pytest.fixture(scope="module")
def two_devices(tmp_path_factory):
    res, out = _two_device_scenario("devices", tmp_path_factory)
    return res, dict(np.load(out.replace(".json", ".npz")))


@pytest.fixture(scope="module")
def sweep_two_devices(tmp_path_factory):
    """tests/test_sweep.py's tiny sweep (PPO on cartpole, 2 learning rates × 2 seeds, 4
    iterations, 2 evaluation episodes) through rl_jax.sweep.run_sweep with devices=1 and 2."""
    return _two_device_scenario("sweep", tmp_path_factory)[0]


def test_ppo_on_two_devices_equals_one_device(two_devices):
    res, _ = two_devices
    # the env batch is split (4 of the 8 envs per device), the learner is replicated (but for its per-env returns, below)
    assert res["ppo_env_sharding"] == "P('env',)" and res["ppo_env_shard_shapes"] == [[4, 2], [4, 2]]
    assert res["ppo_params_replicated"]
    assert res["ppo_param_change"] > 1e-2 and res["ppo_episodes"] > 0  # it trained, episodes ended
    assert res["ppo_param_diff"] < ATOL
    # normaliser statistics combined exactly: every observation of both devices counted once
    assert res["ppo_obs_count"] == [6 * 64, 6 * 64] and res["ppo_stats_diff"] < ATOL
    assert res["ppo_env_obs_diff"] < ATOL and res["ppo_return_diff"] < 1e-4
    # with normalize_rewards (on in this config) each env's discounted return lies on its env's
    # device, and their statistics merge to the one-device numbers: every step counted once
    assert res["ppo_return_trace_sharding"] == "P('env',)"
    assert res["ppo_return_count"] == [6 * 64, 6 * 64] and res["ppo_return_stats_diff"] < ATOL


def test_sac_on_two_devices_keeps_a_buffer_shard_per_device_and_equals_one_device(two_devices):
    res, _ = two_devices
    # buffer [capacity / num_envs, num_envs, obs] = [16, 4, 2], split along the env lanes
    assert res["sac_buffer_sharding"] == "P(None, 'env')"
    assert res["sac_buffer_shard_shapes"] == [[16, 2, 2], [16, 2, 2]]
    assert res["sac_buffer_diff"] < ATOL  # the same transitions in the same slots
    assert res["sac_updates"][0] == res["sac_updates"][1] > 0
    assert res["sac_param_change"] > 1e-2 and res["sac_param_diff"] < ATOL
    assert res["sac_critic_loss_diff"] < 1e-4


def test_checkpoint_written_on_two_devices_resumes_on_one(two_devices):
    res, _ = two_devices
    assert res["ckpt_restored_devices"] == ["cpu:0"]
    assert res["ckpt_roundtrip_diff"] == 0.0 and res["ckpt_key_equal"]  # bit for bit, RNG key included
    assert res["ckpt_resume_steps"] == [9 * 64, 9 * 64]
    assert res["ckpt_resume_diff"] < ATOL  # 3 more iterations on 1 device = on 2 devices
    assert res["ckpt_resume2_diff"] == 0.0  # and placed back on 2 devices, the same program exactly


def test_cli_run_on_two_devices_resumes_on_one(two_devices):
    res, _ = two_devices
    assert res["cli_resume"] == [3 * 64, 6 * 64, 3]
    assert res["cli_resume_devices"] == ["cpu:0"]
    assert res["cli_resume_diff"] < ATOL  # as 6 uninterrupted iterations on 2 devices


def test_sweep_across_two_devices_equals_the_same_sweep_on_one(two_devices):
    res, _ = two_devices
    assert res["sweep_runs_per_device"] == [2, 2]  # 4 runs, 2 on each device
    assert res["sweep_runs_differ"] > 1e-2  # the runs are not copies of each other
    assert res["sweep_diff"] < ATOL and res["sweep_return_diff"] < 1e-4


def test_sweep_launcher_on_two_devices_equals_one_device(sweep_two_devices):
    res = sweep_two_devices
    # one program of 4 runs in each sweep; on 2 devices every input and output of the compiled
    # run has its run axis split over both devices: 2 runs on each
    assert res["sweep_programs"] == {"1": [[4, 1]], "2": [[4, 2]]}
    assert res["sweep_program_specs"] == ["P('run',)"] and res["sweep_program_mesh_sizes"] == [2]
    assert res["sweep_runs_per_device"] == [2]
    # each device trains its own runs: no collective in the program (the native physics callback
    # of cartpole included, which a plain sharded jit gathered onto every device)
    assert res["sweep_program_collectives"] == 0
    assert res["sweep_ran"] == {"1": 4, "2": 4} and res["sweep_runs"]["1"] == res["sweep_runs"]["2"]
    assert len(res["sweep_runs"]["2"]) == 4
    # each run's folder equals the one-device run's: returns, episode counts, final/best/eval
    # returns and score within 1e-5 relative (equal here); every other metric (losses, KL, ...)
    # within rtol 1e-5 + atol 1e-6 (a 2-run and a 4-run vmapped program round differently: about
    # 1e-7, also on losses near 0); the four runs themselves differ far beyond that
    returns, metrics = res["sweep_diff"]
    assert returns < 1e-5 and metrics <= 1.0
    assert res["sweep_runs_differ"] > 100
    # the tables are complete, with the same per-seed scores
    assert res["sweep_table_1"] == res["sweep_table_2"] == [True, 2, [2, 2]]
    np.testing.assert_allclose(res["sweep_scores_2"], res["sweep_scores_1"], rtol=1e-5)
    # the device count is recorded: each run's result.json, sweep.json and the log
    assert res["sweep_result_devices"] == {"1": [1], "2": [2]}
    assert res["sweep_json_devices_1"] == 1 and res["sweep_json_devices_2"] == 2
    log = "\n".join(res["sweep_log_devices"])
    assert "runs split over 2 cpu devices" in log and "chunks of 4 (2 per device on 2 devices)" in log


def test_sweep_written_on_one_device_resumes_on_two_with_a_padded_chunk(sweep_two_devices):
    res = sweep_two_devices
    # 3 of the 4 runs left: one chunk of 4 (2 per device), padded with a copy whose result is dropped
    assert res["resume_ran_skipped"] == [3, 1] and res["resume_programs"] == [[4, 2, 3]]
    assert sorted(res["resume_devices"]) == [1, 2, 2, 2]  # the kept run, and the three redone
    returns, metrics = res["resume_diff"]  # against the uninterrupted one-device sweep
    assert returns < 1e-5 and metrics <= 1.0
    assert res["resume_table"] == [True, 2]


def test_sweep_devices_out_of_range_are_refused_before_starting(sweep_two_devices):
    errors = sweep_two_devices["sweep_errors"]
    for n in (0, 3):
        assert errors[f"spec_{n}"] == (f"sweep devices (--devices) must be an integer in [1, 2] (the cpu devices "
                                       f"this process sees), got {n}")
    rc, stderr, wrote = errors["cli"]
    assert rc == 2 and "devices (--devices) must be an integer in [1, 2]" in stderr and "got 3" in stderr
    assert not wrote  # the results folder was never created


def test_cli_refuses_a_batch_that_does_not_split_before_compiling(two_devices):
    errors = two_devices[0]["cli_errors"]
    assert "num_envs (3) must be a multiple of the number of devices (2)" in errors["num_envs"]
    assert "--devices must be an integer in [1, 2]" in errors["devices"]
    assert "buffer_capacity (1002) must be a multiple of num_envs (4)" in errors["buffer"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_processes(scenario: str, tmp_path, timeout: int = 400):
    """Runs ``scenario`` as processes 0 and 1 joined over loopback; returns their JSON results."""
    port = _free_port()
    outs = [str(tmp_path / f"p{i}.json") for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-m", "tests.distributed_scenarios", scenario, str(i), str(port), outs[i]],
                              cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for i in range(2)]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=timeout)[0])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert [p.returncode for p in procs] == [0, 0], "\n----\n".join(log[-3000:] for log in logs)
    return outs, [json.load(open(o)) for o in outs]


def test_two_processes_over_loopback_train_to_the_end_and_agree(two_devices, tmp_path):
    outs, res = _two_processes("process", tmp_path)
    assert [r["process_index"] for r in res] == [0, 1]
    assert all(r["process_count"] == 2 and r["global_devices"] == 2 and r["env_steps"] == 384 for r in res)
    # only process 0 wrote its run directory (each was given its own, to tell them apart)
    assert "policy" in res[0]["wrote"] and "metrics.jsonl" in res[0]["wrote"] and res[1]["wrote"] is None
    assert res[0]["ckpt_written"] and res[1]["ckpt_written"]  # written by 0, seen by 1 after the barrier
    params = [np.load(o.replace(".json", ".npz")) for o in outs]
    for k in params[0].files:  # replicated parameters: the same on both processes
        np.testing.assert_array_equal(params[0][k], params[1][k])
    # and the same as 2 devices of one process (same config, key and iterations)
    reference = two_devices[1]
    for k in params[0].files:
        np.testing.assert_allclose(params[0][k], reference[k], atol=ATOL)


def test_a_signal_on_one_process_stops_both_at_the_same_chunk(tmp_path):
    """Ctrl-C reaching only process 1: the processes agree after each chunk, so both stop after
    the first one, process 0 writes that checkpoint, and both report the interruption (before
    the agreement, process 1 left for the checkpoint's gather while process 0 entered the next
    chunk's all-reduce, and both waited forever)."""
    _, res = _two_processes("process_stop", tmp_path, timeout=300)
    assert res[1]["stopped"].startswith("SIGINT: stopped at iteration 1 of 6"), res
    assert res[0]["stopped"].startswith("a stop signal on another process: stopped at iteration 1 of 6"), res
    assert res[0]["exit_code"] == res[1]["exit_code"] == cli.EXIT_INTERRUPTED
    assert res[0]["checkpoint_step"] == res[1]["checkpoint_step"] == 1
    assert res[0]["checkpoints"] == ["1"]


@pytest.mark.parametrize("args, message", [
    (["--num-processes", "2"], "--num-processes/--process-id need --coordinator-address"),
    (["--coordinator-address", "127.0.0.1:1234", "--num-processes", "2"], "needs --num-processes and --process-id"),
    (["--coordinator-address", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "2"],
     "--process-id must be in [0, --num-processes)"),
])
def test_multi_host_flags_are_checked_before_starting(args, message, capsys):
    assert cli.main(["train", "--no-progress"] + args) == 2
    assert message in capsys.readouterr().err
