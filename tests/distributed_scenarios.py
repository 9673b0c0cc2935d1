"""Scenarios of tests/test_distributed.py, run in subprocesses that set up their own devices.

The parent pytest process has already started JAX with one CPU device; these need two (forced
host devices) or a second process. Each scenario writes what it measured to a JSON file (and
arrays to an ``.npz``) for the parent test to check.

    XLA_FLAGS=--xla_force_host_platform_device_count=2 python -m tests.distributed_scenarios devices OUT
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python -m tests.distributed_scenarios sweep OUT
    python -m tests.distributed_scenarios process ID PORT OUT   # twice, ID 0 and 1
"""

import json
import os
import sys

import numpy as np

# Tiny configs on the probe env: the subject here is the layout across devices, not learning.
# PPO normalises rewards: each env's discounted return is carried in the learner state, split
# over the devices as its env is.
PPO_CONFIG = dict(num_envs=8, rollout_length=8, num_epochs=2, num_minibatches=2, policy_hidden=(16, 16),
                  value_hidden=(16, 16), normalize_rewards=True)
PPO_ITERATIONS = 3  # per compiled call
SAC_CONFIG = dict(num_envs=4, steps_per_iteration=2, updates_per_iteration=2, batch_size=16, buffer_capacity=64,
                  warmup_steps=8, actor_hidden=(16, 16), critic_hidden=(16, 16), normalize_observations=True)
SAC_ITERATIONS = 4


def _flat(tree):
    import jax

    def arr(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        return np.ravel(np.asarray(x, np.float64))

    return np.concatenate([arr(x) for x in jax.tree_util.tree_leaves(tree)])


def _max_diff(a, b):
    return float(np.max(np.abs(_flat(a) - _flat(b))))


def _ppo():
    import jax

    from rl_jax import ppo
    from rl_jax.utils import as_float_arrays
    from tests import probe_env

    trainer = ppo.make_trainer(probe_env.make(), ppo.PPOConfig(**PPO_CONFIG))
    # the key the CLI trains seed 0 with, so the two-process CLI run is comparable
    return trainer, as_float_arrays(ppo.PPOHyperparams(learning_rate=3e-3)), jax.random.fold_in(jax.random.key(0), 0)


def devices(out: str) -> None:
    import jax

    import rl_jax
    from rl_jax import distributed, plan, ppo, sac
    from rl_jax.utils import as_float_arrays
    from tests import probe_env

    assert jax.device_count() == 2, jax.devices()
    plan.make_env = lambda name, updates, *backend: probe_env.make()  # the training's path, without building MJX models
    res, arrays = {}, {}
    mesh = distributed.make_mesh()
    assert mesh.size == 2

    # --- PPO: one device (the plain jitted trainer) against two (sharded), same total batch.
    trainer, hp, key = _ppo()
    one_run = jax.jit(lambda s, h: trainer.run(s, h, PPO_ITERATIONS))
    s1 = jax.jit(trainer.init)(key, hp)
    init_params = jax.device_get(s1.learner.params)
    s1, m1 = one_run(s1, hp)
    s1, m1b = one_run(s1, hp)
    two = distributed.Sharded(trainer, mesh, hp, PPO_ITERATIONS)
    s2 = two.init(key, hp)
    res["ppo_env_sharding"] = str(s2.env_state.obs.sharding.spec)
    res["ppo_env_shard_shapes"] = [list(sh.data.shape) for sh in s2.env_state.obs.addressable_shards]
    res["ppo_params_replicated"] = bool(all(x.sharding.is_fully_replicated for x in jax.tree_util.tree_leaves(
        s2.learner.replace(return_stats=s2.learner.return_stats.stats))))
    res["ppo_return_trace_sharding"] = str(s2.learner.return_stats.trace.sharding.spec)
    s2, m2 = two.run(s2, hp)
    s2, m2b = two.run(s2, hp)
    res["ppo_param_diff"] = _max_diff(s1.learner.params, s2.learner.params)
    res["ppo_stats_diff"] = _max_diff(s1.learner.obs_stats, s2.learner.obs_stats)
    res["ppo_obs_count"] = [float(s1.learner.obs_stats.count), float(s2.learner.obs_stats.count)]
    res["ppo_return_count"] = [float(s1.learner.return_stats.stats.count), float(s2.learner.return_stats.stats.count)]
    res["ppo_return_stats_diff"] = _max_diff(s1.learner.return_stats, s2.learner.return_stats)
    res["ppo_param_change"] = _max_diff(init_params, s1.learner.params)
    res["ppo_env_obs_diff"] = _max_diff(s1.env_state.obs, s2.env_state.obs)
    res["ppo_return_diff"] = _max_diff(m1b["episode_return"], m2b["episode_return"])
    res["ppo_episodes"] = float(np.sum(m1["episodes"]) + np.sum(m1b["episodes"]))
    arrays.update({f"ppo_{i}": x for i, x in enumerate(jax.tree_util.tree_leaves(jax.device_get(s2.learner.params)))})

    # --- The CLI: 3 iterations on 2 devices with checkpoints, resumed with --devices 1 to 6.
    cli_dir = os.path.join(os.path.dirname(out), "cli_run")
    steps = PPO_ITERATIONS * PPO_CONFIG["num_envs"] * PPO_CONFIG["rollout_length"]
    a = rl_jax.train(algo="ppo", env="point", preset="quick", seed=0, num_timesteps=steps,
                     overrides=dict(PPO_CONFIG, learning_rate=3e-3), out=cli_dir, eval_episodes=1, progress=False,
                     devices=2)
    b = rl_jax.train(resume=cli_dir, num_timesteps=2 * steps, eval_episodes=1, progress=False, devices=1)
    res["cli_resume"] = [a["env_steps"], b["env_steps"], b["resumed_from_iteration"]]
    res["cli_resume_devices"] = sorted({str(d) for x in jax.tree_util.tree_leaves(b["state"]) for d in x.devices()})
    res["cli_resume_diff"] = _max_diff(b["state"].learner.params, s2.learner.params)  # = 6 iterations on 2 devices

    # --- Checkpoint written on 2 devices, resumed on 1: continues as the 2-device run does.
    path = os.path.join(os.path.dirname(out), "ckpt")
    distributed.save_state(path, s2)
    restored = distributed.restore_state(path, jax.eval_shape(trainer.init, key, hp))
    res["ckpt_restored_devices"] = sorted({str(d) for x in jax.tree_util.tree_leaves(restored) for d in x.devices()})
    res["ckpt_roundtrip_diff"] = _max_diff(distributed.gather(s2), restored)
    res["ckpt_key_equal"] = bool(np.array_equal(jax.random.key_data(restored.key), jax.random.key_data(s2.key)))
    s1r, _ = one_run(restored, hp)
    s2r, _ = two.run(two.place(restored), hp)  # and back onto 2 devices
    s2, _ = two.run(s2, hp)
    res["ckpt_resume_diff"] = _max_diff(s1r.learner.params, s2.learner.params)
    res["ckpt_resume2_diff"] = _max_diff(s2r, s2)
    res["ckpt_resume_steps"] = [int(s1r.env_steps), int(s2.env_steps)]

    # --- SAC: the replay buffer keeps one shard per device.
    sac_trainer = sac.make_trainer(probe_env.make(), sac.SACConfig(**SAC_CONFIG))
    sac_hp = as_float_arrays(sac.SACHyperparams(learning_rate=3e-3, alpha_learning_rate=3e-3, tau=0.1))
    sac_one = jax.jit(lambda s, h: sac_trainer.run(s, h, SAC_ITERATIONS))
    t1 = jax.jit(sac_trainer.init)(key, sac_hp)
    sac_init = jax.device_get(t1.learner.critic_params)
    t1, _ = sac_one(t1, sac_hp)
    t1, n1 = sac_one(t1, sac_hp)
    sac_two = distributed.Sharded(sac_trainer, mesh, sac_hp, SAC_ITERATIONS)
    t2 = sac_two.init(key, sac_hp)
    t2, _ = sac_two.run(t2, sac_hp)
    t2, n2 = sac_two.run(t2, sac_hp)
    res["sac_buffer_sharding"] = str(t2.replay.data.obs.sharding.spec)
    res["sac_buffer_shard_shapes"] = [list(sh.data.shape) for sh in t2.replay.data.obs.addressable_shards]
    # each device's lanes hold exactly the transitions of its own envs: env b writes lane b
    res["sac_buffer_diff"] = _max_diff(t1.replay.data, t2.replay.data)
    res["sac_param_diff"] = max(_max_diff(t1.learner.critic_params, t2.learner.critic_params),
                                _max_diff(t1.learner.actor_params, t2.learner.actor_params))
    res["sac_param_change"] = _max_diff(sac_init, t1.learner.critic_params)
    res["sac_updates"] = [int(t1.learner.num_updates), int(t2.learner.num_updates)]
    res["sac_critic_loss_diff"] = _max_diff(n1["critic_loss"], n2["critic_loss"])

    # --- A sweep (2 seeds × 2 learning rates) across 2 devices against the same sweep on 1.
    seeds = jax.random.split(jax.random.key(7), 4)
    sweep_hp = hp.replace(learning_rate=np.array([1e-3, 3e-3, 1e-3, 3e-3], np.float32))
    one_mesh = distributed.make_mesh(1, axis=distributed.SWEEP_AXIS)
    w1, v1 = distributed.sweep_run(trainer, 2, sweep_hp, seeds, mesh=one_mesh)
    w2, v2 = distributed.sweep_run(trainer, 2, sweep_hp, seeds)
    res["sweep_diff"] = _max_diff(w1.learner.params, w2.learner.params)
    res["sweep_return_diff"] = _max_diff(v1["episode_return"], v2["episode_return"])
    first = jax.tree_util.tree_leaves(w2.learner.params)[0]
    res["sweep_runs_per_device"] = [sh.data.shape[0] for sh in first.addressable_shards]
    res["sweep_runs_differ"] = _max_diff(*(jax.tree_util.tree_map(lambda x: x[i], w1.learner.params) for i in (0, 1)))

    # --- The CLI refuses an env batch that does not split over the devices, before compiling.
    errors = {}
    for name, kwargs in {"num_envs": dict(overrides={"num_envs": 3}), "devices": dict(devices=3),
                         "buffer": dict(algo="sac", overrides={"num_envs": 4, "buffer_capacity": 1002, "warmup_steps": 0})}.items():
        try:
            rl_jax.train(algo=kwargs.pop("algo", "ppo"), env="point", preset="quick", seed=0, num_timesteps=10_000,
                         progress=False, **kwargs)
            errors[name] = None
        except rl_jax.UserError as e:
            errors[name] = str(e)
    res["cli_errors"] = errors

    with open(out, "w") as f:
        json.dump(res, f, indent=1)
    np.savez(out.replace(".json", ".npz"), **arrays)


# The sweep launcher's scenario: tests/test_sweep.py's tiny PPO on cartpole (2 learning rates × 2
# seeds, 4 iterations in 2 compiled calls, 2 evaluation episodes), on 1 device and on 2.
SWEEP_SET = dict(num_envs=8, rollout_length=16, num_epochs=2, num_minibatches=4, policy_hidden=(16, 16),
                 value_hidden=(16, 16))
SWEEP_SPEC = dict(algo="ppo", env="cartpole", preset="quick", num_timesteps=4 * 8 * 16, seeds=[0, 1],
                  set=SWEEP_SET, grid={"learning_rate": [1e-3, 3e-3]}, segments=2, eval_episodes=2)
SWEEP_COMPARED = ("final_return", "max_return", "eval_return", "eval_return_std", "eval_length_mean", "score")


def _run_files(out_dir, sw):
    """``{(config_id, seed): (metrics.csv columns, result.json)}`` of every finished run."""
    runs = {}
    for cid in sorted(os.listdir(os.path.join(out_dir, "runs"))):
        for seed in (0, 1):
            d = sw.run_dir(out_dir, cid, seed)
            if os.path.exists(os.path.join(d, "result.json")):
                with open(os.path.join(d, "result.json")) as f:
                    runs[(cid, seed)] = (sw.load_run_metrics(d), json.load(f))
    return runs


SWEEP_RTOL, SWEEP_ATOL = 1e-5, 1e-6
SWEEP_EXACT_COLUMNS = ("env_steps", "episodes", "episode_return", "episode_length")


def _sweep_diff(a, b):
    """Two runs' differences: ``(returns, metrics)``. ``returns`` is the largest relative
    difference of the results (final, best and evaluation returns, score) and of the per-iteration
    env steps, episode counts and episode returns; ``metrics`` the largest ratio of ``|a - b|`` to
    ``SWEEP_ATOL + SWEEP_RTOL * |b|`` over every other per-iteration metric (losses, KL, ...; at
    most 1 where ``np.allclose(a, b, SWEEP_RTOL, SWEEP_ATOL)`` holds): losses near 0 (a policy
    loss of 1e-3) differ from one float32 program to another by about 1e-7 in absolute terms."""
    returns = metrics = 0.0
    for k in a[0]:
        if k == "wall_seconds":
            continue
        x, y = np.asarray(a[0][k], np.float64), np.asarray(b[0][k], np.float64)
        if not np.array_equal(np.isnan(x), np.isnan(y)):
            return float("inf"), float("inf")
        x, y = x[~np.isnan(x)], y[~np.isnan(y)]
        if k in SWEEP_EXACT_COLUMNS:
            returns = max(returns, float(np.max(np.abs(x - y) / np.maximum(np.abs(y), 1e-6), initial=0)))
        else:
            metrics = max(metrics, float(np.max(np.abs(x - y) / (SWEEP_ATOL + SWEEP_RTOL * np.abs(y)), initial=0)))
    for k in SWEEP_COMPARED:
        x, y = float(a[1][k]), float(b[1][k])
        returns = max(returns, abs(x - y) / max(abs(y), 1e-6))
    return returns, metrics


def sweep(out: str) -> None:
    """``rl_jax.sweep.run_sweep`` with devices=1 and devices=2; a resume on 2 devices of a sweep
    written on 1 (3 runs: a padded chunk); devices out of range refused."""
    import contextlib
    import io
    import shutil

    import jax

    from rl_jax import cli
    from rl_jax import sweep as sw

    assert jax.device_count() == 2, jax.devices()
    root = os.path.dirname(out)
    res = {}
    dirs = {n: os.path.join(root, f"sweep_{n}dev") for n in (1, 2)}
    results, lines = {}, {}
    for n in (1, 2):
        lines[n] = []
        results[n] = sw.run_sweep(sw.SweepSpec.from_dict(dict(SWEEP_SPEC, devices=n)), dirs[n], log=lines[n].append)
    runs = {n: _run_files(dirs[n], sw) for n in (1, 2)}
    res["sweep_programs"] = {n: [[p["chunk"], p["devices"]] for p in results[n].programs] for n in (1, 2)}
    res["sweep_ran"] = {n: len(results[n].ran) for n in (1, 2)}
    res["sweep_runs"] = {n: sorted(f"{c}/{s}" for c, s in runs[n]) for n in (1, 2)}
    res["sweep_result_devices"] = {n: sorted({r[1]["devices"] for r in runs[n].values()}) for n in (1, 2)}
    res["sweep_diff"] = np.max([_sweep_diff(runs[2][k], runs[1][k]) for k in runs[1]], axis=0).tolist()
    keys = sorted(runs[2])  # runs that differ by seed and by learning rate: not copies of one another
    res["sweep_runs_differ"] = float(min(_sweep_diff(runs[2][a], runs[2][b])[1] for a in keys for b in keys if a < b))
    for n in (1, 2):
        with open(os.path.join(dirs[n], "results.json")) as f:
            summary = json.load(f)
        with open(os.path.join(dirs[n], "sweep.json")) as f:
            res[f"sweep_json_devices_{n}"] = json.load(f)["devices"]
        res[f"sweep_table_{n}"] = [summary["complete"], len(summary["rows"]),
                                   [len(r["per_seed_score"]) for r in summary["rows"]]]
        res[f"sweep_scores_{n}"] = [r["per_seed_score"] for r in summary["rows"]]
    res["sweep_log_devices"] = [ln for ln in lines[2] if "split over" in ln or "per device" in ln]
    # the compiled 2-device program: the run axis of every input and output split over both devices
    program = next(p for p in sw._PROGRAMS.values() if p.num_devices == 2)
    shardings = jax.tree_util.tree_leaves((program.run.input_shardings, program.run.output_shardings))
    res["sweep_program_specs"] = sorted({str(x.spec) for x in shardings})
    res["sweep_program_mesh_sizes"] = sorted({len(x.device_set) for x in shardings})
    res["sweep_runs_per_device"] = list(program.sharding.shard_shape((program.chunk,)))
    hlo = program.run.as_text()
    res["sweep_program_collectives"] = sum(hlo.count(op) for op in ("all-gather", "all-reduce", "all-to-all",
                                                                     "collective-permute"))

    # Resume on 2 devices a sweep written on 1, with 3 runs left: one chunk of 4 padded with a copy.
    resumed = os.path.join(root, "sweep_resumed")
    shutil.copytree(dirs[1], resumed)
    todo = sorted(runs[1])[1:]
    for cid, seed in todo:
        os.remove(os.path.join(sw.run_dir(resumed, cid, seed), "result.json"))
        if os.path.exists(os.path.join(sw.config_dir(resumed, cid), "result.json")):
            os.remove(os.path.join(sw.config_dir(resumed, cid), "result.json"))
    again = sw.run_sweep(sw.SweepSpec.from_dict(dict(SWEEP_SPEC, devices=2)), resumed, log=lambda _: None)
    back = _run_files(resumed, sw)
    res["resume_ran_skipped"] = [len(again.ran), len(again.skipped)]
    res["resume_programs"] = [[p["chunk"], p["devices"], p["runs"]] for p in again.programs]
    res["resume_devices"] = [back[k][1]["devices"] for k in sorted(back)]
    res["resume_diff"] = np.max([_sweep_diff(back[k], runs[1][k]) for k in runs[1]], axis=0).tolist()
    with open(os.path.join(resumed, "results.json")) as f:
        summary = json.load(f)
    res["resume_table"] = [summary["complete"], len(summary["rows"])]

    # devices outside [1, 2]: refused, naming the field, before anything is written or compiled
    errors = {}
    for n in (0, 3):
        try:
            sw.SweepSpec.from_dict(dict(SWEEP_SPEC, devices=n))
            errors[f"spec_{n}"] = None
        except sw.SweepError as e:
            errors[f"spec_{n}"] = str(e)
    cli_out = os.path.join(root, "sweep_refused")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli.main(["sweep", "--algo", "ppo", "--env", "cartpole", "--devices", "3", "--out", cli_out])
    errors["cli"] = [rc, err.getvalue(), os.path.exists(cli_out)]
    res["sweep_errors"] = errors
    with open(out, "w") as f:
        json.dump(res, f, indent=1)


def process(process_id: int, port: int, out: str) -> None:
    """One of two processes of a run over loopback: the CLI's train, on the probe env."""
    import rl_jax
    from rl_jax import distributed, plan
    from tests import probe_env

    distributed.initialize(f"127.0.0.1:{port}", 2, process_id)
    import jax

    plan.make_env = lambda name, updates, *backend: probe_env.make()  # the training's path, a cheap env
    run_dir = os.path.join(os.path.dirname(out), f"run{process_id}")  # distinct, to see who wrote
    overrides = {k: v for k, v in PPO_CONFIG.items()}
    summary = rl_jax.train(algo="ppo", env="point", preset="quick", seed=0,
                           num_timesteps=2 * PPO_ITERATIONS * PPO_CONFIG["num_envs"] * PPO_CONFIG["rollout_length"],
                           overrides=dict(overrides, learning_rate=3e-3), out=run_dir, eval_episodes=2, progress=False,
                           devices=1)
    state = summary["state"]
    res = {
        "process_index": jax.process_index(),
        "process_count": jax.process_count(),
        "global_devices": jax.device_count(),
        "env_steps": int(state.env_steps),
        "wrote": sorted(os.listdir(run_dir)) if os.path.isdir(run_dir) else None,
    }
    # save_state is collective: both call it, process 0 writes
    ckpt = os.path.join(os.path.dirname(out), "ckpt_mp")
    distributed.save_state(ckpt, state)
    res["ckpt_written"] = os.path.isdir(ckpt)
    with open(out, "w") as f:
        json.dump(res, f)
    leaves = jax.tree_util.tree_leaves(jax.device_get(state.learner.params))
    np.savez(out.replace(".json", ".npz"), **{f"ppo_{i}": x for i, x in enumerate(leaves)})


def process_stop(process_id: int, port: int, out: str) -> None:
    """Two processes over loopback where only process 1 gets a SIGINT, after its first chunk (as
    when one host of a job is interrupted): both must stop at the same chunk, process 0 writes
    the checkpoint, neither waits forever in a collective the other never enters."""
    import signal

    import rl_jax
    from rl_jax import distributed, plan, run
    from tests import probe_env

    distributed.initialize(f"127.0.0.1:{port}", 2, process_id)
    plan.make_env = lambda name, updates, *backend: probe_env.make()
    check = run.first_nonfinite  # called once per chunk on every process
    fired = []

    def first_nonfinite(metrics):
        if process_id == 1 and not fired:
            fired.append(True)
            signal.raise_signal(signal.SIGINT)  # handled by the CLI's handler, on this process only
        return check(metrics)

    run.first_nonfinite = first_nonfinite
    run_dir = os.path.join(os.path.dirname(out), "run")  # the same for both: process 0 writes it
    steps = 2 * PPO_ITERATIONS * PPO_CONFIG["num_envs"] * PPO_CONFIG["rollout_length"]
    res = {}
    try:
        rl_jax.train(algo="ppo", env="point", preset="quick", seed=0, num_timesteps=steps, overrides=dict(PPO_CONFIG),
                     out=run_dir, eval_episodes=2, progress=False, devices=1)
        res["stopped"] = None
    except rl_jax.TrainingStopped as e:
        res.update(stopped=str(e), exit_code=e.exit_code, checkpoint_step=e.checkpoint_step)
    ckpts = os.path.join(run_dir, "checkpoints")
    res["checkpoints"] = sorted(os.listdir(ckpts)) if os.path.isdir(ckpts) else None
    with open(out, "w") as f:
        json.dump(res, f)


if __name__ == "__main__":
    if sys.argv[1] == "devices":
        devices(sys.argv[2])
    elif sys.argv[1] == "sweep":
        sweep(sys.argv[2])
    elif sys.argv[1] == "process_stop":
        process_stop(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
    else:
        process(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
