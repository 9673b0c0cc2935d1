"""Sweeps: many training runs of one algorithm on one task, in as few compiled programs as possible.

A :class:`SweepSpec` names an algorithm, a task, a preset, base overrides, a grid and/or a random
search over fields, a number of timesteps, a list of seeds and the physics backend.
``run_sweep(spec, out)``:

1. expands the spec into *configurations* (one per grid point × random sample) and *runs*
   (configuration × seed), and checks every value before anything is compiled;
2. groups the runs by their **static** values (fields of the algorithm's config, such as
   ``num_epochs`` or ``objective``, and task fields ``env.<name>``): those change array shapes or
   program structure, so each group is its own compiled program. Within a group every
   **traced** hyperparameter (fields of ``PPOHyperparams`` / ``SACHyperparams``) and the seed are
   batched: the runs of a group train side by side under one ``jax.vmap``. With ``fuse`` (by
   default off the CPU), PPO runs that differ only in ``objective`` or
   ``num_epochs`` share a group: see :func:`fuse`;
3. splits a group into chunks of at most ``chunk_size`` runs, and places each chunk's runs
   across ``devices`` local devices (default: all): the stacked train states, the batched
   hyperparameters and the metrics have their leading run axis split over a 1-D device mesh
   (axis ``"run"``), so each of ``N`` devices trains ``chunk / N`` runs and ``N`` devices train
   ``N`` times as many runs at once, with no communication between them. The chunk size is a
   multiple of ``N``, computed from the footprint of one run (its train state, from
   ``jax.eval_shape``, plus an estimate of one iteration's temporaries) against a memory budget
   *per device* (a fraction of the device's free memory; on the CPU backend, whose devices share
   the host's memory, a fraction of it divided among the ``N`` devices), then checked against the
   compiled program's own ``memory_analysis()`` (one device's share): a program that would not
   fit is compiled again with fewer runs. A given ``chunk_size`` is rounded up to a multiple of
   ``N``. Every chunk of a group has the same size (the last one, and a group of fewer than ``N``
   runs, is padded with copies of its last run whose results are dropped), so one compilation
   serves all chunks;
   compiled programs are also kept in a process-wide cache, keyed by everything that shapes
   them, and reused by later sweeps in the same process (all hyperparameters are batched
   arguments, so two sweeps that vary different hyperparameters share a program);
4. writes each finished run's metrics (``metrics.jsonl``, ``metrics.csv``, TensorBoard events in
   ``tb/``) and then its ``result.json`` (written atomically: a run is finished exactly when that
   file exists), and each finished configuration's ``result.json``; a sweep started again in the
   same folder skips every finished run, so an interrupted sweep resumes where it stopped;
   inside a chunk, ``checkpoint_every`` (and a ``run_sweep(max_seconds=...)`` budget running out)
   saves the chunk's whole state under ``partial/``, and the next call goes on from it (on the
   same physics backend only: a chunk saved on one backend is refused on another, see
   ``partial._check_partials``, and so is a folder whose finished runs another backend trained);
5. writes the table ``results.csv`` / ``results.json`` (per configuration: mean, standard
   deviation and interquartile mean across seeds), ``best.json`` and ``curves.png`` (mean
   return against env steps with a band of ± one standard deviation across seeds).

A run with seed ``s`` uses the keys ``rl-jax train --seed s`` uses, so it trains exactly as that
single run would (up to float reassociation under ``vmap``), on any number of devices: a run's
folder does not depend on where it ran, so a sweep can resume on another device count.

The score of a run is its mean evaluation return (deterministic policy, ``eval_episodes``
episodes) when ``eval_episodes > 0``, else ``final_return``: the mean training episode return
over the last 10 % of iterations. The best configuration is the one with the highest IQM of the
score across seeds.
"""

from rl_jax.sweep.spec import (ALGOS, DISTRIBUTIONS, FUSE, SweepError, SweepSpec, literal, load_spec, parse_bytes,
                               parse_seeds, split_values)
from rl_jax.sweep.expand import Configuration, classify_fields, expand, fuse, fuse_enabled
from rl_jax.sweep.plan import default_memory_budget, estimate_run_bytes, plan_chunk_size
from rl_jax.sweep.program import Program, clear_program_cache
from rl_jax.sweep.results import (FINAL_FRACTION, aggregate, atomic_write_json, config_dir, final_return, forward_fill,
                                  iqm, load_run_metrics, plot_curves, run_dir, write_tables)
from rl_jax.sweep.partial import PHYSICS_FILE
from rl_jax.sweep.execute import SweepResult, run_sweep

# internals the tests read (the program caches are the submodule's own dicts, so clearing or
# updating them here acts on the cache itself)
from rl_jax.sweep.execute import _latest_returns
from rl_jax.sweep.plan import _tree_bytes
from rl_jax.sweep.program import _INITS, _PROGRAMS, _batched_hp
