"""The benchmark suite's report: the tables the README shows are built from the steps' JSON."""

import importlib.util
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))


def _script(name):
    """``benchmarks/<name>.py`` as a module (benchmarks/ is no package)."""
    spec = importlib.util.spec_from_file_location(name, os.path.join(HERE, "..", "benchmarks", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_report_tables_speed_and_returns(tmp_path):
    speed = {"machine": "test box", "date": "2026-12-15", "config": {"num_envs": 2048}, "timesteps_per_run": 983040, "rounds": 2,
             "rl_jax_steady_sps": 15374.0, "brax_steady_sps": 15222.0, "ratio_rl_jax_over_brax": 1.01,
             "runs": {"rl_jax": [{"compile_s": 22.2}], "brax": [{}]}}
    returns = {"machine": "test box", "date": "2026-12-15", "timesteps_per_run": 1966080,
               "runs": {"rl_jax": [{"seed": s} for s in range(3)], "brax": [{"seed": s} for s in range(3)]},
               "across_seeds": {"rl_jax": {"mean": 990.5, "std": 13.4, "min": 971.5, "max": 1000.0},
                                "brax": {"mean": None, "std": None, "min": None, "max": None}}}
    physics = {"machine": "test box", "date": "2026-12-15",
               "rows": [{"env": "cartpole", "physics": "mjx", "num_envs": 64, "raw_sps": 303810.0, "batched_sps": 262394.0}]}
    for name, d in (("ppo_vs_brax_inverted_pendulum", speed), ("returns_ppo_vs_brax_inverted_pendulum", returns),
                    ("physics_classic", physics)):
        with open(tmp_path / f"{name}.json", "w") as f:
            json.dump(d, f)
    # an update-alone timing (no whole-trainer runs) is not a row of the comparison table
    with open(tmp_path / "sac_update_vs_brax_inverted_pendulum.json", "w") as f:
        json.dump({"machine": "test box", "date": "2026-12-15", "median_ms_per_update": {"rl_jax": 1.0, "brax": 1.1}}, f)
    text = _script("suite").report("cpu", str(tmp_path))
    assert "Machine: test box. Dates: 2026-12-15." in text
    # ... it is a table of its own (with no ratio recorded, that cell is a dash)
    comparisons = text.split("## rl_jax against brax's own trainers")[1].split("\n## ")[0]
    assert "sac_update_vs_brax" not in comparisons
    assert "| sac_update_vs_brax_inverted_pendulum | – | 1.00 | 1.10 | – |" in text
    assert "| ppo_vs_brax_inverted_pendulum | 2048 | 983,040 | 2 | 15,374 | 15,222 | **1.01** | 22.20 | – |" in text
    # a returns file is not mistaken for a speed comparison, and a trainer with no result shows a dash
    assert "| returns_ppo_vs_brax_inverted_pendulum | 1,966,080 | 3 | 990.5 ± 13.4 (971.5–1000.0) | – |" in text
    assert (tmp_path / "SUMMARY.md").read_text() == text
    # results of a second machine in the same folder: every row then names its own
    other = dict(speed, machine="NVIDIA H100 80GB HBM3 (gpu), host 16 cores", ratio_rl_jax_over_brax=1.99)
    with open(tmp_path / "ppo_vs_brax_ant.json", "w") as f:
        json.dump(other, f)
    text = _script("suite").report("gpu", str(tmp_path))
    assert "Machines: NVIDIA H100 80GB HBM3 (gpu), host 16 cores; test box (a table whose rows come from several of them names each row's)." in text
    assert "| ppo_vs_brax_ant | 2048 | 983,040 | 2 | 15,374 | 15,222 | **1.99** | 22.20 | – | NVIDIA H100 80GB HBM3 |" in text
    assert "| ppo_vs_brax_inverted_pendulum | 2048 | 983,040 | 2 | 15,374 | 15,222 | **1.01** | 22.20 | – | test box |" in text
    # a table whose rows all come from one machine has no machine column
    assert "| cartpole | mjx | 64 | 303,810 | 262,394 |\n" in text
    # a CPU's description keeps its model and drops only the core count
    other = dict(speed, machine="Intel(R) Xeon(R) Processor @ 2.00GHz (family 6 model 85), 2 cores, Linux")
    with open(tmp_path / "ppo_vs_brax_ant.json", "w") as f:
        json.dump(other, f)
    text = _script("suite").report("cpu", str(tmp_path))
    assert "| 22.20 | – | Intel(R) Xeon(R) Processor @ 2.00GHz (family 6 model 85) |" in text


def test_report_shows_a_dash_for_what_a_json_lacks(tmp_path):
    """Older JSON lack fields that later tables read (a config, a compile time, a trainer's runs):
    the cell shows "–" and the rest of the table is still built."""
    files = {"ppo_vs_brax_old": {"runs": {}},
             "returns_ppo_vs_brax_old": {"timesteps_per_run": 1000, "runs": {"rl_jax": [{}]},
                                         "across_seeds": {"rl_jax": {"mean": 12.0}}},
             "physics_old": {"rows": [{"env": "cartpole"}]},
             "native_ceiling_old": {"rows": [{"env": "cartpole", "num_envs": 64}]},
             "scaling_old": {"rows": [{"algo": "ppo", "sps": 1000.0}]},
             "multi_device_old": {"devices": {"1": {}}},
             "something_new": {}}
    for name, d in files.items():
        with open(tmp_path / f"{name}.json", "w") as f:
            json.dump(d, f)
    text = _script("suite").summary("cpu", str(tmp_path))
    assert "Machine: not recorded. Dates: not recorded." in text
    assert "| ppo_vs_brax_old | – | – | – | – | – | – | – |" in text
    assert "| returns_ppo_vs_brax_old | 1,000 | 1 | 12.0 | – |" in text
    assert "| cartpole | mjx | – | – | – |" in text
    assert "| cartpole | 64 | – | – | – | – | – |" in text
    assert "| scaling_old | ppo | – | – | – | 1,000 | – | – | – | – |" in text
    assert "| multi_device_old | ppo | – | – | 1 | – | – | – | – | – |" in text
    assert "| something_new | – | – | – |" in text  # an unknown kind of file is listed, not lost


def test_committed_benchmark_tables_match_the_results():
    """benchmarks/README.md, each results folder's SUMMARY.md and the README's results table are
    what benchmarks/report.py builds from the committed JSON (it only reads files: fast)."""
    report = _script("report")
    stale = report.stale()
    assert not stale, f"stale: {stale}; run python benchmarks/report.py"
    # the rows leave out the seed count that the README's intro states, so it must state it
    with open(os.path.join(HERE, "..", "README.md")) as f:
        intro = f.read().split(report.BEGIN)[0].split("## Results")[-1]
    assert f"over {report.SEEDS} seeds" in " ".join(intro.split())


def test_report_lists_the_first_commands_per_machine_from_their_files(tmp_path):
    """The README's line of first commands is read from each first_run JSON: the whole
    command's seconds and the evaluation's return, grouped by machine in the list's order; a
    missing file shows a dash instead of a figure."""
    report = _script("report")

    def first(folder, name, machine, wall, ret, **more):
        (tmp_path / folder).mkdir(exist_ok=True)
        (tmp_path / folder / name).write_text(json.dumps(dict(
            machine=machine, wall_s_whole_command=wall, summary={"env": name.split("_")[2].split(".")[0],
                                                                 "eval_return_mean": ret}, **more)))

    first("cpu", "first_run_hopper.json", "AMD EPYC (family 26 model 2), 2 cores, Linux", 85.7, 3656.4, backend="cpu")
    first("gpu", "first_run_ant_h100.json", "NVIDIA H100 80GB HBM3 (gpu), host 16 cores", 253, 2514.2, backend="gpu")
    line = report.first_runs(str(tmp_path), ["cpu/first_run_hopper.json", "gpu/first_run_ant_h100.json",
                                             "cpu/first_run_walker2d.json"])
    assert line.startswith(report._FIRST + ": ")
    assert "2-core CPU: hopper 86 s (3656); H100: ant 253 s (2514); –: walker2d – (–)." in line


def test_the_physics_tables_name_each_rows_file():
    """A physics ceiling's or native backend's row names the JSON it comes from, as the other
    tables' rows do, so a doc that cites "the native rows" can be followed to a file."""
    suite = _script("suite")
    data = {"physics_x": {"rows": [{"env": "ant", "physics": "native", "num_envs": 4096, "raw_sps": 1.0,
                                    "batched_sps": 2.0}]},
            "native_ceiling_y": {"rows": [{"env": "hopper", "num_envs": 8, "threads": 2}]}}
    lines = "\n".join(suite.tables(data, link=lambda k: f"[{k}](results/{k}.json)"))
    assert "| [physics_x](results/physics_x.json) | ant | native | 4096 |" in lines
    assert "| [native_ceiling_y](results/native_ceiling_y.json) | hopper | 8 | 2 |" in lines


def test_report_check_names_a_stale_table(tmp_path, capsys):
    report = _script("report")
    (tmp_path / "benchmarks" / "results" / "cpu").mkdir(parents=True)
    speed = {"machine": "test box, 2 cores, Linux", "date": "2026-12-15", "config": {"num_envs": 64},
             "rl_jax_steady_sps": 200.0, "brax_steady_sps": 100.0, "ratio_rl_jax_over_brax": 2.0, "runs": {}}
    result = tmp_path / "benchmarks" / "results" / "cpu" / "ppo_vs_brax_x.json"
    result.write_text(json.dumps(speed))
    (tmp_path / "benchmarks" / "README.md").write_text("# Benchmarks\n\nBy hand.\n\n" + report.MARK + "\n")
    (tmp_path / "README.md").write_text(f"# x\n\n{report.BEGIN}\n{report.END}\n\nMore by hand.\n")
    headlines = [("PPO, x", "cpu/ppo_vs_brax_x.json"), ("PPO, gone", "cpu/ppo_vs_brax_gone.json")]
    written = report.write(str(tmp_path), headlines)
    assert sorted(written) == ["README.md", "benchmarks/README.md", "benchmarks/results/cpu/SUMMARY.md"]
    assert report.stale(str(tmp_path), headlines) == [] and report.write(str(tmp_path), headlines) == []
    readme = (tmp_path / "README.md").read_text()
    assert readme.startswith(f"# x\n\n{report.BEGIN}\n") and readme.endswith(f"{report.END}\n\nMore by hand.\n")
    assert ("| [PPO, x](benchmarks/results/cpu/ppo_vs_brax_x.json): env steps/s | 2-core CPU | 200 | 100 | **2.00** |"
            in readme)
    assert "| [PPO, gone](benchmarks/results/cpu/ppo_vs_brax_gone.json): env steps/s | – | – | – | – |" in readme
    bench = (tmp_path / "benchmarks" / "README.md").read_text()
    assert bench.startswith("# Benchmarks\n\nBy hand.\n\n" + report.MARK)
    assert "| [ppo_vs_brax_x](results/cpu/ppo_vs_brax_x.json) | 64 | – | – | 200 | 100 | **2.00** | – | – | test box | 2026-12-15 |" in bench
    assert "generated at" not in bench.lower()
    # a result changes and the tables are not rebuilt: the check fails and names every stale file
    result.write_text(json.dumps(dict(speed, ratio_rl_jax_over_brax=1.5)))
    assert report.main(["--check", "--root", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    for rel in ("README.md", "benchmarks/README.md", "benchmarks/results/cpu/SUMMARY.md"):
        assert f"stale: {rel} differs" in err
    # a header whose marker line was deleted is refused, not overwritten
    (tmp_path / "benchmarks" / "README.md").write_text("# Benchmarks\n")
    with pytest.raises(SystemExit, match="benchmarks/README.md: the marker line is missing"):
        report.stale(str(tmp_path), headlines)


def test_report_names_each_machine_once_where_a_file_holds_runs_of_several(tmp_path):
    """A comparison resumed on another machine names both ("A; B"): the benchmarks README's list
    of machines shows each of them once."""
    report = _script("report")
    (tmp_path / "benchmarks" / "results" / "gpu").mkdir(parents=True)
    speed = {"date": "2026-12-15", "config": {}, "rl_jax_steady_sps": 2.0, "brax_steady_sps": 1.0, "runs": {}}
    for name, machine in (("a", "box A (gpu); box B (gpu)"), ("b", "box A (gpu)")):
        (tmp_path / "benchmarks" / "results" / "gpu" / f"ppo_vs_brax_{name}.json").write_text(
            json.dumps(dict(speed, machine=machine)))
    (tmp_path / "benchmarks" / "README.md").write_text("# Benchmarks\n\n" + report.MARK + "\n")
    (tmp_path / "README.md").write_text(f"# x\n\n{report.BEGIN}\n{report.END}\n")
    report.write(str(tmp_path), [])
    bench = (tmp_path / "benchmarks" / "README.md").read_text()
    assert "Machines, as the JSON names them: box A (gpu); box B (gpu).\n" in bench


def test_report_shows_brax_logging_and_every_side_of_a_comparison(tmp_path):
    """A comparison that timed more of our backends in its rounds (``sac_vs_brax.py --also native``)
    gets a row per side, each with its own ratio, and brax's logging setting is shown where recorded."""
    report, suite = _script("report"), _script("suite")
    runs = {"brax": [{"steady_sps": 100.0}], "rl_jax": [{"steady_sps": 99.0, "compile_s": 4.0}],
            "rl_jax_native": [{"steady_sps": 700.0, "compile_s": 2.0}, {"steady_sps": 720.0, "compile_s": 1.5}]}
    v = {"machine": "test box", "date": "2026-12-19", "config": {"num_envs": 128}, "timesteps_per_run": 1000,
         "rounds": 2, "brax_steady_sps": 100.0, "rl_jax_steady_sps": 99.0, "ratio_rl_jax_over_brax": 0.99,
         "ratios_over_brax": {"rl_jax": 0.99, "rl_jax_native": 7.1}, "settings": {"brax_log_training_metrics": False},
         "runs": runs}
    lines = suite.tables({"sac_vs_brax_x": v})
    assert "| sac_vs_brax_x | 128 | 1,000 | 2 | 99.00 | 100 | **0.99** | 4.00 | off |" in lines
    assert "| sac_vs_brax_x (rl_jax_native) | 128 | 1,000 | 2 | 710 | 100 | **7.10** | 1.50 | off |" in lines
    (tmp_path / "benchmarks" / "results" / "gpu").mkdir(parents=True)
    (tmp_path / "benchmarks" / "results" / "gpu" / "sac_vs_brax_x.json").write_text(json.dumps(v))
    table = report.headline_table(str(tmp_path / "benchmarks" / "results"),
                                  [("SAC, x", "gpu/sac_vs_brax_x.json"), ("native", "gpu/sac_vs_brax_x.json", "rl_jax_native")])
    assert "| 99.00 | 100 | **0.99** |" in table and "| 710 | 100 | **7.10** |" in table


def test_report_counts_each_trainers_seeds_where_they_differ():
    """A run of brax's trainer alone (``returns_vs_brax.py --trainers brax``) has seeds of brax's
    and none of ours: the table says so rather than showing 0 seeds beside brax's figure."""
    suite = _script("suite")
    both = {"machine": "box", "timesteps_per_run": 1000, "runs": {"brax": [{}, {}], "rl_jax": [{}, {}]},
            "across_seeds": {"brax": {"mean": 1.0, "std": 0.0, "min": 1.0, "max": 1.0},
                             "rl_jax": {"mean": 2.0, "std": 0.0, "min": 2.0, "max": 2.0}}}
    alone = {**both, "runs": {"brax": [{}], "rl_jax": []},
             "across_seeds": {"brax": both["across_seeds"]["brax"], "rl_jax": {"mean": None}}}
    fewer = {**both, "runs": {"brax": [{}, {}, {}], "rl_jax": [{}, {}]}}
    lines = suite.tables({"returns_ppo_vs_brax_both": both, "returns_ppo_vs_brax_alone": alone,
                          "returns_ppo_vs_brax_fewer": fewer})
    assert any(line.startswith("| returns_ppo_vs_brax_both | 1,000 | 2 |") for line in lines)
    assert any(line.startswith("| returns_ppo_vs_brax_alone | 1,000 | rl_jax 0, brax 1 | – |") for line in lines)
    assert any(line.startswith("| returns_ppo_vs_brax_fewer | 1,000 | rl_jax 2, brax 3 |") for line in lines)


def test_gpu_run_bundles_its_logs_and_refuses_an_unknown_mode(tmp_path):
    """The device tool returns at most 8 files: gpu_run.sh packs its logs and gpu.txt into one
    archive, so that they leave the results their room; a mode it does not know ends the call
    with a message before any mode runs (a known one before it would spend the GPU's time)."""
    import subprocess
    import tarfile

    root = os.path.join(HERE, "..")
    done = subprocess.run(["bash", "benchmarks/gpu_run.sh", "full:is_collapse", "no_such_mode"], cwd=root,
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, "LOCAL": "1", "OUT": str(tmp_path), "FULL_SIZE": "tiny"})
    assert done.returncode == 2 and "unknown mode no_such_mode" in done.stdout
    assert "is_collapse" not in done.stdout + done.stderr  # full:is_collapse never started
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs.tgz"]
    with tarfile.open(tmp_path / "logs.tgz") as tar:
        assert sorted(os.path.basename(n) for n in tar.getnames() if n != ".") == ["gpu.txt", "skipped.log"]


def test_suite_steps_are_well_formed():
    suite = _script("suite")
    for machine in ("cpu", "gpu"):
        steps = suite.steps_for(machine, None, False)
        names = [n for n, _, _ in steps]
        assert len(names) == len(set(names))
        for name, argv, limit in steps:
            assert os.path.isfile(argv[0]), argv[0]
            assert limit > 0 and "--out" not in argv  # the suite adds --out itself
    assert suite.steps_for("gpu", 4, False)[0][0] == "returns_ppo_vs_brax_ant"


@pytest.mark.optimized  # a profile of the program users run: which fused ops take the time
def test_trace_summary_names_the_ops_that_take_the_time(tmp_path):
    import jax
    import jax.numpy as jnp

    spec = importlib.util.spec_from_file_location("trace_summary", os.path.join(HERE, "..", "benchmarks", "trace_summary.py"))
    trace_summary = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(trace_summary)

    def body(x, _):
        return jnp.tanh(x @ x) * 0.5, None

    looped = jax.jit(lambda x: jax.lax.scan(body, x, None, length=4)[0].sum())  # matmuls inside a while loop
    x = jnp.ones((384, 384), jnp.float32)
    looped(x).block_until_ready()
    with trace_summary.traced(str(tmp_path)):
        for _ in range(3):
            looped(x).block_until_ready()
    rows = trace_summary.summarize(str(tmp_path), top=10)
    assert rows and all(r["count"] >= 1 and r["ms"] > 0 for r in rows)
    names = [r["name"] for r in rows]
    # runtime wrappers and the while loop that encloses the matmuls are not counted beside them
    assert not any(n.startswith(("$", "PjitFunction", "Wait for", "ThreadpoolListener", "while")) for n in names), names
    assert [r["ms"] for r in rows] == sorted((r["ms"] for r in rows), reverse=True)
    top = rows[0]
    assert ("dot" in top["name"] or "fusion" in top["name"]) and top["share"] > 0.5, rows
    assert top["count"] % 12 == 0  # 4 steps per call, 3 calls


def test_learner_variants_runs_each_variant_and_keeps_repeats(tmp_path, monkeypatch, capsys):
    """The GPU learner probe (gpu_run.sh learner) at a tiny size: the trainer's update under a
    patched optimizer, with its scans unrolled, and the floor compile and run, and a repeated variant is kept beside the
    first instead of overwriting it (what a scarce GPU call must not find broken)."""
    import sys
    from rl_jax import ppo
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("learner_variants")
    adam, scan = ppo._optimizer, jax.lax.scan
    out = tmp_path / "lv.json"
    monkeypatch.setattr(sys, "argv", ["learner_variants.py", "--num-envs", "8", "--rollout-length", "10",
                                      "--minibatches", "2", "--epochs", "1", "--obs-size", "3", "--action-size", "2",
                                      "--variants", "flat_adam,unroll,floor,floor", "--out", str(out)])
    result = mod.main()
    times = result["update_s"]
    assert list(times) == ["flat_adam", "unroll", "floor", "floor#2"]
    assert all(v["s"] > 0 and v["compile_s"] > 0 for v in times.values())
    # unrolled 8 steps per iteration, the epoch scan (1 step) and the minibatch scan (2) lose their loops
    assert times["unroll"]["while_loops"] < times["flat_adam"]["while_loops"]
    assert jax.lax.scan is scan  # the unroll patch is undone
    assert json.loads(out.read_text())["update_s"].keys() == result["update_s"].keys()
    assert ppo._optimizer is adam  # the flat-Adam patch is undone
    monkeypatch.setattr(sys, "argv", ["learner_variants.py", "--variants", "base,nope"])
    with pytest.raises(SystemExit):
        mod.main()
    assert "--variants: unknown ['nope']" in capsys.readouterr().err


def test_sac_update_vs_brax_times_two_real_updates(tmp_path, monkeypatch, capsys):
    """The update-alone comparison at tiny widths: each side's scan really trains (the critics,
    the actor, the temperature and the target critics all move),
    so neither side's time is that of a step XLA could drop, and the JSON holds both times."""
    import sys
    import numpy as np
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("sac_update_vs_brax")
    monkeypatch.setattr(mod.sac_vs_brax, "HIDDEN", (8, 8))
    c = mod.sac_vs_brax.CONFIG
    data = mod.batches(jax.random.key(0), 3, 16, 3, 2)
    moved = lambda a, b: not all(np.allclose(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))  # noqa: E731
    init, run = mod.ours(c, 3, 2)
    s0 = init(jax.random.key(1))
    s1 = jax.jit(run)(s0, data, jax.random.key(2))
    for f in ("actor_params", "critic_params", "target_critic_params", "log_alpha"):
        assert moved(getattr(s0, f), getattr(s1, f)), f
    assert int(s1.num_updates) == 3
    init, run = mod.brax_side(c, 3, 2)
    b0 = init(jax.random.key(1))
    b1 = jax.jit(run)(b0, data, jax.random.key(2))
    for f in ("policy", "q", "target_q", "log_alpha"):
        assert moved(b0[f], b1[f]), f
        assert all(np.isfinite(x).all() for x in jax.tree_util.tree_leaves(b1[f])), f
    out = tmp_path / "u.json"
    monkeypatch.setattr(sys, "argv", ["sac_update_vs_brax.py", "--obs-size", "3", "--action-size", "2", "--batch-size",
                                      "16", "--updates", "2", "--rounds", "2", "--out", str(out)])
    import time as _time
    day_before = _time.strftime("%Y-%m-%d", _time.gmtime())
    mod.main()
    r = json.loads(out.read_text())
    assert len(r["ms_per_update"]["rl_jax"]) == len(r["ms_per_update"]["brax"]) == 2
    assert r["ratio_brax_time_over_rl_jax"] == pytest.approx(r["median_ms_per_update"]["brax"] / r["median_ms_per_update"]["rl_jax"])
    # the package versions the figures came from (the machine's mujoco changed between two days' runs)
    from importlib import metadata
    assert r["versions"]["jax"] == jax.__version__ and r["versions"]["mujoco"] == metadata.version("mujoco")
    assert r["versions"]["brax"] == metadata.version("brax")
    # and the rest of brax_compat.meta(), which every benchmark spreads into its JSON: the report reads
    # machine and date from each file
    assert f"{os.cpu_count()} cores" in r["machine"]
    assert r["backend"] == jax.default_backend()
    assert r["date"] in (day_before, _time.strftime("%Y-%m-%d", _time.gmtime()))  # UTC, even across midnight
    assert r["hidden"] == [8, 8]
    monkeypatch.setattr(sys, "argv", ["sac_update_vs_brax.py", "--rounds", "0"])
    with pytest.raises(SystemExit):
        mod.main()
    assert "--rounds must be >= 1, got 0" in capsys.readouterr().err


def test_multi_device_sac_with_returns_on_two_forced_cpu_devices(tmp_path):
    """benchmarks/multi_device.py (issue 8's run, for when a multi-GPU machine is lent) at a tiny
    size on two forced host devices: SAC's throughput rows, and the return at equal env steps.
    Under strong scaling both device counts train the same configuration from the same seeds,
    so their evaluation returns agree to float rounding (a run on the wrong half of the batch
    or from another seed would not)."""
    import subprocess
    import sys

    out = tmp_path / "md.json"
    argv = [sys.executable, os.path.join(HERE, "..", "benchmarks", "multi_device.py"), "--algo", "sac",
            "--env", "pendulum", "--devices", "1,2", "--force-cpu-devices", "2", "--num-envs", "8",
            "--scaling", "strong", "--iterations", "16", "--calls", "1", "--rounds", "1", "--seeds", "2",
            "--eval-timesteps", "768", "--episodes", "4", "--out", str(out)]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["algo"] == "sac" and res["forced_cpu_devices"] == 2 and res["scaling"] == "strong"
    one, two = res["devices"]["1"], res["devices"]["2"]
    assert one["num_envs"] == two["num_envs"] == 8 and one["config"] == two["config"]  # strong: the same config
    assert one["config"]["buffer_capacity"] % 8 == 0 and one["config"]["batch_size"] == 256
    assert two["steps_per_second"] > 0 and two["compile_s"] > 0 and len(two["rounds_sps"]) == 1
    # the trained states' own counters: 96 iterations of 8 envs; updates start in the 64th, whose
    # transitions fill the buffer to max(batch 256, warm-up 512), so 33 iterations of 2 updates
    for row in (one, two):
        assert [(r["env_steps"], r["updates"]) for r in row["returns"]] == [(768, 66), (768, 66)]
    # Two devices sum the gradients in another order, so the trained policies differ by float32
    # rounding: about 1e-7 relative per update, grown over 66 updates (1e-4 leaves a margin),
    # where another seed's training differs by far more. The evaluation return goes through the
    # dynamics, which can amplify that rounding to any size; what rounding cannot do is take a
    # seed's return nearer the other seed's than its own.
    import numpy as np
    p1, p2 = [np.array(r["policy_sample"]) for r in one["returns"]], [np.array(r["policy_sample"]) for r in two["returns"]]
    for a, b in zip(p1, p2):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    assert not np.allclose(p1[0], p1[1], rtol=1e-2, atol=1e-4)  # the seeds' trainings differ
    r1, r2 = [r["eval_return"] for r in one["returns"]], [r["eval_return"] for r in two["returns"]]
    assert r1[0] != r1[1]  # the seeds differ
    for k in (0, 1):
        assert abs(r2[k] - r1[k]) < abs(r2[k] - r1[1 - k]), (r1, r2)
    assert abs(one["return_mean"] - sum(r1) / 2) < 1e-6


def test_multi_device_refuses_bad_arguments_before_starting(capsys):
    mod = _script("multi_device")
    for argv, message in ((["--algo", "sac", "--config", "ant"], "--config: 'ant' is not a sac configuration"),
                          (["--seeds", "3"], "--seeds and --eval-timesteps: give both"),
                          (["--devices", "1,1"], "--devices: distinct positive integers"),
                          (["--config", "ant", "--num-envs", "64"], "--num-envs: only for --config small"),
                          (["--algo", "sac", "--hidden", "32"], "--hidden: only for the small PPO"),
                          (["--force-cpu-devices", "-1"], "--force-cpu-devices: 0")):
        with pytest.raises(SystemExit):
            mod.parse(argv)
        assert message in capsys.readouterr().err, argv
    args = mod.parse(["--algo", "sac"])
    assert args.iterations == 50 and args.counts == [1, 2]
    # checks that need the built configs, still before anything compiles
    base = ["--algo", "sac", "--env", "pendulum", "--devices", "1", "--seeds", "1"]
    for extra, message in ((["--eval-timesteps", "100"], "must be a multiple of the env steps per call on 1 device"),
                           (["--eval-timesteps", "800"], "end before SAC's first update")):
        with pytest.raises(SystemExit) as e:
            mod.main(base + extra)
        assert message in str(e.value), (extra, e.value)


def test_a_run_names_the_commit_its_training_code_matches(tmp_path, monkeypatch):
    """``commit()`` on a checkout whose training code differs from HEAD records a digest of that
    code, and ``find_commit`` finds the first commit with the same code, the device's case: an
    old HEAD under a newer tree, a file added since counting as a change. Files outside the
    training code do not count, and odd file names hash as on the commit."""
    import subprocess

    mod = _script("returns")
    repo = tmp_path / "repo"
    (repo / "rl_jax").mkdir(parents=True)
    (repo / "benchmarks").mkdir()
    monkeypatch.setattr(mod, "HERE", str(repo / "benchmarks"))

    def git(*a):
        subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", *a], check=True,
                       capture_output=True)

    def commit(message):
        git("add", "-A")
        git("commit", "-q", "-m", message)
        return mod.commit()

    (repo / "rl_jax" / "a b.py").write_text("x = 1\n")
    (repo / "rl_jax" / "ü.py").write_text("u = 1\n")
    git("init", "-q")
    first = commit("one")
    assert "+" not in first and mod.code_digest() == mod.code_digest("HEAD")
    (repo / "results.json").write_text("{}")  # not training code
    assert mod.commit() == first
    second = commit("results only")  # the same training code
    (repo / "rl_jax" / "b.py").write_text("y = 1\n")  # only a file not yet added: a change
    head, digest = mod.commit().split("+dirty:")
    assert head == second and digest != mod.code_digest("HEAD") and mod.find_commit(digest) is None
    (repo / "rl_jax" / "a b.py").write_text("x = 2\n")
    digest = mod.commit().split("+dirty:")[1]
    third = commit("two")
    (repo / "README").write_text("docs")
    commit("docs only")
    assert mod.find_commit(digest) == third  # the first commit with that code, not the newest
    assert mod.find_commit(mod.code_digest(second)) == first
    assert mod.commit(("README",)).split("+")[0] == mod.commit() and "+" not in mod.commit(("README",))
    (repo / "README").write_text("changed")
    assert "+dirty:" in mod.commit(("README",)) and "+" not in mod.commit()  # a script's own code counts


def test_returns_trains_seeds_and_tables_them_beside_the_zoo(tmp_path, capsys):
    """benchmarks/returns.py at a tiny size: every seed trained and evaluated, the statistics
    are those of the per-seed returns; a second call trains nothing, and a run spread over
    sessions gets its finished seeds from the JSON alone (a fresh --data folder, as on another
    machine) and trains only the seed it lacks, on its own."""
    import numpy as np

    mod = _script("returns")
    # an override is the value it spells, whichever way --set spells it
    fields = {"policy_hidden": "(256, 256)", "learning_rate": "0.0003", "lr_schedule": "linear"}
    assert mod.resolved(fields, {"policy_hidden": "[256, 256]", "learning_rate": "3e-4"}) == mod.resolved(fields, {})
    assert mod.resolved(fields, {"learning_rate": "1e-4"}) != mod.resolved(fields, {})
    out = tmp_path / "r.json"
    argv = ["--algo", "ppo", "--preset", "quick", "--env", "hopper", "--timesteps", "64", "--seeds", "3",
            "--episodes", "2", "--set", "num_envs=2", "--set", "rollout_length=8", "--set", "num_minibatches=2",
            "--set", "policy_hidden=(8,)", "--set", "value_hidden=(8,)", "--set", "env.episode_length=20",
            "--data", str(tmp_path / "data"), "--out", str(out)]
    assert mod.main(argv) == 0
    (row,) = json.loads(out.read_text())["rows"]
    per_seed = row["per_seed_eval_return"]
    assert len(per_seed) == 3 and len(set(per_seed)) == 3  # three seeds, three trainings
    assert row["env_steps"] == 64  # 4 whole iterations of 2 envs × 8 steps
    assert row["mean"] == pytest.approx(np.mean(per_seed)) and row["min"] == min(per_seed) and row["zoo"] == 2410
    assert [r["seed"] for r in row["per_seed"]] == [0, 1, 2] and row["per_seed"][0]["curve"]["env_steps"][-1] == 64
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| hopper | 3 |" in (tmp_path / "r.md").read_text() and "| 2410 | no |" in (tmp_path / "r.md").read_text()
    capsys.readouterr()
    assert mod.main(argv) == 0
    assert "3 seeds finished earlier" in capsys.readouterr().out
    assert json.loads(out.read_text())["rows"][0]["per_seed"] == row["per_seed"]  # nothing retrained

    fresh = argv[:argv.index("--data")] + ["--data", str(tmp_path / "elsewhere"), "--out", str(out)]
    assert mod.main(fresh + ["--seeds", "4", "--chunk-size", "1"]) == 0
    assert "over 4 of 4 seeds" in capsys.readouterr().out
    (longer,) = json.loads(out.read_text())["rows"]
    assert longer["per_seed"][:3] == row["per_seed"] and longer["seeds"] == 4
    assert longer["mean"] == pytest.approx(np.mean(longer["per_seed_eval_return"]))
    assert len(list((tmp_path / "elsewhere").rglob("result.json"))) == 2  # seed 3's and its configuration's
    # one seed at a time, the file is written after each: a session ending mid-task keeps them
    saved = []
    real = mod.ResultsFile.put
    try:
        mod.ResultsFile.put = lambda self, row: (saved.append(row["seeds"]), real(self, row))
        assert mod.main(fresh + ["--seeds", "6", "--chunk-size", "1"]) == 0
    finally:
        mod.ResultsFile.put = real
    assert saved == [5, 6, 6]  # after seed 4, after seed 5, and the task's end
    # another configuration's row is not mixed into: it starts over
    same = mod.Task("ppo", "hopper", "quick", 64, 6, 2, longer["overrides"], mod.preset_fields("ppo", "quick", "hopper"))
    assert len(mod.earlier_records(mod.load_rows(str(out)), same, str(out), print)) == 6
    # the same values reached through a task's entry instead of an override are the same configuration
    entry = same._replace(preset_fields=dict(same.preset_fields, num_envs="2"),
                          overrides={k: v for k, v in same.overrides.items() if k != "num_envs"})
    assert len(mod.earlier_records(mod.load_rows(str(out)), entry, str(out), print)) == 6
    # the backend this machine's default stands for is the same physics
    assert len(mod.earlier_records(mod.load_rows(str(out)), same._replace(backend=same.physics_backend()), str(out),
                                   print)) == 6
    # a budget that ends at the same whole iteration (4 of 2 envs × 8 steps) trains the same run
    assert len(mod.earlier_records(mod.load_rows(str(out)), same._replace(timesteps=70), str(out), print)) == 6
    for other in (same._replace(episodes=3), same._replace(preset_fields=dict(same.preset_fields, gamma="0.9")),
                  same._replace(timesteps=80),
                  same._replace(backend={"native": "mjx", "mjx": "native"}[same.physics_backend()])):
        assert mod.earlier_records(mod.load_rows(str(out)), other, str(out), print) == {}
        assert "another configuration's row; it is replaced" in capsys.readouterr().out
    # a row from before rows recorded the preset's values: its seeds are not taken as this configuration's
    older = [{k: v for k, v in r.items() if k != "preset_fields"} for r in mod.load_rows(str(out))]
    assert mod.earlier_records(older, same, str(out), print) == {}


def test_report_tables_returns_beside_the_zoo_a_row_per_task(tmp_path):
    """returns.py's files (a row per task) get a row per task in benchmarks/README.md's table and
    in the README's, each with the IQM over the zoo's figure."""
    report, suite = _script("report"), _script("suite")
    row = {"env": "hopper", "algo": "ppo", "preset": "classic", "env_steps": 999_424, "seeds": 5, "iqm": 2600.4,
           "mean": 2500.2, "std": 300.0, "min": 2000.0, "max": 3000.0, "zoo": 2410}
    v = {"machine": "test box, 2 cores, x86_64", "date": "2026-12-20", "backend": "cpu", "rows": [row, dict(row, env="humanoid", zoo=None)]}
    lines = suite.tables({"returns_ppo_classic": v})
    assert "| returns_ppo_classic | ppo | classic | hopper | 999,424 | 5 | 2600 | 2500 ± 300 | 2000–3000 | 2410 | yes |" in lines
    assert any(line.startswith("| returns_ppo_classic | ppo | classic | humanoid |") and line.endswith("| – | – |")
               for line in lines)
    # a run spread over sessions: its finished seeds of those asked, nothing for a task with none yet
    partial = {"rows": [dict(row, seeds=2, seeds_requested=5), {"env": "ant", "algo": "ppo", "preset": "classic",
                                                               "seeds": 0, "seeds_requested": 5, "zoo": 1327}]}
    lines = suite.tables({"returns_ppo_classic": dict(v, **partial)})
    assert any("| hopper | 999,424 | 2 of 5 | 2600 |" in line and line.endswith("| 2410 | – |") for line in lines)
    assert not any("| ant |" in line for line in lines)
    (tmp_path / "cpu").mkdir()
    (tmp_path / "cpu" / "returns_ppo_classic.json").write_text(json.dumps(v))
    (tmp_path / "cpu" / "partial.json").write_text(json.dumps(dict(v, **partial)))
    short = report.headline_table(str(tmp_path), [("PPO classic", "cpu/partial.json")])
    assert "2 of 5 seeds" in short and "| 2410 (zoo) |  |" in short  # no ratio on part of the seeds
    table = report.headline_table(str(tmp_path), [("PPO classic", "cpu/returns_ppo_classic.json")])
    assert "| 2600 (2500 ± 300) | 2410 (zoo) | **1.08** |" in table
    # at the seeds the README's intro states a row names none; another count it names
    assert "return at 999,424 env steps | 2-core CPU |" in table
    (tmp_path / "cpu" / "three.json").write_text(json.dumps(dict(v, rows=[dict(row, seeds=3)])))
    three = report.headline_table(str(tmp_path), [("PPO classic", "cpu/three.json")])
    assert "return at 999,424 env steps, 3 seeds | 2-core CPU |" in three
    assert "[PPO classic, `humanoid`]" in table


def test_report_gives_the_iqm_of_a_comparison_with_brax_over_four_or_more_seeds(tmp_path):
    """A returns comparison against brax's trainer shows each trainer's IQM beside its mean and
    std, and the IQMs' ratio, where each has four or more seeds (with fewer, the IQM is the
    mean and the row stays as it was)."""
    report, suite = _script("report"), _script("suite")

    def side(rets):
        return [{"seed": i, "eval_return": r} for i, r in enumerate(rets)]

    ours, brax = [2592.0, 3733.0, 3981.0, 4061.0, 4937.0], [3094.0, 3256.0, 4893.0, 5044.0, 6583.0]
    v = {"machine": "test box", "date": "2026-12-24", "timesteps_per_run": 1000,
         "runs": {"rl_jax": side(ours), "brax": side(brax)},
         "across_seeds": {"rl_jax": {"mean": 3860.8, "std": 753.5, "min": 2592.0, "max": 4937.0},
                          "brax": {"mean": 4574.0, "std": 1287.6, "min": 3094.0, "max": 6583.0}}}
    few = dict(v, runs={"rl_jax": side(ours[:3]), "brax": side(brax[:3])})
    (tmp_path / "gpu").mkdir()
    for name, d in (("five", v), ("three", few)):
        (tmp_path / "gpu" / f"returns_ppo_vs_brax_{name}.json").write_text(json.dumps(d))
    table = report.headline_table(str(tmp_path), [("five", "gpu/returns_ppo_vs_brax_five.json"),
                                                  ("three", "gpu/returns_ppo_vs_brax_three.json")])
    # IQMs (the middle three of five): 3925 and 4398
    assert "| 3925 (3861 ± 754) | 4398 (4574 ± 1288) | **0.89** |" in table
    # five seeds a side, as the README's intro states, are not named; three, or unequal sides, are
    assert "env steps | test box |" in table and "env steps, 3 seeds | test box |" in table
    (tmp_path / "gpu" / "returns_ppo_vs_brax_uneven.json").write_text(
        json.dumps(dict(v, runs={"rl_jax": side(ours), "brax": side(brax[:3])})))
    uneven = report.headline_table(str(tmp_path), [("uneven", "gpu/returns_ppo_vs_brax_uneven.json")])
    assert "env steps, 5 seeds (brax's: 3) | test box |" in uneven
    assert "| 3861 ± 754 | 4574 ± 1288 |  |" in table
    lines = "\n".join(suite.tables({"returns_ppo_vs_brax_five": v}))
    assert "| IQM 3925.0, 3860.8 ± 753.5 (2592.0–4937.0) | IQM 4397.7, 4574.0 ± 1287.6 (3094.0–6583.0) |" in lines


def test_returns_vs_brax_goes_on_from_the_seeds_its_out_holds(tmp_path, monkeypatch):
    """A GPU call ends before all seeds of brax's trainer finish: the next call, given the same
    ``--out``, trains only the seeds it lacks, and a file of another comparison is not mixed in."""
    import sys
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    trained = []

    def fake_brax(algo, env_name, c, timesteps, seed):
        trained.append(seed)
        return (lambda params, obs: obs), None, 1.0, {}

    monkeypatch.setattr(mod, "train_brax", fake_brax)
    monkeypatch.setattr(mod.evaluation, "evaluate", lambda *a, **k: {"return": [float(len(trained))]})
    out = tmp_path / "r.json"

    def main(*flags):
        monkeypatch.setattr(sys, "argv", ["returns_vs_brax.py", "--trainers", "brax", "--out", str(out), *flags])
        mod.main()
        return json.loads(out.read_text())

    first = main("--seeds", "1")
    assert [r["seed"] for r in first["runs"]["brax"]] == [0]
    first["runs"]["brax"][0]["machine"] = "another box"  # as if an earlier call ran on another card
    out.write_text(json.dumps(first))
    kept = main("--seeds", "3", "--vmap-seeds", "2")  # (groups of our seeds; brax's one by one)
    assert trained == [0, 1, 2]  # seed 0 not again
    assert [r["seed"] for r in kept["runs"]["brax"]] == [0, 1, 2]
    assert kept["across_seeds"]["brax"]["mean"] == 2.0
    here = kept["runs"]["brax"][1]["machine"]
    assert kept["machine"] == "; ".join(sorted({"another box", here}))  # the file names both
    before = out.read_text()
    with pytest.raises(SystemExit):  # another comparison: refused, the file as it was
        main("--seeds", "1", "--timesteps", "163840")
    assert trained == [0, 1, 2] and out.read_text() == before
    # a comparison with a change of ours: brax's seeds may come in calls of their own, which name
    # the change so as to go on from its file
    other = tmp_path / "changed.json"
    main("--seeds", "1", "--ours-set", "adam_eps=1e-8", "--out", str(other))
    assert json.loads(other.read_text())["ours_changes"] == {"adam_eps": "1e-08"} and trained == [0, 1, 2, 0]
    main("--seeds", "2", "--ours-set", "adam_eps=1e-8", "--out", str(other))
    assert trained == [0, 1, 2, 0, 1] and len(json.loads(other.read_text())["runs"]["brax"]) == 2


def test_returns_vs_brax_starts_no_run_that_would_end_past_max_seconds(tmp_path, monkeypatch, capsys):
    """--max-seconds: a run is started only where the longest of its kind timed so far would end
    in time (a GPU call's last minutes are not spent on a run cut short); a kind never timed is
    started, and the call ends cleanly with the seeds it finished."""
    import sys
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    now, trained = [0.0], []

    def fake_brax(algo, env_name, c, timesteps, seed):
        trained.append(("brax", seed))
        now[0] += 50.0
        return (lambda params, obs: obs), None, 50.0, {}

    def fake_ours(algo, env, c, timesteps, seeds, ours):
        trained.append(("rl_jax", tuple(seeds)))
        now[0] += 30.0
        return (lambda params, obs: obs), [None] * len(seeds), 30.0, timesteps, [{} for _ in seeds]

    monkeypatch.setattr(mod, "train_brax", fake_brax)
    monkeypatch.setattr(mod, "train_ours", fake_ours)
    monkeypatch.setattr(mod.time, "perf_counter", lambda: now[0])
    monkeypatch.setattr(mod.evaluation, "evaluate", lambda *a, **k: {"return": [1.0]})
    out = tmp_path / "r.json"

    def main(*flags):
        monkeypatch.setattr(sys, "argv", ["returns_vs_brax.py", "--out", str(out), *flags])
        mod.main()
        return json.loads(out.read_text()), capsys.readouterr().out

    main("--seeds", "1", "--max-seconds", "10")  # neither timed yet: both start
    assert trained == [("brax", 0), ("rl_jax", (0,))]
    kept, said = main("--seeds", "3", "--max-seconds", "40")  # brax's 50 s do not fit: the trainers alternate
    assert trained == [("brax", 0), ("rl_jax", (0,))] and len(kept["runs"]["rl_jax"]) == 1
    assert "brax's next run not started (1 seed(s) to a program took up to 50 s, 40 s are left)" in said
    assert "(1 of 3 seeds)" in said
    kept["runs"]["brax"][0]["machine"] = "another box"  # timed on another card: no estimate here
    out.write_text(json.dumps(kept))
    kept, _ = main("--seeds", "2", "--max-seconds", "40", "--trainers", "brax")
    assert trained[2:] == [("brax", 1)] and len(kept["runs"]["brax"]) == 2
    del trained[2]
    kept, said = main("--seeds", "4", "--max-seconds", "70", "--trainers", "rl_jax")  # 30 s, then 30 s, then 10 left
    assert trained[2:] == [("rl_jax", (1,)), ("rl_jax", (2,))] and len(kept["runs"]["rl_jax"]) == 3
    assert "rl_jax's next run not started" in said
    main("--seeds", "5", "--vmap-seeds", "2", "--max-seconds", "1", "--trainers", "rl_jax")  # 2 to a program: untimed
    assert trained[4:] == [("rl_jax", (3, 4))]


def test_returns_vs_brax_groups_the_seeds_it_lacks_among_themselves(tmp_path, monkeypatch, capsys):
    """A file holds our seeds 0 and 1: ``--seeds 5 --vmap-seeds 3`` trains 2, 3 and 4 in one
    program (grouping all five seeds would train 2 alone, then 3 and 4). On a fresh file brax's
    seeds alternate with ours' groups. A PPO run's env steps are whole training steps."""
    import sys
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    order = []

    def fake_ours(algo, env, c, timesteps, seeds, ours):
        order.append(list(seeds))
        return (lambda params, obs: obs), [None] * len(seeds), 1.0, timesteps, [{} for _ in seeds]

    def fake_brax(algo, env_name, c, timesteps, seed):
        order.append(seed)
        return (lambda params, obs: obs), None, 1.0, {}

    monkeypatch.setattr(mod, "train_ours", fake_ours)
    monkeypatch.setattr(mod, "train_brax", fake_brax)
    monkeypatch.setattr(mod.evaluation, "evaluate", lambda *a, **k: {"return": [1.0]})
    out = tmp_path / "r.json"

    def main(*flags):
        monkeypatch.setattr(sys, "argv", ["returns_vs_brax.py", "--out", str(out), "--timesteps", "163840", *flags])
        mod.main()
        return json.loads(out.read_text())

    main("--seeds", "2", "--trainers", "rl_jax", "--vmap-seeds", "2")
    assert order == [[0, 1]]
    order.clear()
    done = main("--seeds", "5", "--vmap-seeds", "3")
    assert order == [0, 1, 2, 3, 4, [2, 3, 4]]  # brax's seeds up to the group's last, then the group
    assert sorted(r["seed"] for r in done["runs"]["rl_jax"]) == [0, 1, 2, 3, 4]
    assert [r["seeds_in_program"] for r in done["runs"]["rl_jax"]] == [2, 2, 3, 3, 3]
    assert mod._groups([0, 1, 2, 3, 4], 2) == [[0, 1], [2, 3], [4]] and mod._groups([], 2) == []
    out.unlink()
    order.clear()
    main("--seeds", "4", "--vmap-seeds", "2")  # a fresh file: brax's seeds of each group, then ours
    assert order == [0, 1, [0, 1], 2, 3, [2, 3]]
    with pytest.raises(SystemExit):  # (inverted_pendulum's training step is 163,840 env steps)
        monkeypatch.setattr(sys, "argv", ["returns_vs_brax.py", "--out", str(out), "--timesteps", "200000"])
        mod.main()
    assert "not a multiple of it (the nearest: 163,840, 327,680)" in capsys.readouterr().err
    for flags, says in ((["--timesteps", "0"], "--timesteps must be positive; got 0"),
                        (["--algo", "sac", "--timesteps", "8000"], "SAC needs more than its 8,192 prefill env steps")):
        with pytest.raises(SystemExit):  # before anything trains
            monkeypatch.setattr(sys, "argv", ["returns_vs_brax.py", "--out", str(out), *flags])
            mod.main()
        assert says in capsys.readouterr().err and order == [0, 1, [0, 1], 2, 3, [2, 3]]
    out.unlink()
    scored = []

    def cut(*a, **k):  # the call's time runs out inside the second seed's evaluation
        scored.append(1)
        if len(scored) == 2:
            raise KeyboardInterrupt
        return {"return": [1.0]}

    monkeypatch.setattr(mod.evaluation, "evaluate", cut)
    with pytest.raises(KeyboardInterrupt):
        main("--seeds", "2", "--trainers", "rl_jax", "--vmap-seeds", "2")
    kept = json.loads(out.read_text())["runs"]["rl_jax"]  # the seed scored before the cut is kept
    assert [r["seed"] for r in kept] == [0] and kept[0]["eval_s"] >= 0


def test_returns_vs_brax_keeps_a_diverged_seed_and_scores_the_others(tmp_path, monkeypatch, capsys):
    """One of three vmapped seeds went NaN: the other two are still evaluated and written, the
    diverged one is kept with no return and counted, not averaged in, and the tables say so."""
    import sys
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod, suite, report = _script("returns_vs_brax"), _script("suite"), _script("report")

    def fake_ours(algo, env, c, timesteps, seeds, ours):
        return (lambda params, obs: obs), list(seeds), 1.0, timesteps, [{} for _ in seeds]

    returns = iter([float("nan"), 2000.0, 1000.0])
    monkeypatch.setattr(mod, "train_ours", fake_ours)
    monkeypatch.setattr(mod.evaluation, "evaluate", lambda *a, **k: {"return": [next(returns)]})
    out = tmp_path / "gpu" / "returns_ppo_vs_brax_d.json"
    monkeypatch.setattr(sys, "argv", ["returns_vs_brax.py", "--out", str(out), "--timesteps", "163840",
                                      "--seeds", "3", "--vmap-seeds", "3", "--trainers", "rl_jax"])
    mod.main()
    v = json.loads(out.read_text())  # strict JSON: no NaN in it
    assert [r["eval_return"] for r in v["runs"]["rl_jax"]] == [None, 2000.0, 1000.0]
    assert v["across_seeds"]["rl_jax"] == {"mean": 1500.0, "std": 500.0, "min": 1000.0, "max": 2000.0,
                                           "diverged": 1}
    printed = capsys.readouterr().out
    assert "seed 0: rl_jax diverged (a non-finite return)" in printed and "1500.0 ± 500.0, 1 diverged" in printed
    assert "| 1500 ± 500, 1 diverged |" in report.headline_table(str(tmp_path), [("d", "gpu/returns_ppo_vs_brax_d.json")])
    lines = "\n".join(suite.tables({"returns_ppo_vs_brax_d": v}))
    assert "1500.0 ± 500.0 (1000.0–2000.0), 1 diverged" in lines
    five = dict(v, runs={"rl_jax": [{"seed": i, "eval_return": r} for i, r in enumerate([None, 1.0, 2.0, 3.0, 4.0])]})
    five["across_seeds"] = {"rl_jax": dict(v["across_seeds"]["rl_jax"])}
    assert "iqm" not in suite.seed_stats(five, "rl_jax")  # an IQM over the survivors would trim the wrong seeds
    five["across_seeds"]["rl_jax"]["diverged"] = 0
    assert "iqm" in suite.seed_stats(five, "rl_jax")
    assert all("code" in r for r in v["runs"]["rl_jax"])  # each run names the commit it trained at
    every = dict(v, across_seeds={"rl_jax": {"mean": None, "std": None, "min": None, "max": None, "diverged": 3}})
    assert "| –, 3 diverged |" in "\n".join(suite.tables({"returns_ppo_vs_brax_d": every}))
    # a brax run that went NaN writes None in its curve, so the file stays strict JSON
    assert mod._brax_curve([(10, {"training/loss": float("nan")}), (20, {"training/loss": 1.5})])["loss"] == [None, 1.5]


def test_returns_vs_brax_trains_ours_with_its_preset_beside_brax_runs_from_another_file(tmp_path, monkeypatch, capsys):
    """``--ours-preset`` trains ours with its own preset for the task, and ``--brax-from`` takes
    brax's runs from a file of the same brax comparison instead of training them again (each
    trainer at its own settings, brax's seeds paid for once). A file of another brax comparison,
    a preset whose iteration does not divide the env steps, and a SAC preset with changes to
    brax's mapped configuration are refused before anything trains; a file of ours at brax's
    configuration is not mixed in."""
    import sys
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    calls = []

    def fake_ours(algo, env, c, timesteps, seeds, ours):
        calls.append((list(seeds), ours.preset))
        return (lambda params, obs: obs), [None] * len(seeds), 1.0, timesteps, [{} for _ in seeds]

    def fake_brax(*a):
        raise AssertionError("brax's runs come from --brax-from")

    monkeypatch.setattr(mod, "train_ours", fake_ours)
    monkeypatch.setattr(mod, "train_brax", fake_brax)
    monkeypatch.setattr(mod.evaluation, "evaluate", lambda *a, **k: {"return": [7.0]})
    c = dict(mod.ppo_vs_brax.CONFIGS["inverted_pendulum"])
    ident = mod._identity("ppo", "inverted_pendulum", c, 163_840, 16)
    theirs = tmp_path / "theirs.json"
    theirs.write_text(json.dumps({**ident, "machine": "their box",
                                  "runs": {"brax": [{"seed": s, "eval_return": 3.0 + s} for s in range(3)],
                                                    "rl_jax": [{"seed": 0, "eval_return": 1.0}]}}))
    out = tmp_path / "r.json"

    def main(*flags):
        monkeypatch.setattr(sys, "argv", ["returns_vs_brax.py", "--timesteps", "163840", "--out", str(out), *flags])
        mod.main()
        return json.loads(out.read_text())

    done = main("--seeds", "3", "--trainers", "rl_jax", "--ours-preset", "quick", "--vmap-seeds", "3",
                "--brax-from", str(theirs))
    assert calls == [([0, 1, 2], ("quick", "inverted_pendulum"))]
    assert [r["eval_return"] for r in done["runs"]["brax"]] == [3.0, 4.0, 5.0]  # theirs, not trained again
    assert [r["eval_return"] for r in done["runs"]["rl_jax"]] == [7.0] * 3  # ours alone, not theirs' rl_jax run
    assert done["ours_preset"] == "quick" and done["brax_runs_from"] == str(theirs)
    assert done["runs"]["brax"][0]["machine"] == "their box" and "their box" in done["machine"]  # not only ours'
    assert done["ours_config"]["num_envs"] == "32" and done["ours_config"]["learning_rate"] == "0.001"
    assert done["across_seeds"]["brax"]["mean"] == 4.0
    import suite
    assert "| 4.0 ± 0.8 (3.0–5.0) | its `quick` preset |" in "\n".join(suite.tables({"returns_ppo_parallel_vs_brax": done}))
    with pytest.raises(SystemExit):  # ours at brax's configuration into this file: refused before training
        main("--seeds", "3", "--trainers", "rl_jax", "--vmap-seeds", "3")
    assert len(calls) == 1 and "holds another comparison (its ours_preset, ours_config differ)" in capsys.readouterr().err
    written = json.loads(out.read_text())
    del written["ours_config"]["target_kl"]  # as a file from before the field existed (at its default)
    out.write_text(json.dumps(written))
    resumed = main("--seeds", "4", "--trainers", "rl_jax", "--ours-preset", "quick", "--vmap-seeds", "3")
    assert calls[-1] == ([3], ("quick", "inverted_pendulum"))  # going on without --brax-from: theirs kept
    assert [r["eval_return"] for r in resumed["runs"]["brax"]] == [3.0, 4.0, 5.0]
    assert resumed["brax_runs_from"] == str(theirs) and resumed["runs"]["brax"][0]["from_file"] == str(theirs)
    calls.pop()
    for flags, says in ((["--brax-from", str(tmp_path / "none.json")], "is not a readable returns_vs_brax JSON"),
                        (["--brax-from", str(theirs), "--episodes", "8"], "its episodes_per_evaluation differ"),
                        (["--ours-preset", "parallel"], "trains 65,536 env steps an iteration, which does not divide"),
                        (["--algo", "sac", "--timesteps", "59392", "--ours-preset", "quick", "--ours-target-entropy",
                          "-0.5"], "--ours-preset trains ours at its own")):
        with pytest.raises(SystemExit):
            main(*flags)
        assert says in capsys.readouterr().err
    assert len(calls) == 1
    recorded = []

    def stop(*a):
        recorded.append(a)
        raise KeyboardInterrupt

    monkeypatch.setattr(mod.presets, "get", stop)  # the real train_ours takes the preset as tuned for the task
    with pytest.raises(KeyboardInterrupt):
        real = _script("returns_vs_brax")  # (this test's module trains a fake)
        real.train_ours("ppo", None, c, 163_840, [0], real.Ours(preset=("parallel", "halfcheetah")))
    assert recorded == [("ppo", "parallel", "halfcheetah")]


def test_returns_vs_brax_takes_brax_sac_configuration_for_the_task_and_trains_our_sac_preset(tmp_path, monkeypatch,
                                                                                              capsys):
    """SAC: brax's published configuration for hopper and walker2d (Playground's elsewhere, or
    as --config names it; an unknown name is refused), and with --ours-preset ours trains its
    own SAC preset as tuned for the task, for exactly the comparison's env steps."""
    import sys

    import envs

    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    make, calls = envs.make, []

    def fake_ours(algo, env, c, timesteps, seeds, ours):
        calls.append((algo, c, ours.preset))
        return (lambda params, obs: obs), [None] * len(seeds), 1.0, timesteps, [{} for _ in seeds]

    monkeypatch.setattr(mod, "train_ours", fake_ours)
    monkeypatch.setattr(mod.envs, "make", lambda *a, **k: None)  # (no brax env is built: evaluation is faked)
    monkeypatch.setattr(mod.evaluation, "evaluate", lambda *a, **k: {"return": [5.0]})

    def main(*flags):
        out = tmp_path / f"{len(calls)}.json"
        monkeypatch.setattr(sys, "argv", ["returns_vs_brax.py", "--algo", "sac", "--seeds", "1", "--trainers",
                                          "rl_jax", "--timesteps", "59392", "--out", str(out), *flags])
        mod.main()
        return json.loads(out.read_text())

    hopper = main("--env", "hopper")
    assert hopper["config"]["grad_updates_per_step"] == 64 and hopper["config"]["reward_scaling"] == 30.0
    assert calls[-1] == ("sac", hopper["config"], None)
    walker = main("--env", "walker2d", "--ours-preset", "parallel")
    assert walker["config"]["batch_size"] == 128 and walker["config"]["discounting"] == 0.997
    assert calls[-1][2] == ("parallel", "walker2d") and walker["ours_preset"] == "parallel"
    assert walker["ours_config"]["critic_layer_norm"] == "True"  # walker2d's entry, as tuned
    assert main("--env", "halfcheetah")["config"] == mod.sac_vs_brax.CONFIG  # Playground's
    assert main("--env", "hopper", "--config", "playground")["config"] == mod.sac_vs_brax.CONFIG
    for flags, says in ((["--env", "hopper", "--config", "hoper"], "no brax SAC configuration 'hoper'"),
                        (["--env", "hopper", "--ours-preset", "parallel", "--timesteps", "59400"],
                         "ours trains 128 env steps an iteration, which does not divide --timesteps 59,400")):
        with pytest.raises(SystemExit):
            main(*flags)
        assert says in capsys.readouterr().err, flags
    assert len(calls) == 4
    # the real train_ours: the SAC preset as tuned for the task, its iterations filling the env steps
    real = _script("returns_vs_brax")
    _, states, _, steps, curves = real.train_ours("sac", make("cartpole", episode_length=50), None, 512, [0],
                                                   real.Ours(preset=("quick", "cartpole")))
    config, _ = real.presets.get("sac", "quick", "cartpole")
    assert steps == 512 and curves[0]["env_steps"][-1] == 512 and int(states[0].env_steps) == 512
    assert states[0].env_state.obs.shape[0] == config.num_envs  # the preset's envs, not brax's mapped 128


def test_returns_vs_brax_trains_ours_with_changes_as_another_comparison(tmp_path, monkeypatch, capsys):
    """``--ours-set KEY=VALUE`` changes a field of our configuration from brax's mapped one (an
    ablation): the trainer gets the changed configuration, the file records the change as the
    run trains it (10 and 10.0 are one change), a file of ours without it is not mixed in, and a
    field that is none, an env field, a bad value, a change that breaks the equal env steps or
    one with no run of ours to change is refused before anything trains."""
    import sys
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    built = []

    def build(env, config):  # the real train_ours, up to its trainer
        built.append(config)
        raise KeyboardInterrupt

    monkeypatch.setattr(mod.ppo, "make_trainer", build)
    c = dict(mod.ppo_vs_brax.CONFIGS["inverted_pendulum"])
    with pytest.raises(KeyboardInterrupt):
        mod.train_ours("ppo", None, c, 163_840, [0], mod.Ours(changes={"adam_eps": 1e-8, "lr_schedule": "linear"}))
    assert built[0].adam_eps == 1e-8 and built[0].lr_schedule == "linear"
    assert built[0].schedule_iterations == 1  # the run's length, as a run sets it
    assert built[0].num_epochs == mod.ppo_vs_brax.ours_config(c)[0].num_epochs  # the rest as mapped
    calls = []

    def fake_ours(algo, env, c, timesteps, seeds, ours):
        calls.append(ours.changes)
        return (lambda params, obs: obs), [None] * len(seeds), 1.0, timesteps, [{} for _ in seeds]

    monkeypatch.setattr(mod, "train_ours", fake_ours)
    monkeypatch.setattr(mod.evaluation, "evaluate", lambda *a, **k: {"return": [2.0]})
    out = tmp_path / "r.json"

    def main(*flags, out=out):
        monkeypatch.setattr(sys, "argv", ["returns_vs_brax.py", "--timesteps", "163840", "--trainers", "rl_jax",
                                          *(["--out", str(out)] if out else []), *flags])
        mod.main()

    main("--seeds", "1", "--ours-set", "adam_eps=1e-8", "--ours-set", "obs_clip=10")
    done = json.loads(out.read_text())
    assert calls == [{"adam_eps": 1e-8, "obs_clip": 10}] and done["ours_changes"] == {"adam_eps": "1e-08", "obs_clip": "10.0"}
    main("--seeds", "2", "--ours-set", "adam_eps=0.00000001", "--ours-set", "obs_clip=1e1")  # the same, spelled otherwise
    assert len(json.loads(out.read_text())["runs"]["rl_jax"]) == 2
    monkeypatch.setattr(mod.brax_compat, "default_out", lambda prefix, env, backend: str(tmp_path / f"{prefix}_{env}.json"))
    main("--seeds", "1", "--ours-set", "kernel_init=orthogonal", out=None)  # the default name carries the change
    assert (tmp_path / "returns_ppo_kernel_init-orthogonal_vs_brax_inverted_pendulum.json").is_file()
    for flags, says in ((["--seeds", "3"], "holds another comparison (its ours_changes differ)"),
                        (["--ours-set", "adam_epsilon=1e-8"], "--ours-set: unknown key 'adam_epsilon'"),
                        (["--ours-set", "env.ctrl_cost_weight=0.1"], "env fields cannot change here"),
                        (["--ours-set", "learning_rate=-1"], "learning_rate must be > 0"),
                        (["--ours-set", "obs_clip=0"], "obs_clip must be a number > 0 (inf: no clip), got 0"),
                        (["--ours-set", "num_envs=1000"], "--ours-set num_envs=1000: ours trains"),
                        (["--algo", "sac", "--timesteps", "59392", "--ours-set", "adam_eps=1e-8"], "only for --algo ppo")):
        with pytest.raises(SystemExit):
            main(*flags)
        assert says in capsys.readouterr().err, flags
    assert len(calls) == 3


def test_returns_vs_brax_keeps_brax_ppo_losses_at_the_ends_of_the_parts_ours_trains_in(monkeypatch):
    """brax's PPO trains in as many epochs as ``_chunks`` splits our run into, a number that
    divides its training steps (brax rounds each epoch up, so any other would add steps), and
    its progress reports become the run's curve."""
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    seen = {}

    def fake_train(environment, num_timesteps, num_evals, progress_fn, **kw):
        per_step = kw["batch_size"] * kw["num_minibatches"] * kw["unroll_length"]
        parts = max(num_evals - 1, 1)  # as brax counts its epochs
        per_epoch = -(-num_timesteps // (parts * per_step))
        seen.update(steps=parts * per_epoch * per_step, num_evals=num_evals, run_evals=kw["run_evals"])
        for e in range(parts):
            progress_fn((e + 1) * per_epoch * per_step, {"training/entropy_loss": -0.01 * e, "training/sps": 5.0,
                                                         "training/walltime": float(e), "eval/skipped": []})
        return (lambda params, deterministic: None), None, {}

    monkeypatch.setattr(mod.brax_envs, "get_environment", lambda name, backend: None)
    monkeypatch.setattr(mod.brax_ppo, "train", fake_train)
    c = dict(mod.ppo_vs_brax.CONFIGS["halfcheetah"])
    _, _, _, curve = mod.train_brax("ppo", "halfcheetah", c, 19_988_480, 0)  # 61 training steps: 61 parts
    assert seen == {"steps": 19_988_480, "num_evals": 62, "run_evals": False}
    assert len(curve["env_steps"]) == 61 and curve["env_steps"][-1] == 19_988_480
    assert curve["entropy_loss"][:2] == [0.0, -0.01] and set(curve) == {"env_steps", "entropy_loss", "sps", "walltime"}
    mod.train_brax("ppo", "halfcheetah", c, 60 * 327_680, 0)  # 60 steps: 10 parts of 6
    assert seen == {"steps": 60 * 327_680, "num_evals": 11, "run_evals": False}


def test_returns_vs_brax_keeps_our_training_curve_short_and_counts_only_ended_episodes(monkeypatch):
    """Our runs record each per-iteration metric in up to 100 bins, so that a result file can tell
    a run that never learned from one that learned and fell. An iteration in which no episode
    ended reports a return of 0: it is no return, and a bin of only such keeps the last one."""
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    n = 1000
    episodes = [1.0 if i % 8 == 7 else 0.0 for i in range(n)]  # an episode ends every 8th iteration
    ret = [float(i) if e else 0.0 for i, e in enumerate(episodes)]
    c = mod._thinned({"episode_return": ret, "episodes": episodes, "env_steps": [10.0 * (i + 1) for i in range(n)],
                      "kl": [0.5] * n})
    assert len(c["episode_return"]) == len(c["env_steps"]) == 100
    assert c["env_steps"][0] == 100 and c["env_steps"][-1] == 10 * n
    assert c["episode_return"][0] == 7.0  # the ended episode of iterations 0-9, not their mean with zeros
    assert c["episode_return"][1] == 15.0  # iterations 10-19: the episode at 15
    assert c["episode_return"][-1] == 995.0 and 0.0 not in c["episode_return"]
    assert c["kl"] == [0.5] * 100
    sparse = mod._thinned({"episode_return": [0.0, 0.0, 5.0, 0.0], "episodes": [0, 0, 1, 0]}, points=4)
    assert sparse["episode_return"] == [None, None, 5.0, 5.0]


def test_returns_vs_brax_trains_ours_in_calls_of_one_length_and_prints_each(monkeypatch, capsys):
    """Our run is split into about ten calls of one length (one compiled program), so a GPU call cut
    short has printed how far training got and what it returned there."""
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    for n in (1, 7, 12, 60, 61, 400, 15625, 1009):
        chunks = mod._chunks(n)
        assert sum(chunks) == n and len(set(chunks)) == 1, n
        assert len(chunks) <= 100, n
    assert mod._chunks(60) == [6] * 10 and mod._chunks(61) == [1] * 61 and mod._chunks(1009) == [1009]
    mod._progress([3], [{"episodes": [1, 2, 0], "episode_return": [9.0, 40.0, 0.0], "env_steps": [10, 20, 30]}], 5.2)
    mod._progress([3, 4], [{"episodes": [0], "episode_return": [0.0], "env_steps": [10]},
                           {"episodes": [1], "episode_return": [-2.0], "env_steps": [10]}], 1.0)
    out = capsys.readouterr().out.splitlines()
    assert out == ["  rl_jax seed 3: 30 env steps, training return 40.0 (5 s)",
                   "  rl_jax seeds 3, 4: 10 env steps, training return no episode ended yet, -2.0 (1 s)"]


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_returns_vs_brax_trains_our_seeds_vmapped_and_hands_each_back(monkeypatch, algo):
    """--vmap-seeds: our seeds train together in one program (one seed alone is a group of one),
    and each comes back as its own state and curve, as a run alone would."""
    import envs

    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))
    mod = _script("returns_vs_brax")
    c = dict(num_envs=4, learning_rate=3e-4, discounting=0.97, reward_scaling=1.0, normalize_observations=True,
             episode_length=50)
    if algo == "ppo":
        c.update(batch_size=4, num_minibatches=2, unroll_length=4, num_updates_per_batch=1, entropy_cost=1e-3,
                 clipping_epsilon=0.3, gae_lambda=0.95)
    else:  # a 16-step prefill (4 iterations of 4 envs), then 12 iterations of one update
        c.update(batch_size=16, grad_updates_per_step=1, tau=0.005, min_replay_size=16)
    env = envs.make("cartpole", episode_length=50)
    apply, states, _, steps, curves = mod.train_ours(algo, env, c, 64, [0, 1])
    assert steps == 64 and len(states) == len(curves) == 2
    assert all(curve["env_steps"][-1] == 64 for curve in curves)
    params = (lambda st: st.learner.params) if algo == "ppo" else (lambda st: st.learner.actor_params)
    leaf = lambda st: np.asarray(jax.tree.leaves(params(st))[0])  # noqa: E731
    assert leaf(states[0]).shape == leaf(states[1]).shape and not np.allclose(leaf(states[0]), leaf(states[1]))
    assert apply(states[1], jnp.zeros((3, env.observation_size))).shape == (3, env.action_size)
    if algo == "ppo":  # (stacking and unstacking do not depend on the algorithm)
        _, alone, _, _, alone_curves = mod.train_ours(algo, env, c, 64, [1])  # seed 1 as a group of one
        np.testing.assert_allclose(leaf(alone[0]), leaf(states[1]), rtol=1e-4, atol=1e-6)
        ep = [np.asarray(cv["episode_return"], np.float64) for cv in (alone_curves[0], curves[1])]  # None: nan
        np.testing.assert_allclose(*ep, rtol=1e-4)


def test_first_run_times_the_command_a_newcomer_types_and_records_it(tmp_path):
    """benchmarks/first_run.py runs `rl-jax train --env <task>` (its extra flags after --) in a
    child, and writes what it took, end to end, beside the run's own summary."""
    mod = _script("first_run")
    out = tmp_path / "first_run_cartpole.json"
    assert mod.main(["--env", "cartpole", "--folder", str(tmp_path / "run"), "--out", str(out),
                     "--", "--num-timesteps", "2048"]) == 0
    d = json.loads(out.read_text())
    assert d["summary"]["env_steps"] == 2048 and d["summary"]["env"] == "cartpole"
    assert d["first_line"].startswith("preset quick (cartpole's default on a CPU)")
    assert d["command"] == f"rl-jax train --env cartpole --out {tmp_path / 'run'} --overwrite --no-progress --num-timesteps 2048"
    assert d["wall_s_whole_command"] >= d["summary"]["compile_seconds"] + d["summary"]["train_seconds"]
    assert d["machine"] and d["versions"]["jax"] and d["max_rss_mib"] > 0 and "what" in d
    with pytest.raises(SystemExit, match="the command ended with status 2"):
        mod.main(["--env", "cartpole", "--folder", str(tmp_path / "bad"), "--out", str(tmp_path / "bad.json"),
                  "--", "--num-timesteps", "-5"])
    assert not (tmp_path / "bad.json").exists()


def test_brax_configurations_become_whole_rollouts_of_ours(monkeypatch):
    """Each of brax's published PPO configurations that the comparisons run translates into our
    config with the same env steps per training step, in whole unrolls of brax's length."""
    monkeypatch.syspath_prepend(os.path.join(HERE, "..", "benchmarks"))  # its brax_compat
    mod = _script("ppo_vs_brax")
    assert {"ant", "halfcheetah", "humanoid"} <= set(mod.CONFIGS)
    for name, c in mod.CONFIGS.items():
        config, hp = mod.ours_config(c)
        per_step = c["batch_size"] * c["num_minibatches"] * c["unroll_length"]
        assert config.num_envs * config.rollout_length == per_step, name
        assert config.rollout_length % c["unroll_length"] == 0 and hp.gamma == c["discounting"], name
