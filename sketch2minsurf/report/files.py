"""The rows as the pipeline's DVC metrics files give them: the check that the store tells the truth.

The tables are built from the MLflow store (:mod:`.store`); DVC tracks what the stages wrote
beside their runs: each row's ``metrics.json`` (evaluate, baseline; its ``run.json`` names the
run) and ``summary.json`` (decode_predictions, a baseline's surfaces). :func:`rows_from_files`
gives the store's rows with the metrics those files hold, converted exactly as the stages log
them, so a table built from them equals the MLflow table when, and only when, the store holds
what DVC tracks. :func:`pipeline_files` finds a row's files among the report stage's deps.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from .store import EvalRow

__all__ = ["pipeline_files", "rows_from_files", "METRICS_FILE", "SUMMARY_FILE"]

METRICS_FILE, SUMMARY_FILE = "metrics.json", "summary.json"


def pipeline_files(deps: Iterable[str | Path], keys: Iterable[str], root: str | Path = ".") -> dict[str, list[Path]]:
    """The metrics files among ``deps`` by row: a file belongs to the row its folder is named after
    (``data/eval/<row>/metrics.json``, ``data/surfaces/<row>/summary.json``,
    ``data/eval/<key>/surfaces/summary.json``); files of rows not in ``keys`` are left out."""
    keys = set(keys)
    out: dict[str, list[Path]] = {}
    for dep in deps:
        p = Path(dep)
        if p.name not in (METRICS_FILE, SUMMARY_FILE):
            continue
        owners = [part for part in p.parts[:-1] if part in keys]
        if not owners:
            continue
        if len(owners) > 1:
            raise ValueError(f"metrics file {dep}: more than one row folder in its path (rows: {', '.join(sorted(keys))})")
        out.setdefault(owners[0], []).append(Path(root) / p)
    return out


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path}: missing; run `dvc repro` (the stage that writes it) first") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e.msg}); rerun the stage that writes it") from None


def rows_from_files(rows: Sequence[EvalRow], files: Mapping[str, Sequence[Path]]) -> list[EvalRow]:
    """``rows`` (from the store) with their metrics replaced by those of their DVC files.

    Raises ValueError, naming the row and the fix, when a row of the store has no files, a row
    with files is not in the store, or a ``run.json`` names a run other than the one the store
    reads for its row.
    """
    from sketch2minsurf.evaluation.evaluate import mlflow_metrics
    from sketch2minsurf.evaluation.surfaces import run_metrics

    stored = {r.key for r in rows}
    orphans = sorted(set(files) - stored)
    if orphans:
        raise ValueError(f"rows {', '.join(orphans)} have DVC metrics files but no evaluation run in the store; "
                         "rerun their evaluation (dvc repro --force evaluate@<row>)")
    out = []
    for r in rows:
        paths = files.get(r.key) or []
        if not any(p.name == METRICS_FILE for p in paths):
            raise ValueError(f"row {r.key} is in the MLflow store but no {METRICS_FILE} of the pipeline is its; "
                             "add the row to params.yaml (and `python -m tasks._deps --write`), or delete its run")
        metrics: dict[str, float] = {}
        for p in paths:
            data = _read(p)
            if p.name == METRICS_FILE:
                run = _read(p.parent / "run.json")
                if run.get("mlflow_run_id") != r.run_id:
                    raise ValueError(f"{p.parent / 'run.json'} names MLflow run {run.get('mlflow_run_id')} but the store's "
                                     f"run of row {r.key} is {r.run_id}; rerun `dvc repro evaluate@{r.key}` (or baseline@)")
                metrics.update(mlflow_metrics(data))
            else:
                metrics.update(run_metrics(data))
        out.append(dataclasses.replace(r, metrics=metrics))
    return out
