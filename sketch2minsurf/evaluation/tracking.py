"""MLflow for the evaluation stages: one ACTIVE run per table row, replaced on every rerun.

:func:`log_row_run` logs a finished evaluation (tags, params, metrics, the predictions and
metrics files) as a new run of the evaluation experiment, and only when that run is complete
deletes every other ACTIVE run of the experiment with the same ``s2ms.row`` tag: a rerun
replaces the row's line in the table, never duplicates it, and a rerun that fails half-way
leaves the previous run in place (its own partial run is deleted). :func:`reopen_row_run`
lets a later stage (decode_predictions) add metrics and artifacts to the row's run by the id
that ``run.json`` records. The store helpers are those of the training stages.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

from sketch2minsurf.training.tracking import _mlflow, ensure_experiment

__all__ = ["KIND", "row_runs", "log_row_run", "reopen_row_run", "run_title"]

#: ``s2ms.kind`` of every evaluation run.
KIND = "evaluation"


def _metrics(mlflow, metrics: Mapping[str, float]) -> list:
    now = int(time.time() * 1000)
    return [mlflow.entities.Metric(k, float(v), now, 0) for k, v in metrics.items()]


def run_title(name: str, stage: str) -> str:
    """An evaluation run's name: the row as the table names it, then the stage (``v4.2 / evaluate``)."""
    from sketch2minsurf.training.tracking import run_title as title

    return title(name, stage)


def _start_time(started: float | None) -> dict[str, int]:
    """``create_run``'s start time, in ms, for work measured from ``started`` (seconds since the epoch)."""
    return {} if started is None else {"start_time": int(started * 1000)}


def row_runs(client, experiment_id: str, row: str) -> list:
    """The ACTIVE evaluation runs of ``row`` in the experiment, newest first."""
    from mlflow.entities import ViewType

    if "'" in row:
        raise ValueError(f"row key {row!r}: a quote cannot appear in an MLflow tag filter; rename the row")
    return client.search_runs(
        [experiment_id], filter_string=f"tags.`s2ms.row` = '{row}' and tags.`s2ms.kind` = '{KIND}'",
        run_view_type=ViewType.ACTIVE_ONLY, order_by=["attributes.start_time DESC"],
    )


def log_row_run(tracking, row: str, run_name: str, tags: Mapping[str, str], params: Mapping[str, Any],
                metrics: Mapping[str, float], artifacts: Iterable[str | Path] = (),
                started: float | None = None) -> dict[str, str]:
    """Log one row's evaluation as a fresh run and delete the row's earlier ACTIVE runs.

    ``tracking`` is a :class:`~sketch2minsurf.training.params.TrackingParams`. ``started`` is
    when the stage began its work (``time.time()``): the run is logged once the work is done,
    so without it the UI would show the run lasting the milliseconds of the logging. Returns
    ``{"run_id", "experiment", "tracking_uri", "experiment_id"}`` (what ``run.json`` records).
    """
    mlflow = _mlflow()
    exp_id = ensure_experiment(tracking.uri, tracking.experiment, tracking.artifacts)
    client = mlflow.tracking.MlflowClient(tracking.uri)
    all_tags = {**{k: str(v) for k, v in tags.items()}, "s2ms.kind": KIND, "s2ms.row": row}
    run = client.create_run(exp_id, run_name=run_name, tags=all_tags, **_start_time(started))
    run_id = run.info.run_id
    try:
        client.log_batch(run_id, params=[mlflow.entities.Param(k, str(v)) for k, v in params.items()])
        client.log_batch(run_id, metrics=[m for m in _metrics(mlflow, metrics)])
        for path in artifacts:
            client.log_artifact(run_id, str(path))
        client.set_terminated(run_id, "FINISHED")
    except BaseException:
        client.delete_run(run_id)  # no half-logged row in the table; the previous run stays
        raise
    for old in row_runs(client, exp_id, row):
        if old.info.run_id != run_id:
            client.delete_run(old.info.run_id)
    return {"run_id": run_id, "experiment": tracking.experiment, "experiment_id": str(exp_id), "tracking_uri": tracking.uri}


def reopen_row_run(run_json: str | Path, metrics: Mapping[str, float] | None = None,
                   artifacts: Iterable[str | Path] = (), artifact_path: str | None = None) -> str:
    """Add ``metrics`` and ``artifacts`` (under ``artifact_path``) to the run ``run.json`` names; returns its id."""
    path = Path(run_json)
    if not path.is_file():
        raise ValueError(f"{path}: missing; run the row's evaluation first (dvc repro evaluate@<row>)")
    info = json.loads(path.read_text(encoding="utf-8"))
    mlflow = _mlflow()
    client = mlflow.tracking.MlflowClient(info["tracking_uri"])
    try:
        run = client.get_run(info["mlflow_run_id"])
    except Exception as e:  # noqa: BLE001 - MlflowException for an unknown id
        raise ValueError(f"{path}: MLflow run {info['mlflow_run_id']} is not in {info['tracking_uri']}; rerun the evaluation") from e
    if run.info.lifecycle_stage != "active":
        raise ValueError(f"{path}: MLflow run {run.info.run_id} was deleted (a newer evaluation replaced it); rerun the evaluation")
    if metrics:
        client.log_batch(run.info.run_id, metrics=[m for m in _metrics(mlflow, metrics)])
    for a in artifacts:
        client.log_artifact(run.info.run_id, str(a), artifact_path)
    return run.info.run_id
