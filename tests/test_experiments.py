"""Each lecture script runs end to end at its tiny size and writes a complete report.

The tiny sizes share one PPO shape (experiments.common.TINY_PPO, the conftest's SMALL_CONFIG), so
the sweep program cache compiles it once for the four PPO-using scripts and for tests/test_sweep.py;
ppo_vs_sac and sac_components share their tiny SAC shape (ppo_vs_sac.TINY_SAC) the same way.
"""

import json
import os
import re

import pytest

from experiments import common, gae_lambda, is_collapse, kl_vs_clip, ppo_vs_sac, sac_components
from tests.conftest import SMALL_CONFIG

SCRIPTS = {"is_collapse": is_collapse, "kl_vs_clip": kl_vs_clip, "gae_lambda": gae_lambda, "ppo_vs_sac": ppo_vs_sac,
           "sac_components": sac_components}


def test_tiny_shape_is_the_shared_one():
    assert all(getattr(SMALL_CONFIG, k) == v for k, v in common.TINY_PPO.items())


@pytest.mark.parametrize("name", list(SCRIPTS))
def test_script_runs_end_to_end(name, tmp_path):
    out, data = tmp_path / "report", tmp_path / "data"
    path = SCRIPTS[name].main(["--tiny", "--out", str(out), "--data", str(data)])
    assert path == str(out / "report.md")
    text = open(path).read()
    # every figure the report links exists and is a PNG
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert figures
    for fig in figures:
        with open(out / fig, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n", fig
    # the report states a verdict for each of the lecture's expectations, from the numbers
    numbers = json.load(open(out / "numbers.json"))
    checks = numbers["checks"]
    assert checks and all({"claim", "matches", "evidence"} <= set(c) <= {"claim", "matches", "evidence", "separated"}
                          for c in checks)
    assert text.count("**matches**") + text.count("**does not match**") == len(checks)
    assert f"{sum(c['matches'] for c in checks)} of {len(checks)} of the lecture's expectations held" in text
    assert numbers["size"] == "tiny" and "## How it ran" in text
    # the checks that compare two configurations' means over seeds say whether the seeds separate them
    compared = [c for c in checks if "separated" in c]
    # (is_collapse compares 5 steps with 1 only at sizes with three numbers of steps; tiny has two)
    assert len(compared) == {"is_collapse": 0, "kl_vs_clip": 2, "gae_lambda": 2, "ppo_vs_sac": 0, "sac_components": 5}[name]
    assert all(re.search(r"standard error [\d.]+ over \d+ and \d+ seeds", c["evidence"]) for c in compared)
    assert f"command: `python -m experiments.{name} --tiny --out" in text
    # the physics `auto` picked is named (MuJoCo's C engine here, on the CPU), once per task swept
    import envs

    tasks = {json.load(open(os.path.join(d, "sweep.json")))["env"] for d, _, fs in os.walk(data) if "sweep.json" in fs}
    assert tasks
    for task in tasks:
        assert f"- physics of `{task}`: {envs.describe_backend(envs.make(task))}\n" in text
    # its sweeps wrote complete result folders
    results = [os.path.join(d, "results.json") for d, _, fs in os.walk(data) if "results.json" in fs]
    assert results and all(json.load(open(r))["complete"] for r in results)
    # each run's metrics as rows, and no TensorBoard events unless --tensorboard asks for them
    walked = list(os.walk(data))
    assert any("metrics.jsonl" in fs for _, _, fs in walked)
    assert not any(os.path.basename(d) == "tb" for d, _, _ in walked)


def test_max_seconds_stops_inside_a_chunk_and_the_same_command_resumes(tmp_path):
    """A time-limited machine: --max-seconds 0 stops after the first compiled call (state saved,
    no report); the same command without it finishes, with the runs an uninterrupted call gives."""
    import glob

    whole = tmp_path / "whole"
    is_collapse.main(["--tiny", "--out", str(whole / "report"), "--data", str(whole / "data"), "--tensorboard"])
    assert glob.glob(str(whole / "data" / "runs" / "*" / "seed*" / "tb" / "events.*"))
    cut = tmp_path / "cut"
    argv = ["--tiny", "--out", str(cut / "report"), "--data", str(cut / "data")]
    with pytest.raises(SystemExit, match=r"stopped at --max-seconds with \d+ of \d+ runs .* unfinished"):
        is_collapse.main(argv + ["--max-seconds", "0"])
    assert not os.path.exists(cut / "report" / "report.md")
    assert glob.glob(str(cut / "data" / "partial" / "*" / "checkpoints"))
    assert is_collapse.main(argv) == str(cut / "report" / "report.md")
    # the report and the data's layout.log count the training the resumed chunk did before it was
    # saved, not only this invocation's
    trained = re.findall(r"^\(trained \d+ runs in [\d.]+ s; their chunks resumed part way had trained "
                         r"([\d.]+) s in earlier invocations\)$", open(cut / "data" / "layout.log").read(), re.M)
    assert len(trained) == 1  # (written only where the seconds are not zero; a fast machine can print 0.000)
    header = open(cut / "report" / "report.md").read().split("\n\n")[1]
    after = re.search(r"\(compilation included\), after ([\d.]+) s of training by earlier invocations of the same "
                      r"command in the chunks it resumed part way", header)
    assert after and abs(float(after[1]) - float(trained[0])) <= 0.051  # (the header rounds to tenths)

    def scores(root):
        out = {}
        for p in glob.glob(str(root / "data" / "runs" / "*" / "seed*" / "result.json")):
            r = json.load(open(p))
            out[(r["config_id"], r["seed"])] = (r["final_return"], r["max_return"], r["env_steps"])
        return out

    assert scores(whole) and scores(cut) == scores(whole)


def _full_specs():
    yield "is_collapse", is_collapse.spec("full")
    yield "gae_lambda", gae_lambda.spec("full")
    yield "kl_vs_clip", kl_vs_clip.spec("full")
    for k, s in ppo_vs_sac.specs("full").items():
        yield f"ppo_vs_sac/{'-'.join(k)}", s
    yield "sac_components", sac_components.spec("full")


def test_full_sizes_are_valid_and_keep_the_lecture_batch():
    # the --full sizes are too long for the suite (they are sized for a GPU): their configurations
    # must resolve and validate, and the PPO scripts keep the lecture's 2048-step batches
    from rl_jax import sweep

    for name, s in _full_specs():
        configs = sweep.expand(sweep.SweepSpec.from_dict(s))
        assert configs, name
        for c in configs:
            if not name.startswith(("ppo_vs_sac", "sac_components")):
                assert c.config.env_steps_per_iteration == 2048, (name, c.params)
                # sequential env steps per program, what a GPU's time follows (latency-bound physics)
                assert s["num_timesteps"] // c.config.num_envs <= 50_000, (name, c.params)


def test_full_programs_fuse_on_a_gpu():
    """Off the CPU (fuse auto) the six is_collapse variants train in one program, and so do
    kl_vs_clip's fixed βs, adaptive β and clipping: the --full sizes fit a time-limited GPU session."""
    from rl_jax import sweep

    def programs(s):
        spec = common.lecture_spec(dict(s, fuse="all"))
        return {c.static_key for c in sweep.fuse(spec, sweep.expand(spec))}

    assert len(programs(is_collapse.spec("full"))) == 1
    assert len(programs(kl_vs_clip.spec("full"))) == 1
    assert len(programs(gae_lambda.spec("full"))) == 1


def test_the_lecture_scripts_train_the_regimes_as_they_are_not_a_tasks_tuned_entry():
    """is_collapse and kl_vs_clip name the clipped surrogate's ε 0.2 and the lecture's 64×64 tanh
    networks; halfcheetah's tuned `classic` entry (presets.TASKS) changes the batch shape and
    the learning-rate schedule, so a script's sweep leaves it out, and a user's spec keeps it."""
    from rl_jax import presets, sweep

    regime, _ = presets.get("ppo", "classic")
    tuned, _ = presets.get("ppo", "classic", "halfcheetah")
    assert tuned.lr_schedule != regime.lr_schedule  # the entry changes what the check below reads
    for script in (is_collapse, kl_vs_clip):
        configs = sweep.expand(common.lecture_spec(script.spec("full")))
        assert {c.config.lr_schedule for c in configs} == {regime.lr_schedule}, script.NAME
        assert {c.hp.clip_eps for c in configs} == {0.2}, script.NAME
    user = sweep.SweepSpec.from_dict(dict(is_collapse.spec("full")))
    assert {c.config.lr_schedule for c in sweep.expand(user)} == {tuned.lr_schedule}
    with pytest.raises(sweep.SweepError, match="sweep tuned must be true or false"):
        sweep.SweepSpec.from_dict(dict(is_collapse.spec("full"), tuned="no")).validate()


def test_a_sweep_whose_state_cannot_be_carried_runs_whole_or_not_at_all(tmp_path):
    """ppo_vs_sac at --max-seconds 0: PPO (resumable) stops inside its chunk; the next call
    finishes it and does not start SAC (its replay buffers would not fit a carry between calls);
    the call after runs SAC first, to its end, never stopped inside a chunk, and writes the report."""
    import glob

    argv = ["--tiny", "--out", str(tmp_path / "report"), "--data", str(tmp_path / "data"), "--max-seconds", "0"]
    with pytest.raises(SystemExit, match=r"the chunk stopped while running saved its state"):
        ppo_vs_sac.main(argv)
    with pytest.raises(SystemExit, match=r"sac.* unfinished \(the rest had not started\)"):
        ppo_vs_sac.main(argv)
    assert not glob.glob(str(tmp_path / "data" / "*sac" / "partial" / "*"))
    assert ppo_vs_sac.main(argv) == str(tmp_path / "report" / "report.md")
    assert not glob.glob(str(tmp_path / "data" / "*" / "partial" / "*"))


def test_a_report_names_the_machine_and_physics_that_trained_its_runs(tmp_path):
    """Each sweep's data folder records where it trained (machine.json); a report written from
    data trained elsewhere (a GPU's runs carried back) names that machine and its physics, and
    the one that wrote it."""
    import envs

    argv = ["--tiny", "--out", str(tmp_path / "report"), "--data", str(tmp_path / "data")]
    text = open(is_collapse.main(argv)).read()
    record = tmp_path / "data" / "machine.json"
    here = {"machine": common.machine(), "physics": envs.describe_backend(envs.make("cartpole"))}
    assert json.load(open(record)) == [here]
    assert f"- machine: {here['machine']}\n" in text and "trained on" not in text
    gpu = {"machine": "jax 0.11.2 on gpu (NVIDIA H200), 16 CPU cores (x86_64), Python 3.12.3", "physics": "mjx"}
    json.dump([gpu], open(record, "w"))
    text = open(is_collapse.main(argv)).read()  # every run resumed: only the report is written here
    assert f"- trained on: {gpu['machine']}\n- this report written on: {here['machine']}\n" in text
    # the header gives the training time of the invocation that trained the runs (layout.log)
    # (a tiny run can train in under a second: the figure must still be there, in seconds)
    trained_s = float(re.search(r"\(trained \d+ runs in ([\d.]+) s\)", open(tmp_path / "data" / "layout.log").read())[1])
    assert trained_s < 60 and f"; that training took {trained_s:.1f} s)." in text
    assert common.duration(0.04) == "0.0 s" and common.duration(7104) == "118.4 min"
    assert "- physics of `cartpole`: mjx\n" in text and "native" not in text.split("## How it ran")[0]
    # nor does this call's layout name this machine's physics: it stepped none of the runs
    assert "native" not in text.split("# this invocation:")[1]
    assert json.load(open(record)) == [gpu]  # writing a report adds nothing to the record
    os.remove(record)  # data from before the record existed
    text = open(is_collapse.main(argv)).read()
    assert "- trained on: (not recorded)\n" in text and "- physics of `cartpole`: (not recorded)\n" in text


def test_compile_time_of_a_resumed_sweep_comes_from_its_layout_log(tmp_path):
    data = str(tmp_path / "data")
    first = common.run(is_collapse.spec("tiny"), data, common.Log(quiet=True))
    again = common.run(is_collapse.spec("tiny"), data, common.Log(quiet=True))
    assert first.programs and not again.programs and again.skipped
    # layout.log quotes each program's time to 0.1 s
    assert common.compile_seconds(again, data) == pytest.approx(common.compile_seconds(first, data), abs=0.05 * len(first.programs))
    assert common.compile_seconds(again, str(tmp_path / "elsewhere")) is None


def test_return_at_equal_env_steps_takes_the_first_return_of_a_curve_that_has_none_yet():
    import numpy as np

    nan = float("nan")
    xs = np.array([1e5, 2e5, 3e5, 4e5])
    assert ppo_vs_sac.return_at(2.5e5, xs, np.array([1.0, 2.0, 3.0, 4.0])) == (2.5, None)
    assert ppo_vs_sac.return_at(1.5e5, xs, np.array([nan, nan, 3.0, 4.0])) == (3.0, 300_000)
    assert ppo_vs_sac.return_at(3.5e5, xs, np.array([nan, nan, 3.0, 4.0])) == (3.5, None)
    value, first = ppo_vs_sac.return_at(2e5, xs, np.full(4, nan))
    assert np.isnan(value) and first is None


def test_a_refused_sweep_ends_a_lecture_script_with_its_message_not_a_traceback(capsys):
    def main():
        raise common.sweeplib.SweepError("partial/x holds a chunk saved under physics 'native'")

    with pytest.raises(SystemExit) as ended:
        common.cli(main)
    assert ended.value.code == 2
    assert "error: partial/x holds a chunk saved under physics 'native'" in capsys.readouterr().err


def test_a_difference_within_twice_its_standard_error_is_reported_as_not_separated():
    a = dict(final_mean=110.0, final_std=30.0, auc=50.0, auc_std=1.0, seeds=10)
    b = dict(final_mean=100.0, final_std=30.0, auc=40.0, auc_std=1.0, seeds=10)
    # final: 10 against a standard error of sqrt(2 * 30² / 9) = 14.1 -> within the noise
    sep, text = common.difference(a, b)
    assert not sep and "difference 10.0, standard error 14.1 over 10 and 10 seeds: within the noise" == text
    # mean over training: 10 against sqrt(2 / 9) = 0.47 -> separated
    sep, text = common.difference(a, b, "auc")
    assert sep and text == "difference 10.0, standard error 0.5 over 10 and 10 seeds"
    assert not common.difference(dict(a, seeds=1), b)[0]
    md = common.checks_markdown([common.check("A beats B", True, "e1.", False), common.check("C", True, "e2.", True),
                                 common.check("D", False, "e3.")])
    assert "- A beats B: **matches** (not separated by these seeds). e1." in md
    assert "- C: **matches**. e2." in md and "- D: **does not match**. e3." in md
    assert "2 of 3 of the lecture's expectations held in this run; 1 of them by less than twice" in md


def test_sac_components_changes_one_thing_per_variant():
    """Each variant of sac_components differs from full SAC in the one field it names, at every
    size, and full SAC is the preset's own (a' from the policy, two critics, Polyak targets,
    learned α)."""
    import dataclasses
    import types

    from rl_jax import sweep

    for size in ("tiny", "quick", "full"):
        confs = sweep.expand(sweep.SweepSpec.from_dict(sac_components.spec(size)))
        assert len(confs) == len(sac_components.VARIANTS) == 5
        # picked as the script picks them (common.find reads only the result's configurations)
        result = types.SimpleNamespace(configurations=confs)
        found = [common.find(result, **pick) for _, _, pick in sac_components.VARIANTS]
        assert len({c.config_id for c in found}) == 5
        base, stored, one, no_target, fixed = found
        assert base.config.num_critics == 2 and base.config.learn_alpha and 0 < base.hp.tau < 1
        assert base.config.next_action == "policy"
        assert dataclasses.replace(stored.config, next_action="policy") == base.config and stored.hp == base.hp
        assert dataclasses.replace(one.config, num_critics=2) == base.config and one.hp == base.hp
        assert no_target.config == base.config and no_target.hp == base.hp.replace(tau=1.0)
        assert dataclasses.replace(fixed.config, learn_alpha=True) == base.config
        assert fixed.hp == base.hp.replace(init_alpha=sac_components.FIXED_ALPHA)
