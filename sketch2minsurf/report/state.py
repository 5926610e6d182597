"""Which runs belong to the current pipeline state: one table, one state.

The store may hold runs of earlier states (another profile's quick run, a row changed since,
a row removed from params.yaml). :func:`current_rows` keeps the runs whose ``s2ms.params_hash``
tag equals the hash the params file gives their row now
(:func:`sketch2minsurf.evaluation.provenance.params_hash`), puts them in the order of
``params.yaml`` (``rows``, then ``baselines``), and names every row it left out and why.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from .store import EvalRow

__all__ = ["StateSelection", "expected_rows", "current_rows"]


@dataclass(frozen=True)
class StateSelection:
    rows: list[EvalRow]                                          # current runs, in params order
    stale: list[dict[str, str]] = field(default_factory=list)    # {"row", "run_id", "reason"}
    missing: list[str] = field(default_factory=list)             # rows of params with no run
    unknown: list[dict[str, str]] = field(default_factory=list)  # runs of rows params does not name

    def notes(self) -> list[str]:
        out = [f"row {s['row']}: run {s['run_id']} is stale ({s['reason']}); left out, rerun `dvc repro evaluate@{s['row']}`"
               for s in self.stale]
        out += [f"row {k}: no evaluation run of the current params; left out, run `dvc repro` for it" for k in self.missing]
        out += [f"run {u['run_id']} of row {u['row']}: params.yaml has no such row; left out" for u in self.unknown]
        return out


def expected_rows(data: Mapping[str, Any]) -> dict[str, str]:
    """``{row or baseline key: params hash}`` in params order (rows first, then baselines)."""
    from sketch2minsurf.evaluation.provenance import params_hash

    keys = list((data.get("rows") or {}).keys()) + list((data.get("baselines") or {}).keys())
    return {k: params_hash(data, k) for k in keys}


def current_rows(rows: Sequence[EvalRow], expected: Mapping[str, str]) -> StateSelection:
    """The runs of ``rows`` that the params (``expected``, from :func:`expected_rows`) made."""
    from sketch2minsurf.evaluation.provenance import PARAMS_HASH

    by_key = {r.key: r for r in rows}
    keep, stale, unknown = [], [], []
    for r in rows:
        if r.key not in expected:
            unknown.append({"row": r.key, "run_id": r.run_id})
    for key, want in expected.items():
        r = by_key.get(key)
        if r is None:
            continue
        got = r.provenance.get(PARAMS_HASH)
        if got == want:
            keep.append(r)
        else:
            why = "it records no params hash" if not got else f"made with params hash {got}, the params give {want}"
            stale.append({"row": key, "run_id": r.run_id, "reason": why})
    missing = [k for k in expected if k not in by_key]
    return StateSelection(keep, stale, missing, unknown)
