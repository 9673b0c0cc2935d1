"""What the lecture scripts share, a module per stage of a script:

- :mod:`~experiments.common.launch`: the sizes (``--tiny``, ``--quick``, ``--full``), the
  command line, the report and data folders, the log, and the script's opening and exit;
- :mod:`~experiments.common.sweeps`: running the sweeps (resumable, under ``--max-seconds``)
  and the ``layout.log`` record of the invocations that trained them;
- :mod:`~experiments.common.results`: a finished sweep's configurations, metrics and return
  summaries;
- :mod:`~experiments.common.machines`: the machine and physics that trained a sweep;
- :mod:`~experiments.common.claims`: the verdicts of the lecture's claims;
- :mod:`~experiments.common.report`: Markdown numbers and tables, and ``report.md``;
- :mod:`~experiments.common.plots`: the figures.

The scripts reach every name through this package (``common.run``, ``common.fmt``, ...).
"""

from experiments.common.launch import TINY_COMMON, TINY_PPO, TINY_TIMESTEPS, Log, cli, folders, parse, parser, start
from experiments.common.machines import machine, record_machine
from experiments.common.sweeps import compile_seconds, lecture_spec, run
from experiments.common.results import find, metrics, returns_summary, smooth, stacked, trained_fused
from experiments.common.claims import check, checks_markdown, difference
from experiments.common.report import duration, fmt, table, write_report
from experiments.common.plots import band, figure, save

# the sweep library under the name the tests use for its SweepError
from rl_jax import sweep as sweeplib
