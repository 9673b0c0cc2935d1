"""Per-task presets: what a run takes without --preset, what a tuned entry changes, and that
every figure the tables show is the one in the results file they cite."""

import dataclasses
import importlib.util
import json
import os

import pytest

from rl_jax import cli, presets
from rl_jax.config import fit_length, validate_before_length
from rl_jax.plan import TrainRequest, plan_run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_spec = importlib.util.spec_from_file_location("returns", os.path.join(ROOT, "benchmarks", "returns.py"))
returns = importlib.util.module_from_spec(_spec)  # benchmarks/ is no package
_spec.loader.exec_module(returns)
LOCOMOTION = ("hopper", "halfcheetah", "walker2d", "ant")


@pytest.mark.parametrize("env", LOCOMOTION)
def test_a_locomotion_task_defaults_to_its_classic_on_a_cpu_and_parallel_elsewhere(env):
    assert presets.default_name("ppo", env, "cpu") == "classic"
    assert presets.default_name("ppo", env, "gpu") == "parallel"
    assert presets.default_name("ppo", env, "tpu") == "parallel"


def test_sac_on_hopper_takes_its_cpu_entry_at_one_update_per_four_env_steps():
    assert presets.default_name("sac", "hopper", "cpu") == "classic"
    config, _ = presets.get("sac", "classic", "hopper")
    assert config.num_envs * config.steps_per_iteration == 4 * config.updates_per_iteration
    assert presets.get("sac", "classic", "humanoid")[0] == presets.SAC_PRESETS["classic"][0]


def test_sac_on_halfcheetah_takes_its_cpu_entry_with_the_learning_rates_raised():
    assert presets.default_name("sac", "halfcheetah", "cpu") == "classic"
    config, hp = presets.get("sac", "classic", "halfcheetah")
    assert config.num_envs * config.steps_per_iteration == 4 * config.updates_per_iteration
    assert hp.learning_rate == hp.alpha_learning_rate == 1e-3
    assert presets.get("sac", "classic", "hopper")[1].learning_rate == 3e-4  # hopper's stay


def test_a_small_task_keeps_the_quick_preset_on_a_cpu():
    assert presets.default_name("ppo", "cartpole", "cpu") == "quick"
    assert presets.default_name("sac", "pendulum", "cpu") == "quick"
    assert presets.default_name("sac", "pendulum", "gpu") == "parallel"
    assert presets.default_name("ppo", "brax:hopper", "cpu") == "quick"  # brax's task has no table


def test_a_tuned_entry_changes_only_its_fields_and_only_on_its_task(monkeypatch):
    tuned = presets.TaskPreset(changes={"num_envs": 4096, "gamma": 0.995}, num_timesteps=123_456)
    monkeypatch.setitem(presets.TASKS, "hopper", {"ppo": {"parallel": tuned}})
    base_config, base_hp = presets.get("ppo", "parallel")
    config, hp = presets.get("ppo", "parallel", "hopper")
    assert config == dataclasses.replace(base_config, num_envs=4096)
    assert hp == base_hp.replace(gamma=0.995)
    assert presets.get("ppo", "parallel", "ant") == (base_config, base_hp)
    assert presets.budget("ppo", "parallel", "hopper") == 123_456
    assert presets.budget("ppo", "parallel", "ant") == presets.BUDGETS["ppo"]["parallel"]


def test_a_run_without_preset_takes_the_tasks_and_says_which(tmp_path):
    plan = plan_run(TrainRequest(env="hopper", out=None))
    assert plan.request.preset == "classic"
    assert plan.request.num_timesteps == presets.budget("ppo", "classic", "hopper") == 1_000_000
    assert plan.config == presets.get("ppo", "classic", "hopper")[0]
    assert any(n.startswith("preset classic (hopper's default on a CPU)") for n in plan.notes), plan.notes
    # a task without an entry for the regime says that nothing has measured it there
    untuned = plan_run(TrainRequest(algo="sac", env="humanoid", out=None))
    assert untuned.request.preset == "quick"
    assert any("no humanoid entry, so what it reaches on humanoid has not been measured" in n
               for n in untuned.notes), untuned.notes
    asked = plan_run(TrainRequest(env="cartpole", preset="quick", num_timesteps=4096))
    assert asked.request.num_timesteps == 4096
    assert any(n.startswith("preset quick (as asked)") for n in asked.notes), asked.notes


def test_an_entry_that_names_its_physics_backend_is_run_on_it_unless_another_is_asked_for(monkeypatch):
    """An entry measured on one physics backend (SAC's humanoid on a GPU: MuJoCo's C engine on
    the host) is what a run of it steps by default, in ``rl-jax train``, a sweep and returns.py;
    ``--backend`` still decides, and a sweep of the untuned regime ignores the entry."""
    from rl_jax.sweep import SweepSpec

    assert presets.task_preset("sac", "parallel", "humanoid").backend == "native"
    entry = dataclasses.replace(presets.task_preset("ppo", "quick", "cartpole"), backend="mjx")
    monkeypatch.setitem(presets.TASKS, "cartpole", {"ppo": {"quick": entry}})
    assert presets.physics_backend("ppo", "quick", "cartpole") == "mjx"
    assert presets.physics_backend("ppo", "quick", "cartpole", "auto") == "mjx"
    assert presets.physics_backend("ppo", "quick", "cartpole", "native") == "native"
    assert presets.physics_backend("ppo", "classic", "cartpole") == "auto"  # no entry for classic
    assert presets.physics("ppo", "quick", "cartpole") == "mjx"
    assert presets.physics("ppo", "quick", "brax:inverted_pendulum") == "brax"
    assert plan_run(TrainRequest(env="cartpole", preset="quick", num_timesteps=4096)).backend == "mjx"
    assert plan_run(TrainRequest(env="cartpole", preset="quick", num_timesteps=4096, backend="native")).backend == "native"
    assert SweepSpec(env="cartpole", preset="quick").physics_backend() == "mjx"
    import envs

    machine = envs.resolve_backend("auto")
    assert SweepSpec(env="cartpole", preset="quick", tuned=False).physics_backend() == machine
    task = returns.Task("ppo", "cartpole", "quick", 4096, 5, 10, {}, {})
    assert task.physics_backend() == "mjx" and task._replace(backend="native").physics_backend() == "native"
    # returns.py's folder is named by what steps it against the machine's default, entry or not
    assert returns.data_folder("d", task) == os.path.join("d", "ppo-quick-cartpole" + ("" if machine == "mjx" else "-mjx"))
    native = task._replace(backend="native")
    assert returns.data_folder("d", native) == os.path.join("d", "ppo-quick-cartpole" + ("" if machine == "native" else "-native"))
    assert "steps mjx physics unless --backend names another" in presets.describe("ppo", "quick", "cartpole")


def test_a_task_without_an_entry_for_the_algorithm_points_to_the_measured_one():
    """SAC has no CPU entry for humanoid; PPO's `classic` is measured there, and the line on the
    unmeasured preset says so. Where neither algorithm has one, no hint."""
    line = presets.describe("sac", "quick", "humanoid")
    assert "has not been measured" in line
    assert "; ppo classic is measured on humanoid (IQM 5189)" in line
    assert line.endswith("rl-jax train --algo ppo --env humanoid --preset classic")
    assert "is measured on" not in presets.describe("sac", "quick", "brax:hopper")  # no entry of either


def test_every_task_entry_is_a_valid_preset_of_a_registered_task():
    import envs

    for env, algos in presets.TASKS.items():
        assert env in envs.names(), env
        for algo, table in algos.items():
            for name, entry in table.items():
                config, hp = presets.get(algo, name, env)  # its changes name real fields
                validate_before_length(config)  # as a run checks it: a schedule left at 0 spans the run
                hp.validate()
                assert set(entry.changes) <= {f.name for f in dataclasses.fields(config)} | \
                    {f.name for f in dataclasses.fields(hp)}, (env, algo, name)
                # changed values name where they come from: a sweep in the repository, values
                # published for the task (then measured here: the entry carries what they reached),
                # or a returns file whose seeds trained exactly the entry as it now stands
                assert not entry.changes or entry.evidence, (env, algo, name)
                if entry.evidence and entry.evidence.startswith("published: "):
                    assert entry.reached is not None, (env, algo, name)
                elif entry.evidence and entry.evidence.endswith(".json"):
                    row = _returns_row(entry.evidence, env, algo, name)
                    assert _trains_the_entry(row, env, algo, name) and row["seeds"] >= 5, entry.evidence
                elif entry.evidence:
                    assert os.path.exists(os.path.join(ROOT, entry.evidence, "results.csv")), entry.evidence
                assert entry.backend in (None, "native", "mjx"), (env, algo, name)
                if entry.reached is not None and entry.backend is not None:
                    # an entry that names its physics was measured on it
                    row = _returns_row(entry.reached.source, env, algo, name)
                    assert returns.row_backend(row) == entry.backend, (env, algo, name)


def _task_row(rows: list, env: str, algo: str, preset: str) -> dict:
    """The one benchmarks/returns.py row of ``rows`` for the task, algorithm and preset."""
    (row,) = [r for r in rows if (r["env"], r["algo"], r["preset"]) == (env, algo, preset)]
    return row


def _returns_row(source: str, env: str, algo: str, preset: str) -> dict:
    with open(os.path.join(ROOT, source)) as f:
        return _task_row(json.load(f)["rows"], env, algo, preset)


def _trains_the_entry(row: dict, env: str, algo: str, preset: str) -> bool:
    """Whether a returns.py row trained the preset's values on the task as they are now, by the
    rule returns.py resumes by (a row without the values it trained matches nothing)."""
    now = returns.resolved(returns.preset_fields(algo, preset, env), {})
    return returns.resolved(row.get("preset_fields"), row["overrides"]) == now


def _iterations(algo: str, preset: str, env: str, num_timesteps: int) -> int:
    """The iterations a run of the task's preset trains for ``num_timesteps`` env steps."""
    config, hp = presets.get(algo, preset, env)
    return fit_length(algo, config, hp, num_timesteps)[1]


def _recorded(source: str, env: str, algo: str, preset: str) -> dict:
    """The across-seed figures of one task in a benchmarks/returns.py results file."""
    row = _returns_row(source, env, algo, preset)
    # a row that records what it trained must have trained the entry as it is now
    assert "preset_fields" not in row or _trains_the_entry(row, env, algo, preset), (source, env, algo, preset)
    # and for the budget the entry runs: a figure at another budget is not what a run gets
    # (a row that asked for fewer env steps ran the same iterations when both end alike)
    assert _iterations(algo, preset, env, row["timesteps"]) == \
        _iterations(algo, preset, env, presets.budget(algo, preset, env)), (source, env, algo, preset)
    return {"iqm": row["iqm"], "mean": row["mean"], "std": row["std"], "seeds": row["seeds"],
            "env_steps": row["env_steps"]}


def test_every_figure_the_tables_show_is_the_one_in_its_results_file():
    checked = 0
    for env, algos in presets.TASKS.items():
        for algo, table in algos.items():
            for name, entry in table.items():
                if entry.reached is None:
                    continue
                got = _recorded(entry.reached.source, env, algo, name)
                r = entry.reached
                assert (r.seeds, r.env_steps) == (got["seeds"], got["env_steps"]), (env, algo, name)
                for key in ("iqm", "mean", "std"):
                    assert abs(getattr(r, key) - got[key]) <= 0.5, (env, algo, name, key, got[key])
                checked += 1
    assert checked >= 4


def test_list_shows_each_tuned_preset_with_what_it_reached(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for env, algos in presets.TASKS.items():
        for algo, table in algos.items():
            for name, entry in table.items():
                (line,) = [ln for ln in out.splitlines() if ln.split()[:3] == [env, algo, name]]
                if entry.reached is not None:
                    assert f"IQM {entry.reached.iqm:.0f}" in line and entry.reached.source in line, line
                else:
                    assert "not measured" in line, line


def test_each_entry_runs_the_physics_its_figure_was_measured_on():
    """An entry whose figure came from native physics on an accelerator names ``native`` (a run
    there would otherwise take MJX and train another program); one measured on a machine's
    default physics (native on a CPU, MJX on a GPU) names none."""
    checked = 0
    for env, algos in presets.TASKS.items():
        for algo, entries in algos.items():
            for name, entry in entries.items():
                source = entry.reached.source if entry.reached else ""
                if not source.endswith(".json"):
                    continue
                with open(os.path.join(ROOT, source)) as f:
                    data = json.load(f)
                physics = _task_row(data["rows"], env, algo, name).get("physics")
                if not physics:  # a row from before rows named their physics
                    continue
                measured = "native" if physics.startswith("native") else "mjx"
                default = "native" if data.get("backend", "cpu") == "cpu" else "mjx"
                assert (entry.backend or default) == measured, (env, algo, name, source)
                checked += 1
    assert checked >= 10


def test_an_entry_names_what_its_sweep_chose():
    """A sweep's report behind an entry that changes fields chose the changes; behind one that
    keeps the regime's values, its budget."""
    swept = presets.TaskPreset(changes={"gamma": 0.995}, evidence="experiments/reports/tune/x")
    assert presets.standing(swept).endswith("; changes chosen by experiments/reports/tune/x")
    budget = presets.TaskPreset(num_timesteps=1_000_000, evidence="experiments/reports/tune/x")
    assert presets.standing(budget).endswith("; budget chosen by experiments/reports/tune/x")
