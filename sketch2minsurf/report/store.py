"""The evaluation runs as the tables read them: ACTIVE MLflow runs tagged ``s2ms.kind=evaluation``.

One :class:`EvalRow` per ``s2ms.row`` tag, in ``s2ms.order``. Evaluation replaces a row's run
(docs/evaluation-contract.md), so two active runs for one row should not happen; if they do, the
newest finished one wins and the others are listed in ``superseded``. FAILED runs are never
read (their metrics may be partial) but are reported in ``skipped``, as are runs with no row tag.
MLflow is imported only when a store is read, and a missing SQLite file is an error here rather
than an empty database created as a side effect of reading.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["EvalRow", "StoreRead", "read_rows", "resolve_tracking_uri", "EVAL_KIND"]

EVAL_KIND = "evaluation"
_PROVENANCE = ("s2ms.params_hash", "s2ms.git_commit", "s2ms.dvc_exp")
_HOW = "run `dvc repro` (or the evaluate and baseline stages) first"


@dataclass(frozen=True)
class EvalRow:
    """One evaluated row (or baseline) as its MLflow run records it."""

    key: str                       # s2ms.row: the params key (v1_0)
    name: str                      # s2ms.name: what the table prints (v1.0)
    label: str                     # s2ms.label
    method: str                    # model | classical | prior
    tables: tuple[str, ...]        # s2ms.tables
    order: str                     # s2ms.order (zero-padded)
    arch: str                      # s2ms.arch
    recipe: str                    # single | two_stage | none
    run_id: str
    status: str
    start_time: int                # ms since the epoch
    params: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    superseded: tuple[str, ...] = ()  # older active runs of the same row, not read
    provenance: dict[str, str] = field(default_factory=dict)  # s2ms.params_hash, s2ms.git_commit, s2ms.dvc_exp

    @property
    def trained(self) -> bool:
        return self.method == "model" and self.recipe in ("single", "two_stage")

    @property
    def steps(self) -> int | None:
        if not self.trained:
            return None
        try:
            return int(float(self.params["steps"]))
        except (KeyError, ValueError):
            return None

    def metric(self, key: str) -> float | None:
        v = self.metrics.get(key)
        return None if v is None or v != v else float(v)  # NaN reads as missing

    def test_sets(self) -> list[str]:
        return sorted(k.split(".", 1)[1] for k in self.metrics if k.startswith("score."))

    def to_dict(self) -> dict[str, Any]:
        return {
            "row": self.key, "name": self.name, "label": self.label, "method": self.method,
            "tables": list(self.tables), "order": self.order, "arch": self.arch, "recipe": self.recipe,
            "run_id": self.run_id, "status": self.status, "start_time": self.start_time,
            "superseded": list(self.superseded), "provenance": dict(sorted(self.provenance.items())),
            "params": dict(sorted(self.params.items())),
            "metrics": dict(sorted(self.metrics.items())),
        }


@dataclass(frozen=True)
class StoreRead:
    tracking_uri: str
    experiment: str
    rows: list[EvalRow]
    skipped: list[dict[str, str]]  # {"run_id", "reason"}


def resolve_tracking_uri(uri: str, base: str | os.PathLike[str] | None = None) -> str:
    """A relative ``sqlite:///path`` made absolute against ``base`` (default: the working folder)."""
    prefix = "sqlite:///"
    if uri.startswith(prefix) and not uri.startswith(prefix + "/"):
        path = Path(uri[len(prefix):])
        return prefix + str((Path(base) if base is not None else Path.cwd()).joinpath(path).resolve())
    return uri


def _check_store(uri: str, experiment: str) -> None:
    prefix = "sqlite:///"
    if uri.startswith(prefix):
        path = Path(uri[len(prefix):])
        if not path.is_file():
            raise ValueError(f"no MLflow store at {path} (tracking URI {uri}), so no runs of experiment "
                             f"{experiment!r}; {_HOW}")


def _mlflow_client(uri: str):
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    os.environ.setdefault("DO_NOT_TRACK", "1")
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


def _search(client, experiment_id: str) -> list:
    from mlflow.entities import ViewType

    runs, token = [], None
    while True:
        page = client.search_runs(
            [experiment_id], filter_string=f"tags.`s2ms.kind` = '{EVAL_KIND}'",
            run_view_type=ViewType.ACTIVE_ONLY, max_results=1000, page_token=token,
            order_by=["attributes.start_time DESC"],
        )
        runs.extend(page)
        token = page.token
        if not token:
            return runs


def _row(run, superseded: tuple[str, ...]) -> EvalRow:
    tags = run.data.tags
    key = tags["s2ms.row"]
    name = tags.get("s2ms.name") or run.info.run_name or key
    tables = tuple(t.strip() for t in tags.get("s2ms.tables", "ablation").split(",") if t.strip())
    return EvalRow(
        key=key, name=name, label=tags.get("s2ms.label") or name, method=tags.get("s2ms.method", "model"),
        tables=tables, order=tags.get("s2ms.order", "999"), arch=tags.get("s2ms.arch", ""),
        recipe=tags.get("s2ms.recipe") or run.data.params.get("recipe", "none"),
        run_id=run.info.run_id, status=run.info.status, start_time=int(run.info.start_time or 0),
        params=dict(run.data.params), metrics={k: float(v) for k, v in run.data.metrics.items()},
        superseded=superseded,
        provenance={k: v for k, v in tags.items() if k in _PROVENANCE},
    )


def read_rows(tracking_uri: str, experiment: str) -> StoreRead:
    """The active evaluation runs of ``experiment``, one per row, in ``s2ms.order``.

    Raises ValueError (naming the experiment and the fix) when the store, the experiment or any
    evaluation run is missing.
    """
    _check_store(tracking_uri, experiment)
    client = _mlflow_client(tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None or exp.lifecycle_stage != "active":
        raise ValueError(f"no MLflow experiment {experiment!r} at {tracking_uri}; {_HOW}")
    runs = _search(client, exp.experiment_id)

    skipped: list[dict[str, str]] = []
    by_row: dict[str, list] = {}
    for run in runs:  # newest first
        if not run.data.tags.get("s2ms.row"):
            skipped.append({"run_id": run.info.run_id, "reason": "no s2ms.row tag"})
        elif run.info.status == "FAILED":
            skipped.append({"run_id": run.info.run_id, "reason": f"run FAILED (row {run.data.tags['s2ms.row']})"})
        else:
            by_row.setdefault(run.data.tags["s2ms.row"], []).append(run)
    if not by_row:
        extra = f" ({len(skipped)} unusable: {skipped[0]['reason']}, ...)" if skipped else ""
        raise ValueError(f"no evaluation runs in MLflow experiment {experiment!r} at {tracking_uri}{extra}; {_HOW}")

    rows = []
    for candidates in by_row.values():
        # A finished run beats a newer one still running (decode_predictions reopens runs).
        best = next((r for r in candidates if r.info.status == "FINISHED"), candidates[0])
        rows.append(_row(best, tuple(r.info.run_id for r in candidates if r is not best)))
    rows.sort(key=lambda r: (r.order, r.key))
    return StoreRead(tracking_uri=tracking_uri, experiment=experiment, rows=rows, skipped=skipped)
