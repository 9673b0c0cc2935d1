"""Each lecture script runs end to end at its tiny size and writes a complete report.

The tiny sizes share one PPO shape (experiments.common.TINY_PPO, the conftest's SMALL_CONFIG), so
the sweep program cache compiles it once for all four scripts and for tests/test_sweep.py.
"""

import json
import os
import re

import pytest

from experiments import common, gae_lambda, is_collapse, kl_vs_clip, ppo_vs_sac
from tests.conftest import SMALL_CONFIG

SCRIPTS = {"is_collapse": is_collapse, "kl_vs_clip": kl_vs_clip, "gae_lambda": gae_lambda, "ppo_vs_sac": ppo_vs_sac}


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
    assert checks and all(set(c) == {"claim", "matches", "evidence"} for c in checks)
    assert text.count("**matches**") + text.count("**does not match**") == len(checks)
    assert f"{sum(c['matches'] for c in checks)} of {len(checks)} of the lecture's expectations held" in text
    assert numbers["size"] == "tiny" and "## How it ran" in text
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


def test_full_sizes_are_valid_and_keep_the_lecture_batch():
    # the --full sizes have never run here (a GPU's size): their configurations must at least
    # resolve and validate, and the PPO scripts keep the lecture's 2048-step batches
    from rl_jax import sweep

    for name, s in _full_specs():
        configs = sweep.expand(sweep.SweepSpec.from_dict(s))
        assert configs, name
        for c in configs:
            if not name.startswith("ppo_vs_sac"):
                assert c.config.env_steps_per_iteration == 2048, (name, c.params)
                # sequential env steps per program, what a GPU's time follows (latency-bound physics)
                assert s["num_timesteps"] // c.config.num_envs <= 50_000, (name, c.params)


def test_full_programs_fuse_on_a_gpu():
    """Off the CPU (fuse auto) the six is_collapse variants train in one program, and so do
    kl_vs_clip's fixed βs, adaptive β and clipping: the --full sizes fit a time-limited GPU session."""
    from rl_jax import sweep

    def programs(s):
        spec = sweep.SweepSpec.from_dict(dict(s, fuse="all"))
        return {c.static_key for c in sweep.fuse(spec, sweep.expand(spec))}

    assert len(programs(is_collapse.spec("full"))) == 1
    assert len(programs(kl_vs_clip.spec("full"))) == 1
    assert len(programs(gae_lambda.spec("full"))) == 1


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
