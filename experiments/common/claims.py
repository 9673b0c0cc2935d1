"""The verdicts of the lecture's claims against a run: one check per expectation, whether two
configurations' means over seeds are told apart, and the checks as a Markdown list."""

from __future__ import annotations

from typing import Any, Dict, List, Tuple

import numpy as np

from experiments.common.report import fmt


def check(claim: str, ok: bool, evidence: str, separated: bool | None = None) -> Dict[str, Any]:
    """One of the lecture's expectations against the run. ``separated`` (from :func:`difference`),
    for a check that compares two configurations' means over seeds: False where the difference
    is within twice its standard error, so that these seeds do not tell the two apart whichever
    way the verdict went."""
    c = {"claim": claim, "matches": bool(ok), "evidence": evidence}
    if separated is not None:
        c["separated"] = bool(separated)
    return c


def difference(a: Dict[str, float], b: Dict[str, float], key: str = "final") -> Tuple[bool, str]:
    """``(separated, text)`` for the difference of two
    :func:`~experiments.common.results.returns_summary` means over seeds, ``key`` ``"final"``
    (final return) or ``"auc"`` (mean return over training): separated when it exceeds twice its
    standard error (the seeds' sample variances, each over its seeds)."""
    mean_a, mean_b = (a["final_mean"], b["final_mean"]) if key == "final" else (a["auc"], b["auc"])
    std_a, std_b = (a["final_std"], b["final_std"]) if key == "final" else (a["auc_std"], b["auc_std"])
    n_a, n_b = a.get("seeds", 1), b.get("seeds", 1)
    if min(n_a, n_b) < 2:
        return False, "one seed: no standard error"
    # population std (np.std) -> the sample variance of the mean: std² / (n - 1)
    se = float(np.sqrt(std_a ** 2 / (n_a - 1) + std_b ** 2 / (n_b - 1)))
    d = mean_a - mean_b
    ok = abs(d) > 2 * se
    return ok, (f"difference {fmt(d)}, standard error {fmt(se)} over {n_a} and {n_b} seeds"
                + ("" if ok else ": within the noise"))


def checks_markdown(checks: List[Dict[str, Any]]) -> str:
    lines = []
    for c in checks:
        verdict = "**matches**" if c["matches"] else "**does not match**"
        if c.get("separated") is False:
            verdict += " (not separated by these seeds)"
        lines.append(f"- {c['claim']}: {verdict}. {c['evidence']}")
    n_ok = sum(c["matches"] for c in checks)
    weak = sum(c["matches"] and c.get("separated") is False for c in checks)
    lines.append(f"\n{n_ok} of {len(checks)} of the lecture's expectations held in this run"
                 + (f"; {weak} of them by less than twice the standard error of the difference across seeds, "
                    "which these seeds cannot tell from chance." if weak else "."))
    return "\n".join(lines)
