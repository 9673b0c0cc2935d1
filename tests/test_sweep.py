"""The sweep launcher: vmapped runs equal separate runs, result files, resume, specs and errors.

One sweep of 2 learning rates × 2 seeds (the conftest's tiny PPO on cartpole, 4 iterations in 2
compiled calls) is run once for the module; the other tests read its folder or resume copies of it
(the sweep's compiled program is cached in the process, so resuming compiles nothing new).
"""

import csv
import json
import os
import re
import shutil

import jax
import numpy as np
import pytest

import envs
from rl_jax import cli
from rl_jax import sweep as sw
from rl_jax.utils import as_float_arrays
from tests.conftest import SMALL_CONFIG

TINY_SET = dict(num_envs=SMALL_CONFIG.num_envs, rollout_length=SMALL_CONFIG.rollout_length,
                num_epochs=SMALL_CONFIG.num_epochs, num_minibatches=SMALL_CONFIG.num_minibatches,
                policy_hidden=SMALL_CONFIG.policy_hidden, value_hidden=SMALL_CONFIG.value_hidden)
LRS = [1e-3, 3e-3]
SEEDS = [0, 1]
ITERATIONS = 4


def tiny_spec(**kw):
    d = dict(algo="ppo", env="cartpole", preset="quick", num_timesteps=ITERATIONS * SMALL_CONFIG.batch_size,
             seeds=SEEDS, set=TINY_SET, grid={"learning_rate": LRS}, segments=2, chunk_size=4, eval_episodes=2)
    d.update(kw)
    return sw.SweepSpec.from_dict(d)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("sweep"))
    lines = []
    result = sw.run_sweep(tiny_spec(), out, log=lines.append)
    return out, result, lines


def test_sweep_equals_separate_runs(swept, small_trainer, small_init, small_run, small_hp):
    out, result, lines = swept
    assert len(result.ran) == 4 and not result.skipped
    # one program for all four runs: learning rate and seed are both vmapped
    assert len(result.programs) == 1 and result.programs[0]["chunk"] == 4
    assert result.configurations[0].config == SMALL_CONFIG
    finals = {}
    for lr in LRS:
        conf = next(c for c in result.configurations if c.params["learning_rate"] == lr)
        hp = as_float_arrays(conf.hp)
        assert float(hp.learning_rate) == np.float32(lr)
        for seed in SEEDS:
            # the run as `rl-jax train --seed s` starts it, run alone: 2 compiled calls of 2 iterations
            state = small_init(jax.random.fold_in(jax.random.key(seed), 0), hp)
            parts = []
            for _ in range(ITERATIONS // 2):
                state, m = small_run(state, hp)
                parts.append(jax.device_get(m))
            alone = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
            swept_m = sw.load_run_metrics(sw.run_dir(out, conf.config_id, seed))
            assert len(swept_m["env_steps"]) == ITERATIONS
            np.testing.assert_array_equal(swept_m["env_steps"], alone["env_steps"])
            for key in ("policy_loss", "value_loss", "policy_kl", "reward_mean", "advantage_std", "entropy"):
                np.testing.assert_allclose(swept_m[key], alone[key], rtol=2e-3, atol=1e-5, err_msg=key)
            np.testing.assert_allclose(swept_m["episodes"], alone["episodes"])
            finals[(lr, seed)] = alone["policy_kl"]
    # the four runs really differ: by learning rate and by seed
    assert not np.allclose(finals[(LRS[0], 0)], finals[(LRS[1], 0)])
    assert not np.allclose(finals[(LRS[0], 0)], finals[(LRS[0], 1)])


def test_result_files_complete_and_well_formed(swept):
    out, result, _ = swept
    for name in ("sweep.json", "results.json", "results.csv", "best.json", "curves.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    with open(os.path.join(out, "curves.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    with open(os.path.join(out, "results.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(LRS)
    summary = json.load(open(os.path.join(out, "results.json")))
    assert summary["complete"] and summary["finished_configurations"] == 2 and summary["score"] == "eval_return"
    for row, jrow in zip(rows, summary["rows"]):
        cid = row["config_id"]
        runs = [json.load(open(os.path.join(sw.run_dir(out, cid, s), "result.json"))) for s in SEEDS]
        scores = np.array([r["score"] for r in runs])
        # score is the evaluation return; the table's statistics are across seeds
        assert all(r["score"] == r["eval_return"] for r in runs)
        assert float(row["score_mean"]) == pytest.approx(scores.mean())
        assert float(row["score_std"]) == pytest.approx(scores.std())
        assert float(row["score_iqm"]) == pytest.approx(jrow["score_iqm"])
        assert jrow["per_seed_score"] == pytest.approx(list(scores))
        for key in ("final_return_mean", "final_return_iqm", "eval_return_mean", "max_return_mean"):
            assert np.isfinite(float(row[key])), key
        for s in SEEDS:
            d = sw.run_dir(out, cid, s)
            m = sw.load_run_metrics(d)
            assert len(m["env_steps"]) == ITERATIONS and np.all(np.diff(m["wall_seconds"]) >= 0)
            assert sum(1 for _ in open(os.path.join(d, "metrics.jsonl"))) == ITERATIONS
            tb = os.listdir(os.path.join(d, "tb"))
            assert any(f.startswith("events.out.tfevents") for f in tb)
            assert os.path.getsize(os.path.join(d, "tb", tb[0])) > 100
        config = json.load(open(os.path.join(sw.config_dir(out, cid), "config.json")))
        assert config["hyperparams"]["learning_rate"] == float(row["learning_rate"])
        assert config["config"]["num_envs"] == SMALL_CONFIG.num_envs
    best = json.load(open(os.path.join(out, "best.json")))
    assert best["score_iqm"] == max(r["score_iqm"] for r in summary["rows"])
    assert not [f for f in _all_files(out) if ".tmp" in f]  # every atomic write was completed


def _all_files(root):
    return [os.path.join(d, f) for d, _, fs in os.walk(root) for f in fs]


def test_iqm_and_final_return():
    assert sw.iqm([1, 2, 3, 4]) == 2.5  # drops one at each end
    assert sw.iqm([0, 1, 2, 3, 4, 5, 6, 100]) == pytest.approx(3.5)
    assert sw.iqm([5.0]) == 5.0
    r = np.array([1.0, np.nan, 3.0, np.nan, np.nan, np.nan, np.nan, np.nan, np.nan, 7.0])
    assert sw.final_return(r) == 7.0  # the last 10 %
    assert sw.final_return(np.array([1.0, 2.0, np.nan])) == 2.0  # nothing ended at the end: last value
    np.testing.assert_array_equal(sw.forward_fill([np.nan, 1, np.nan, 2]), [np.nan, 1, 1, 2])


def test_resume_skips_finished_configurations(swept, tmp_path):
    out, result, _ = swept
    resumed = str(tmp_path / "resumed")
    shutil.copytree(out, resumed)
    done_conf, todo_conf = result.configurations
    # the sweep "stopped" before the second configuration finished: one seed has no result, the
    # other never started; a half-written file from the interruption is left behind
    os.remove(os.path.join(sw.run_dir(resumed, todo_conf.config_id, 0), "result.json"))
    shutil.rmtree(sw.run_dir(resumed, todo_conf.config_id, 1))
    os.remove(os.path.join(sw.config_dir(resumed, todo_conf.config_id), "result.json"))
    with open(os.path.join(sw.run_dir(resumed, todo_conf.config_id, 0), "result.json.tmp.123"), "w") as f:
        f.write('{"trunc')
    kept = os.path.join(sw.run_dir(resumed, done_conf.config_id, 0), "metrics.csv")
    before = os.stat(kept).st_mtime_ns
    lines = []
    again = sw.run_sweep(tiny_spec(), resumed, log=lines.append)
    assert sorted(again.skipped) == [(done_conf.config_id, s) for s in SEEDS]
    assert sorted(again.ran) == [(todo_conf.config_id, s) for s in SEEDS]
    assert any("2 runs already finished, 2 to run" in ln for ln in lines)
    assert os.stat(kept).st_mtime_ns == before  # finished runs untouched
    # the redone configuration is the same as in the uninterrupted sweep
    for s in SEEDS:
        a = sw.load_run_metrics(sw.run_dir(out, todo_conf.config_id, s))
        b = sw.load_run_metrics(sw.run_dir(resumed, todo_conf.config_id, s))
        np.testing.assert_allclose(a["policy_loss"], b["policy_loss"], rtol=1e-6)
    assert json.load(open(os.path.join(resumed, "results.json")))["complete"]
    assert not os.path.exists(os.path.join(sw.run_dir(resumed, todo_conf.config_id, 0), "result.json.tmp.123"))
    # a third call finds everything done and runs nothing
    third = sw.run_sweep(tiny_spec(), resumed, log=lambda _: None)
    assert not third.ran and len(third.skipped) == 4
    # more seeds later: only the new seed's runs train, and the table counts all three seeds
    more = sw.run_sweep(tiny_spec(seeds=SEEDS + [2]), resumed, log=lambda _: None)
    assert sorted(more.ran) == sorted((c.config_id, 2) for c in result.configurations) and len(more.skipped) == 4
    assert all(r["seeds"] == 3 and len(r["per_seed_score"]) == 3 for r in more.rows)


def test_a_sweep_stopped_inside_a_chunk_resumes_there(swept, tmp_path):
    """A time budget that runs out after the first of the chunk's 2 compiled calls saves the
    chunk's state; the next call goes on from it and ends where the uninterrupted sweep did."""
    out, result, _ = swept
    cut = str(tmp_path / "cut")
    lines = []
    # past the budget, a call that may not start late (an earlier sweep of its script trained)
    # compiles and starts nothing
    none = sw.run_sweep(tiny_spec(), cut, log=lines.append, max_seconds=0, start_late=False)
    assert not none.ran and not os.path.exists(os.path.join(cut, "partial"))
    assert any("time budget (0 s of this sweep) was spent before 4 more runs started" in ln for ln in lines)
    assert none.stopped == "not_started"
    lines = []
    first = sw.run_sweep(tiny_spec(), cut, log=lines.append, max_seconds=0)
    assert not first.ran and any("max_seconds (0 s) reached inside a chunk" in ln for ln in lines)
    assert first.stopped == "inside_chunk"
    partial = os.path.join(cut, "partial")
    assert len(os.listdir(partial)) == 1
    assert not any(os.path.exists(os.path.join(sw.run_dir(cut, c.config_id, s), "result.json"))
                   for c in result.configurations for s in SEEDS)
    # the saved chunk records the physics that stepped it
    saved_at = os.path.join(partial, os.listdir(partial)[0])
    record = json.load(open(os.path.join(saved_at, sw.PHYSICS_FILE)))
    assert record["backend"] and record["physics"]
    # resumed under another physics backend (a chunk saved on a CPU's native MuJoCo carried to a
    # GPU's MJX): refused before anything compiles, naming both and the folder, which is kept
    moved = str(tmp_path / "moved")
    shutil.copytree(cut, moved)
    moved_at = os.path.join(moved, "partial", os.listdir(partial)[0])
    with open(os.path.join(moved_at, sw.PHYSICS_FILE), "w") as f:
        json.dump({"backend": "elsewhere", "physics": "elsewhere (float16 abacus)"}, f)
    compiled = []
    with pytest.raises(sw.SweepError, match=r"elsewhere \(float16 abacus\).*" + re.escape(record["physics"])) as err:
        sw.run_sweep(tiny_spec(), moved, log=compiled.append)
    assert "delete " + moved_at in str(err.value)
    assert not any(ln.startswith("group ") for ln in compiled) and os.path.isdir(moved_at)
    # the same backend described otherwise (thread count, MuJoCo version) resumes, with a note
    with open(os.path.join(saved_at, sw.PHYSICS_FILE), "w") as f:
        json.dump(dict(record, physics=record["physics"] + ", 64 threads"), f)
    lines = []
    second = sw.run_sweep(tiny_spec(), cut, log=lines.append)
    assert any(ln.startswith("note: resuming " + saved_at) for ln in lines)
    assert sorted(second.ran) == sorted((c.config_id, s) for c in result.configurations for s in SEEDS)
    assert any("resuming inside the chunk at call 1/2" in ln for ln in lines)
    assert not os.path.exists(partial) or not os.listdir(partial)
    for c in result.configurations:
        for s in SEEDS:
            a = sw.load_run_metrics(sw.run_dir(out, c.config_id, s))
            b = sw.load_run_metrics(sw.run_dir(cut, c.config_id, s))
            assert len(b["policy_loss"]) == ITERATIONS
            for k in ("policy_loss", "value_loss", "episode_return", "env_steps"):
                np.testing.assert_array_equal(a[k], b[k])  # the same program from the same state: bit for bit
            ra = json.load(open(os.path.join(sw.run_dir(out, c.config_id, s), "result.json")))
            rb = json.load(open(os.path.join(sw.run_dir(cut, c.config_id, s), "result.json")))
            assert ra["eval_return"] == rb["eval_return"] and ra["final_return"] == rb["final_return"]


def test_a_chunk_stopped_again_after_resuming_resumes_where_it_last_stopped(swept, tmp_path):
    """A long chunk stopped several times (a CPU training in 30-minute invocations) goes on each
    time from its latest call and ends where the uninterrupted sweep did. (A resumed chunk's
    saved calls come back as one piece of metrics; counting the pieces as calls once saved call
    27 for call 56, and the next invocation went back 29 calls and trained past the run's end.)"""
    out, result, _ = swept
    from rl_jax.checkpoint import RunCheckpoints

    cut = str(tmp_path / "cut")
    spec = tiny_spec(segments=ITERATIONS)  # one iteration per call: 4 calls, 3 places to stop
    for k in range(1, ITERATIONS):
        lines = []
        stopped = sw.run_sweep(spec, cut, log=lines.append, max_seconds=0)
        assert stopped.stopped == "inside_chunk" and not stopped.ran
        resumed = [ln for ln in lines if "resuming inside the chunk" in ln]
        assert len(resumed) == (k > 1) and all(f"at call {k - 1}/{ITERATIONS} " in ln for ln in resumed)
        (saved,) = os.listdir(os.path.join(cut, "partial"))
        with np.load(os.path.join(cut, "partial", saved, "metrics.npz")) as z:
            assert z["env_steps"].shape[1] == k  # every call so far, none lost or repeated
        with RunCheckpoints(os.path.join(cut, "partial", saved, "checkpoints"), read_only=True) as ckpt:
            times = ckpt.meta()["times"]
        # the training this call did in the chunk it left (what a report must not count twice)
        assert len(times) == k and stopped.unfinished_seconds == pytest.approx(times[-1] - ([0.0] + times)[-2])
    with RunCheckpoints(os.path.join(cut, "partial", saved, "checkpoints"), read_only=True) as ckpt:
        before_s = ckpt.meta()["times"][-1]  # training seconds of the 3 calls saved
    # a chunk saved as the old code did (3 calls' state, times and metrics, counted as 2) is refused
    bad = str(tmp_path / "bad")
    shutil.copytree(cut, bad)
    steps_dir = os.path.join(bad, "partial", saved, "checkpoints")
    os.rename(os.path.join(steps_dir, "3"), os.path.join(steps_dir, "2"))
    meta_path = os.path.join(steps_dir, "2", "meta", "metadata")
    meta = json.load(open(meta_path))
    json.dump(dict(meta, step=2, calls_done=2), open(meta_path, "w"))
    with pytest.raises(sw.SweepError, match=r"saved after 2 compiled calls .* 3 call times .*cannot be resumed"):
        sw.run_sweep(spec, bad, log=lambda _: None)
    lines = []
    done = sw.run_sweep(spec, cut, log=lines.append)
    assert any(f"resuming inside the chunk at call {ITERATIONS - 1}/{ITERATIONS} " in ln for ln in lines)
    assert done.resumed_seconds == pytest.approx(before_s) and before_s > 0  # what the report adds to this call's time
    assert sorted(done.ran) == sorted((c.config_id, s) for c in result.configurations for s in SEEDS)
    for c in result.configurations:
        for s in SEEDS:
            a = sw.load_run_metrics(sw.run_dir(out, c.config_id, s))
            b = sw.load_run_metrics(sw.run_dir(cut, c.config_id, s))
            np.testing.assert_array_equal(a["env_steps"], b["env_steps"])  # 4 iterations, not more
            for k in ("policy_loss", "value_loss", "episode_return"):
                # (the same iterations compiled as 4 calls of 1 instead of 2 of 2)
                np.testing.assert_allclose(a[k], b[k], rtol=1e-5, atol=1e-6)


def test_cli_flags_and_yaml_spec_give_the_same_sweep(swept, tmp_path, capsys):
    out, result, _ = swept
    yaml_path = tmp_path / "spec.yaml"
    yaml_path.write_text(
        "algo: ppo\nenv: cartpole\npreset: quick\nnum_timesteps: 512\nseeds: [0, 1]\nsegments: 2\n"
        "chunk_size: 4\neval_episodes: 2\n"
        "set: {num_envs: 8, rollout_length: 16, num_epochs: 2, num_minibatches: 4,\n"
        "      policy_hidden: [16, 16], value_hidden: [16, 16]}\n"
        "grid:\n  learning_rate: [1e-3, 3e-3]\n"  # YAML reads 1e-3 as a string: the spec parses it
    )
    py_path = tmp_path / "spec.py"
    py_path.write_text(f"SPEC = {tiny_spec().to_json()!r}\n")
    flags = ["--algo", "ppo", "--env", "cartpole", "--preset", "quick", "--num-timesteps", "512", "--seeds", "0,1",
             "--segments", "2", "--chunk-size", "4", "--eval-episodes", "2", "--grid", "learning_rate=1e-3,3e-3"]
    flags += [a for k, v in TINY_SET.items() for a in ("--set", f"{k}={v}".replace(" ", ""))]
    ids = {c.config_id for c in result.configurations}
    for argv in (flags, ["--spec", str(yaml_path)], ["--spec", str(py_path)]):
        spec = cli.sweep_spec(cli.build_parser().parse_args(["sweep", *argv]))
        assert {c.config_id for c in sw.expand(spec)} == ids, argv
    # the launcher end to end, resuming into a copy of the finished sweep: nothing to run
    copy = str(tmp_path / "copy")
    shutil.copytree(out, copy)
    assert cli.main(["sweep", *flags, "--out", copy]) == 0
    printed = capsys.readouterr().out
    assert "4 runs already finished, 0 to run" in printed and "best configuration" in printed


def test_random_search_and_field_kinds():
    spec = sw.SweepSpec.from_dict(dict(
        algo="ppo", env="cartpole", preset="quick", num_timesteps=4096, seeds=2,
        random={"learning_rate": "loguniform(1e-4, 1e-2)", "num_epochs": "choice(1, 5)", "gae_lambda": {"uniform": [0.8, 1.0]}},
        num_samples=6, search_seed=3, grid={"clip_eps": "0.1,0.3"}))
    confs = sw.expand(spec)
    assert len(confs) <= 12 and len({c.config_id for c in confs}) == len(confs)
    for c in confs:
        assert 1e-4 <= c.params["learning_rate"] <= 1e-2 and 0.8 <= c.params["gae_lambda"] <= 1.0
        assert c.params["num_epochs"] in (1, 5) and c.config.num_epochs == c.params["num_epochs"]
        assert c.hp.learning_rate == c.params["learning_rate"]
    assert [c.config_id for c in sw.expand(spec)] == [c.config_id for c in confs]  # seeded: reproducible
    kinds = sw.classify_fields(spec)
    assert set(kinds["traced"]) == {"learning_rate", "gae_lambda", "clip_eps"} and kinds["static"] == ["num_epochs"]
    # static values form the programs: at most two here (num_epochs 1 and 5)
    assert len({c.static_key for c in confs}) <= 2


def test_a_grid_may_be_a_union_of_grids_and_fusion_is_planned_before_compiling():
    spec = sw.SweepSpec.from_dict(dict(
        algo="ppo", env="cartpole", preset="quick", num_timesteps=4096, seeds=2, fuse="all",
        grid=[{"objective": "kl_fixed", "kl_beta": "0.1,1"}, {"objective": ["kl_adaptive"]},
              {"objective": ["clip", "is"], "num_epochs": [1, 5]}]))
    confs = sw.fuse(spec, sw.expand(spec))
    assert [c.params for c in confs] == [
        {"objective": "kl_fixed", "kl_beta": 0.1}, {"objective": "kl_fixed", "kl_beta": 1.0},
        {"objective": "kl_adaptive"}, {"objective": "clip", "num_epochs": 1}, {"objective": "clip", "num_epochs": 5},
        {"objective": "is", "num_epochs": 1}, {"objective": "is", "num_epochs": 5}]
    assert sw.classify_fields(spec) == {"traced": ["kl_beta"], "static": ["objective", "num_epochs"]}
    # one program: every objective as clip_kl, looping over 5 epochs (the most of the grid's and
    # the preset's 4, kl_fixed's and kl_adaptive's), with each run's ε, β, whether β adapts and
    # its active epochs traced
    keys = {c.static_key for c in confs}
    assert len(keys) == 1
    for c in confs:
        assert c.program_config.objective == "clip_kl" and c.program_config.num_epochs == 5
        assert c.program_hp.active_epochs == c.config.num_epochs and c.fused == ("objective", "num_epochs")
        want = {"clip": (0.2, 0.0, 0.0), "is": (np.inf, 0.0, 0.0), "kl_fixed": (np.inf, c.hp.kl_beta, 0.0),
                "kl_adaptive": (np.inf, c.hp.kl_beta, 1.0)}[c.config.objective]
        assert (c.program_hp.clip_eps, c.program_hp.kl_beta, c.program_hp.adapt_kl_beta) == want
        assert c.config.objective == c.params["objective"]  # reported as what it is
    # without a kl_adaptive run the flag stays unset (no select in the program)
    plain = sw.SweepSpec.from_dict(dict(spec.to_json(), grid=[{"objective": ["clip", "is"]}]))
    assert all(c.program_hp.adapt_kl_beta is None for c in sw.fuse(plain, sw.expand(plain)))
    # a value the user set is kept, not replaced by the fusion's 0
    own = sw.SweepSpec.from_dict(dict(spec.to_json(), set={"adapt_kl_beta": 1.0}))
    assert all(c.program_hp.adapt_kl_beta == 1.0 for c in sw.fuse(own, sw.expand(own)))
    # on this CPU, "auto" fuses nothing (the fused program would compute every run's 5 epochs)
    auto = sw.SweepSpec.from_dict(dict(spec.to_json(), fuse="auto"))
    assert all(c.program_config == c.config and c.program_hp == c.hp for c in sw.fuse(auto, sw.expand(auto)))
    # a learning-rate schedule counts epochs: num_epochs then stays static
    sched = sw.SweepSpec.from_dict(dict(spec.to_json(), set={"lr_schedule": "linear"}))
    assert {c.program_config.num_epochs for c in sw.fuse(sched, sw.expand(sched))} == {1, 4, 5}


def test_a_fused_sweep_is_one_program_and_trains_each_run_as_its_own(swept, tmp_path):
    """objective {is, clip} × num_epochs {1, 2} as one program (fuse=all): the (clip, 2) runs
    equal those of the unfused module sweep (its program is the conftest's), and the runs of
    one epoch differ from those of two."""
    out0, result0, _ = swept
    spec = tiny_spec(grid={"objective": ["is", "clip"], "num_epochs": [1, 2]}, set=dict(TINY_SET, learning_rate=LRS[0]),
                     fuse="all", chunk_size=8, eval_episodes=0)
    out = str(tmp_path / "fused")
    lines = []
    result = sw.run_sweep(spec, out, log=lines.append)
    assert len(result.programs) == 1 and result.programs[0]["runs"] == 8
    assert result.programs[0]["fused"] == {"objective": ["clip", "is"], "num_epochs": [1, 2]}
    assert "(num_epochs, objective fused into shared programs)" in lines[0]
    assert len(result.rows) == 4
    clip2 = next(c for c in result.configurations if c.params == {"objective": "clip", "num_epochs": 2})
    meta = json.load(open(os.path.join(sw.config_dir(out, clip2.config_id), "config.json")))
    assert meta["config"]["objective"] == "clip" and meta["program_config"]["objective"] == "clip_kl"
    assert meta["fused"] == ["objective", "num_epochs"] and meta["program_hyperparams"]["kl_beta"] == 0.0
    # each run records how it trained (a resumed sweep may mix calls that fused and calls that did not)
    assert json.load(open(os.path.join(sw.run_dir(out, clip2.config_id, 0), "result.json")))["fused"] == \
        ["objective", "num_epochs"]
    is1 = next(c for c in result.configurations if c.params == {"objective": "is", "num_epochs": 1})
    is1_meta = json.load(open(os.path.join(sw.config_dir(out, is1.config_id), "config.json")))
    assert is1_meta["program_hyperparams"]["clip_eps"] == "inf" and is1_meta["program_hyperparams"]["active_epochs"] == 1
    ref = next(c for c in result0.configurations if c.params["learning_rate"] == LRS[0])
    assert json.load(open(os.path.join(sw.run_dir(out0, ref.config_id, 0), "result.json")))["fused"] == []
    kls = {}
    for seed in SEEDS:
        mine = sw.load_run_metrics(sw.run_dir(out, clip2.config_id, seed))
        theirs = sw.load_run_metrics(sw.run_dir(out0, ref.config_id, seed))
        for key in ("policy_loss", "value_loss", "policy_kl", "reward_mean", "entropy", "clip_fraction"):
            np.testing.assert_allclose(mine[key], theirs[key], rtol=2e-3, atol=1e-5, err_msg=key)
    for c in result.configurations:
        kls[tuple(c.params.values())] = sw.load_run_metrics(sw.run_dir(out, c.config_id, 0))["policy_kl"]
    # one epoch or two: different updates; is and clip coincide here, where no ratio leaves
    # [0.8, 1.2] (tests/test_ppo.py has them differ, fused, where clipping acts)
    for objective in ("is", "clip"):
        assert not np.allclose(kls[objective, 1], kls[objective, 2])
    clip2_fraction = sw.load_run_metrics(sw.run_dir(out, clip2.config_id, 0))["clip_fraction"]
    assert np.all(clip2_fraction == 0) and np.allclose(kls["is", 2], kls["clip", 2], rtol=1e-4)


def test_runs_with_and_without_target_kl_share_one_program():
    """A sweep over PPO's target_kl that includes the default (unset: no check) trains the unset
    run as inf, a check that never stops, so that all its runs share one compiled program; the
    results still report it unset. An optional hyperparameter with no such stand-in must still
    be set by all runs of a program or by none."""
    from rl_jax import ppo

    spec = sw.SweepSpec.from_dict(dict(algo="ppo", env="cartpole", preset="quick", num_timesteps=4096, seeds=[0],
                                       grid={"target_kl": [None, 0.1]}))
    unset, set_ = sw.expand(spec)
    assert unset.static_key == set_.static_key
    assert unset.hp.target_kl is None and unset.program_hp.target_kl == float("inf")
    batched = sw._batched_hp("ppo", [unset.program_hp, set_.program_hp], 1)
    np.testing.assert_allclose(np.asarray(batched.target_kl), [np.inf, 0.1])
    alone = sw.SweepSpec.from_dict(dict(algo="ppo", env="cartpole", preset="quick", num_timesteps=4096, seeds=[0]))
    assert sw.expand(alone)[0].program_hp.target_kl is None  # unset by all: no check in the program
    with pytest.raises(ValueError, match="must all set, or all leave unset"):
        sw._batched_hp("ppo", [ppo.PPOHyperparams(), ppo.PPOHyperparams(active_epochs=2.0)], 1)


def test_chunk_size_from_the_footprint(small_trainer):
    batched = sw._batched_hp("ppo", [sw.expand(tiny_spec())[0].hp], small_trainer.env.action_size)
    hp = jax.tree_util.tree_map(lambda x: x[0], batched)
    per_run = sw.estimate_run_bytes("ppo", small_trainer, SMALL_CONFIG, hp, 2)
    state = jax.eval_shape(small_trainer.init, jax.random.key(0), hp)
    assert per_run > 2 * sw._tree_bytes(state) > 0
    assert sw.plan_chunk_size(10, per_run, 100 * per_run) == 10  # everything fits: one chunk
    assert sw.plan_chunk_size(10, per_run, 3 * per_run) == 3  # 3 fit: 4 chunks of at most 3 (3+3+3+1 -> 3)
    assert sw.plan_chunk_size(10, per_run, 4.5 * per_run) == 4  # 4 fit: 3 chunks, as even as possible
    assert sw.plan_chunk_size(10, per_run, per_run / 2) == 1  # never less than one run
    # on N devices the budget is per device and a chunk is a multiple of N (padded where needed)
    assert sw.plan_chunk_size(10, per_run, 100 * per_run, num_devices=4) == 12  # 3 per device, 2 padded
    assert sw.plan_chunk_size(10, per_run, 2 * per_run, num_devices=4) == 8  # 2 fit per device: 2 chunks of 8
    assert sw.plan_chunk_size(12, per_run, 2.5 * per_run, num_devices=2) == 4  # 6 per device in 3 chunks of 2
    assert sw.plan_chunk_size(1, per_run, 100 * per_run, num_devices=2) == 2  # one run, one padded copy
    assert sw.parse_bytes("2GB") == 2 * 2**30 and sw.parse_bytes("512MiB") == 512 * 2**20


@pytest.mark.parametrize("spec, message", [
    (dict(algo="dqn"), "algo must be one of"),
    (dict(grid={"learning_rat": [1e-3]}), "unknown --set key 'learning_rat'"),
    (dict(grid={"learning_rate": [-1.0]}), "learning_rate must be > 0"),
    (dict(grid={"objective": ["clipped"]}), "objective must be one of"),
    (dict(random={"learning_rate": "gauss(0, 1)"}, num_samples=2), "distribution must be one of"),
    (dict(random={"learning_rate": "loguniform(0, 1)"}, num_samples=2), "loguniform needs low > 0"),
    (dict(random={"learning_rate": "uniform(0.1, 0.2)"}), "needs num_samples > 0"),
    (dict(num_timesteps=10), "less than one iteration"),
    (dict(seeds=[1, 1]), "seeds must be distinct"),
    (dict(chunks=3), "unknown sweep field"),
    (dict(devices=0), r"sweep devices \(--devices\) must be an integer in \[1, "),
    (dict(checkpoint_every=-1), "checkpoint_every must be an integer >= 0"),
    (dict(fuse="yes"), r"fuse must be one of \['auto', 'all', 'none'\]"),
    (dict(backend="warp"), r"sweep backend \(--backend.*unknown backend 'warp'; allowed: \['auto', 'mjx', 'native'\]"),
    (dict(env="brax:ant", backend="native"), r"sweep backend \(--backend.*brax:ant: brax and Playground envs run on"),
    (dict(grid=[]), "must be a mapping of field -> values or a non-empty list"),
    (dict(grid=[{"kl_beta": [1.0]}, "clip"]), "must be a mapping of field -> values or a non-empty list"),
    (dict(grid=[{"kl_beta": []}]), "grid 'kl_beta' must be a non-empty list"),
])
def test_bad_specs_are_refused_before_compiling(spec, message, tmp_path):
    with pytest.raises(sw.SweepError, match=message):
        sw.run_sweep(sw.SweepSpec.from_dict(dict(dict(env="cartpole", num_timesteps=4096), **spec)), str(tmp_path))
    assert not os.path.exists(tmp_path / "runs")  # nothing was started


def test_a_sweep_steps_the_physics_backend_it_names(swept, tmp_path):
    """``backend`` picks the physics as ``rl-jax train --backend`` does (told before anything
    compiles), and a folder whose runs finished on one backend is refused on the other."""
    def physics(**kw):
        return sw.run_sweep(tiny_spec(**kw), str(tmp_path / str(kw)), log=lambda _: None, max_seconds=0,
                            start_late=False).physics

    native, mjx = physics(backend="native"), physics(backend="mjx")
    assert native.startswith("native (MuJoCo") and mjx == "mjx"
    here = envs.resolve_backend("auto")  # native on a CPU, mjx elsewhere
    assert physics() == {"native": native, "mjx": mjx}[here]
    other = {"native": "mjx", "mjx": "native"}[here]
    moved = str(tmp_path / "moved")
    shutil.copytree(swept[0], moved)
    lines = []
    with pytest.raises(sw.SweepError, match=rf"holds \d+ runs finished on the {here} physics backend; this call steps "
                                            f"{other} .*Give backend {here}, or another folder"):
        sw.run_sweep(tiny_spec(backend=other), moved, log=lines.append)
    assert not lines and json.load(open(os.path.join(moved, "sweep.json")))["physics_backend"] == here


@pytest.mark.parametrize("name", sorted(os.listdir(os.path.join(os.path.dirname(__file__), "..", "experiments", "specs"))))
def test_the_example_spec_files_resolve(name):
    """Every spec file docs/sweeps.md points to loads, validates and plans its programs (no compile)."""
    path = os.path.join(os.path.dirname(__file__), "..", "experiments", "specs", name)
    spec = sw.SweepSpec.from_dict(dict(sw.load_spec(path), fuse="all"))
    confs = sw.fuse(spec, sw.expand(spec))
    assert confs
    if name == "cartpole_objectives.yaml":  # 2 + 1 + 4 configurations in 1 program
        assert len(confs) == 7 and len({c.static_key for c in confs}) == 1


_TUNE_REPORTS = os.path.join(os.path.dirname(__file__), "..", "experiments", "reports", "tune")


@pytest.mark.parametrize("name", sorted(n for n in os.listdir(_TUNE_REPORTS)
                                        if os.path.isfile(os.path.join(_TUNE_REPORTS, n, "results.csv"))))
def test_a_tuning_spec_still_resolves_to_the_configurations_of_its_report(name):
    """A sweep that starts from a task's entry moves when a later sweep changes the entry; the
    spec must keep naming the configurations its committed report trained (``tuned: false`` with
    the values restated, where the entry has moved since)."""
    import csv
    with open(os.path.join(_TUNE_REPORTS, name, "results.csv")) as f:
        reported = {row["config_id"] for row in csv.DictReader(f)}
    spec = sw.SweepSpec.from_dict(sw.load_spec(os.path.join(_TUNE_REPORTS, "..", "..", "specs", f"{name}.yaml")))
    assert {c.config_id for c in sw.expand(spec)} == reported


def test_fusion_edge_cases_are_refused_or_kept_apart():
    base = dict(algo="ppo", env="cartpole", preset="quick", num_timesteps=4096, seeds=1, fuse="all")
    # a run's own active_epochs is checked against its num_epochs before anything compiles
    with pytest.raises(sw.SweepError, match=r"active_epochs must be at most num_epochs \(2\)"):
        sw.expand(sw.SweepSpec.from_dict(dict(base, set={"num_epochs": 2, "active_epochs": 3})))
    with pytest.raises(sw.SweepError, match=r"active_epochs must be num_epochs \(4\) or unset with lr_schedule 'linear'"):
        sw.expand(sw.SweepSpec.from_dict(dict(base, set={"lr_schedule": "linear", "active_epochs": 2})))
    # runs that set active_epochs and runs that leave it unset are different programs (one argument
    # more), so a program cache never serves one to the other
    spec = sw.SweepSpec.from_dict(dict(base, grid=[{"active_epochs": [2]}, {"learning_rate": [3e-3]}]))
    confs = sw.fuse(spec, sw.expand(spec))
    assert len({c.static_key for c in confs}) == 2
    # a user's own active_epochs is kept: num_epochs then stays static
    spec = sw.SweepSpec.from_dict(dict(base, set={"active_epochs": 1}, grid={"num_epochs": [1, 2]}))
    confs = sw.fuse(spec, sw.expand(spec))
    assert [c.program_hp.active_epochs for c in confs] == [1, 1] and len({c.static_key for c in confs}) == 2


def test_the_launcher_passes_fuse_and_backend_and_refuses_grid_flags_on_a_list_of_grids(tmp_path):
    parse = lambda *argv: cli.build_parser().parse_args(["sweep", *argv])  # noqa: E731
    assert cli.sweep_spec(parse("--algo", "ppo", "--env", "cartpole", "--grid", "num_epochs=1,2", "--fuse", "all")).fuse == "all"
    assert cli.sweep_spec(parse("--env", "cartpole", "--backend", "mjx")).backend == "mjx"
    with pytest.raises(sw.SweepError, match=r"sweep backend \(--backend.*allowed: \['auto', 'mjx', 'native'\]"):
        cli.sweep_spec(parse("--env", "cartpole", "--backend", "gpu"))
    path = os.path.join(os.path.dirname(__file__), "..", "experiments", "specs", "cartpole_objectives.yaml")
    with pytest.raises(cli.UserError, match="--grid cannot extend a spec file whose grid is a list of grids"):
        cli.sweep_spec(parse("--spec", path, "--grid", "learning_rate=1e-3"))
    assert cli.sweep_spec(parse("--spec", path)).fuse == "auto"


def test_the_progress_line_shows_each_runs_latest_finished_episodes():
    """Long episodes finish in few iterations: the progress line keeps each run's return from the
    last iteration of a call that finished any, and carries it over calls that finished none."""
    import numpy as np

    from rl_jax.sweep import _latest_returns

    m = {"episodes": np.array([[0, 2, 1, 0], [0, 0, 0, 0], [1, 0, 0, 0]]),
         "episode_return": np.array([[9.0, 7.0, 5.0, 3.0], [1.0, 2.0, 3.0, 4.0], [6.0, 0.0, 0.0, 0.0]])}
    got = _latest_returns(np.array([np.nan, 4.0, np.nan]), m, 3)
    np.testing.assert_array_equal(got, [5.0, 4.0, 6.0])
    none = {k: np.zeros_like(v[:, :1]) for k, v in m.items()}  # a call that ended no episode
    np.testing.assert_array_equal(_latest_returns(got, none, 3), got)


def test_sac_configuration_ids_are_those_of_sweeps_written_before_next_action_existed():
    """SACConfig.next_action at its default is left out of a configuration's id, so SAC sweep
    folders written before the field existed still resume (ids computed at commit c466609)."""
    spec = sw.SweepSpec.from_dict(dict(algo="sac", env="pendulum", preset="quick", num_timesteps=12000,
                                       grid={"tau": [0.01, 1.0]}, seeds=[0]))
    assert [c.config_id for c in sw.expand(spec)] == ["f38dcc0eee", "a73b4f8468"]
    spec = sw.SweepSpec.from_dict(dict(algo="sac", env="pendulum", preset="quick", num_timesteps=12000,
                                       grid={"next_action": ["buffer"]}, seeds=[0]))
    assert [c.config_id for c in sw.expand(spec)] != ["f38dcc0eee"]


def test_ppo_configuration_ids_are_those_of_sweeps_written_before_normalize_rewards_existed():
    """PPOConfig.normalize_rewards at its default is left out of a configuration's id, so PPO
    sweep folders written before it (benchmarks/returns.py's 5-seed runs among them) still
    resume (ids computed at commit 2ce1ad9, on `classic` as it is: hopper's entry came later)."""
    spec = sw.SweepSpec.from_dict(dict(algo="ppo", env="hopper", preset="classic", num_timesteps=1_000_000,
                                       seeds=[0, 1, 2, 3, 4], eval_episodes=10, tuned=False))
    assert [c.config_id for c in sw.expand(spec)] == ["41d26ba5fa"]
    spec = sw.SweepSpec.from_dict(dict(algo="ppo", env="hopper", preset="classic", num_timesteps=1_000_000,
                                       seeds=[0], eval_episodes=10, grid={"normalize_rewards": [True]}, tuned=False))
    assert [c.config_id for c in sw.expand(spec)] != ["41d26ba5fa"]
