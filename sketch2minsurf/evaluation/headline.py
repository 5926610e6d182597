"""A row's headline numbers in one small file: what ``dvc metrics show`` and ``dvc exp show`` list.

``data/metrics/<row>.json`` holds four numbers, each over the row's test sets (the mean of the
test-set means, as the tables print them):

- ``score``: the Evaluation Score;
- ``parse_rate``: share of predictions that parse into a valid skeleton (1 - parse-failure rate);
- ``manifold_rate``: share of the parsed predictions whose decoded surface is edge-manifold;
- ``count_acc``: node-count accuracy (``node_num_acc``).

The per-test-set numbers stay in the evaluation's ``metrics.json`` and the surfaces'
``summary.json``, which DVC tracks as plain outputs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

from sketch2minsurf.io import atomic_write_text

__all__ = ["HEADLINE_KEYS", "headline", "write_headline"]

HEADLINE_KEYS = ("score", "parse_rate", "manifold_rate", "count_acc")


def headline(metrics: Mapping[str, Any], summary: Mapping[str, Any]) -> dict[str, float | None]:
    """The four numbers from an evaluation's ``metrics.json`` and the surfaces' ``summary.json``."""
    o = metrics.get("overall") or {}
    missing = [k for k in ("score", "parse_failure_rate", "node_num_acc") if k not in o]
    if missing:
        raise ValueError(f"metrics.json: no overall {', '.join(missing)}; rerun the row's evaluation")
    rate = summary.get("manifold_rate")
    return {"score": float(o["score"]), "parse_rate": 1.0 - float(o["parse_failure_rate"]),
            "manifold_rate": None if rate is None else float(rate), "count_acc": float(o["node_num_acc"])}


def write_headline(path: str | Path, eval_dir: str | Path, summary: Mapping[str, Any]) -> Path:
    """``path`` (atomically) from ``eval_dir/metrics.json`` and the decode ``summary``."""
    src = Path(eval_dir) / "metrics.json"
    if not src.is_file():
        raise ValueError(f"{src}: missing; run the row's evaluation first")
    numbers = headline(json.loads(src.read_text(encoding="utf-8")), summary)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(path, json.dumps(numbers, indent=2) + "\n")
