"""A newcomer's first command on a task, timed end to end, written as a results file.

    python benchmarks/first_run.py --env hopper --out benchmarks/results/cpu/first_run_hopper.json
    python benchmarks/first_run.py --env halfcheetah --out /tmp/f.json -- --set num_envs=8192   # a candidate

Runs ``rl-jax train --env <task>`` (the task's preset for this machine and its budget; anything
after ``--`` is added to the command) in a child process, and writes its wall clock (imports,
compiling, training, evaluation and saving), the child's peak memory, the line that says which
preset it took, and the run's ``summary.json``, beside the machine, versions and commit.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)


def run(env: str, folder: str, extra: list[str]) -> tuple[float, list[str]]:
    """The train command's wall clock and its output lines, echoed as they come."""
    cmd = [sys.executable, "-m", "rl_jax", "train", "--env", env, "--out", folder, "--overwrite", "--no-progress", *extra]
    start = time.perf_counter()
    child = subprocess.Popen(cmd, cwd=os.path.dirname(HERE), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
    lines = []
    for line in child.stdout:
        print(line, end="", flush=True)
        lines.append(line.rstrip("\n"))
    if child.wait():
        raise SystemExit(f"first_run: the command ended with status {child.returncode}: {' '.join(cmd)}")
    return time.perf_counter() - start, lines


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", required=True)
    p.add_argument("--out", required=True, help="the results JSON to write")
    p.add_argument("--folder", default=None, help="the run's output folder (default runs/first/<env>)")
    p.add_argument("--what", default=None, help="what the run is, when not the command as a newcomer types it")
    args = p.parse_args(argv)
    folder = args.folder or os.path.join("runs", "first", args.env)
    wall, lines = run(args.env, folder, extra)
    # the parent starts jax only now, so that on an accelerator the child had the whole device
    from brax_compat import meta
    from returns import commit

    with open(os.path.join(os.path.dirname(HERE), folder, "summary.json")) as f:
        summary = json.load(f)
    rss_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux
    record = {
        **meta(),
        "what": args.what or "a newcomer's first command on the task, timed end to end (benchmarks/first_run.py)",
        "command": " ".join(["rl-jax", "train", "--env", args.env, "--out", folder, "--overwrite", "--no-progress", *extra]),
        "code": commit(("benchmarks/first_run.py",)),
        "wall_s_whole_command": round(wall, 1),
        "max_rss_mib": round(rss_kib / 1024),
        "first_line": next((line for line in lines if line.startswith("preset ")), None),
        "summary": summary,
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(record, f, indent=1, ensure_ascii=False)
    print(f"wall clock of the whole command: {wall:.0f} s; wrote {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
