"""Which machine and physics trained a sweep: a line naming this machine, and the record of
them kept in each sweep's data folder (``machine.json``), which the report's header quotes."""

from __future__ import annotations

import json
import os
import platform
from typing import Any, Dict, List

from rl_jax import sweep as sweeplib


def machine() -> str:
    import jax

    d = jax.devices()[0]
    cpu = platform.processor() or platform.machine()
    return (f"jax {jax.__version__} on {jax.default_backend()} ({d.device_kind}), {os.cpu_count()} CPU cores "
            f"({cpu}), Python {platform.python_version()}")


def record_machine(data: str, physics: str | None) -> List[Dict[str, Any]]:
    """The machines and physics that trained the sweep in ``data`` (``data/machine.json``), with
    this machine added when ``physics`` is given (it trained runs here). A sweep resumed on
    another machine, or only reported on one, keeps the record of where it trained; data from
    before the record existed reads ``[{"machine": None, "physics": None}]`` (not recorded)."""
    path = os.path.join(data, "machine.json")
    entries = json.load(open(path)) if os.path.exists(path) else []
    if physics is not None:
        entry = {"machine": machine(), "physics": physics}
        if entry not in entries:
            entries.append(entry)
            sweeplib.atomic_write_json(path, entries)
    return entries or [{"machine": None, "physics": None}]
