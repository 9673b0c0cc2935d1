"""What brax's own settings cost brax's ``ppo.train``: its logging and its epoch length, in one run.

brax's PPO on ``ant`` (brax's published Ant configuration, ``ppo_vs_brax.CONFIGS``) under each
combination of

- ``log_training_metrics`` on or off (on: a ``jax.debug.callback`` of every training step's
  episode metrics inside the compiled loop; off is brax's default), and
- the length of a timed epoch (``--timesteps`` over 4 epochs each: short and long),

then ours at the same epoch lengths, all in one process, so the machine is the same for every
figure. The fastest brax setting is the honest baseline for ``ppo_vs_brax.py``. Each run's
throughput is ``steady_sps`` as the comparison reads it (second half of the epochs).

    python benchmarks/brax_settings.py --out /tmp/brax_settings_ant.json          # GPU-sized
    python benchmarks/brax_settings.py --env inverted_pendulum --timesteps 163840 --timesteps 655360   # CPU
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys

import ppo_vs_brax  # imports brax_compat first, then brax's trainers
from brax_compat import meta

EPOCHS = 4


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="ant")
    p.add_argument("--config", default=None, help="one of ppo_vs_brax.CONFIGS (default: --env's)")
    p.add_argument("--timesteps", type=int, action="append", default=None,
                   help="env steps per run, over 4 epochs (repeatable; default 5,242,880 and 20,971,520)")
    p.add_argument("--ours", action=argparse.BooleanOptionalAction, default=True, help="also time ours at each length")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    c = dict(ppo_vs_brax.CONFIGS[args.config or args.env])
    lengths = args.timesteps or [5_242_880, 20_971_520]
    out = args.out or ppo_vs_brax.brax_compat.default_out("brax_settings", args.env, "brax")
    runs = []

    def write():
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            json.dump({**meta(), "env": args.env, "config": c, "epochs": EPOCHS, "runs": runs}, f, indent=2)

    for timesteps, log in itertools.product(lengths, (True, False)):
        res = ppo_vs_brax.run_brax(args.env, timesteps, EPOCHS, c, log_training_metrics=log)
        runs.append({"trainer": "brax", "timesteps": timesteps, **res})
        write()
        print(f"brax   {timesteps:>11,} steps, log_training_metrics={log!s:5s}: steady {res['steady_sps']:>10,.0f} "
              f"env steps/s, epochs {[round(x) for x in res['epoch_sps']]}, wall {res['wall_s']:.0f} s", flush=True)
    for timesteps in lengths if args.ours else []:
        res = ppo_vs_brax.run_ours(args.env, timesteps, EPOCHS, c)
        runs.append({"trainer": "rl_jax", "timesteps": timesteps, **res})
        write()
        print(f"rl_jax {timesteps:>11,} steps: steady {res['steady_sps']:>10,.0f} env steps/s, "
              f"epochs {[round(x) for x in res['epoch_sps']]}, wall {res['wall_s']:.0f} s", flush=True)


if __name__ == "__main__":
    sys.exit(main())
