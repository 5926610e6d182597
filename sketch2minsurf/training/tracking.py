"""MLflow for training stages: one run per stage in a SQLite store, resumable, failures marked.

The run id is kept in the stage folder while the stage runs, so a stage killed mid-way and
started again logs into the *same* run (its curves continue from the checkpoint's step), and is
written into the stage's DVC output when it ends. Telemetry is off before mlflow is imported.
Nothing here imports torch or transformers (the evaluation and decode stages log through it);
the Trainer callback lives in :mod:`.callback`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

__all__ = ["open_run", "open_parent_run", "close_parent_run", "ensure_experiment", "flatten", "dataset_hash",
           "run_title", "EXPERIMENT_KIND_TAG", "CLASSIC_KIND"]

#: The experiment tag by which MLflow 3's UI picks an experiment's page: without it, an
#: experiment whose runs log no models is taken for a GenAI one and opens on "Send your first
#: trace" instead of the runs table. ``custom_model_development`` is the UI's "Machine learning"
#: type (the value the UI itself writes when the type is chosen by hand).
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
CLASSIC_KIND = "custom_model_development"
#: The tag by which MLflow draws a run under its parent in the runs table.
PARENT_TAG = "mlflow.parentRunId"


def run_title(row: str, stage: str) -> str:
    """A run's name as the runs table shows it: the table row, then the stage (``v4.2 / stage2``)."""
    return f"{row} / {stage}"


def _mlflow():
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    os.environ.setdefault("DO_NOT_TRACK", "1")
    import mlflow

    return mlflow


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested params as ``a.b.c`` keys with string values (what MLflow stores)."""
    out: dict[str, str] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = json.dumps(v) if isinstance(v, (list, tuple)) else str(v)
    return out


def dataset_hash(dataset_dir: str | Path, lock_path: str | Path | None) -> str:
    """The DVC md5 of ``dataset_dir`` as ``dvc.lock`` records it, or ``"untracked"``."""
    if lock_path is None or not Path(lock_path).is_file():
        return "untracked"
    import yaml

    # libyaml's loader when built in: the lock of a full pipeline is 0.4 MB, a second in Python's
    lock = yaml.load(Path(lock_path).read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader)) or {}
    want = os.path.normpath(str(dataset_dir))
    for stage in (lock.get("stages") or {}).values():
        for out in stage.get("outs") or []:
            if os.path.normpath(out.get("path", "")) == want or want.endswith(os.sep + os.path.normpath(out.get("path", "#"))):
                return str(out.get("md5", "untracked"))
    return "untracked"


def _ensure_sqlite_dir(uri: str) -> None:
    if uri.startswith("sqlite:///"):
        Path(uri[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)


def ensure_experiment(uri: str, experiment: str, artifacts: str) -> str:
    """Point mlflow at ``uri`` and return the id of ``experiment``, created with its artifacts under ``artifacts``."""
    mlflow = _mlflow()
    _ensure_sqlite_dir(uri)
    mlflow.set_tracking_uri(uri)
    exp = mlflow.get_experiment_by_name(experiment)
    if exp is None:
        Path(artifacts).mkdir(parents=True, exist_ok=True)
        return mlflow.create_experiment(experiment, artifact_location=Path(artifacts).resolve().as_uri(),
                                        tags={EXPERIMENT_KIND_TAG: CLASSIC_KIND})
    if EXPERIMENT_KIND_TAG not in exp.tags:
        # A store made before the tag was set: mark it too; a type someone chose in the UI stays.
        mlflow.tracking.MlflowClient(uri).set_experiment_tag(exp.experiment_id, EXPERIMENT_KIND_TAG, CLASSIC_KIND)
    return exp.experiment_id


def open_run(uri: str, experiment: str, artifacts: str, run_id_file: Path, run_name: str, tags: Mapping[str, str],
             parent_run_id: str | None = None):
    """Start (or resume, if ``run_id_file`` names an unfinished run) the stage's MLflow run,
    as a child of ``parent_run_id`` when given (the row's training run)."""
    mlflow = _mlflow()
    exp_id = ensure_experiment(uri, experiment, artifacts)
    if run_id_file.is_file():
        run_id = run_id_file.read_text().strip()
        try:
            mlflow.get_run(run_id)
            return mlflow.start_run(run_id=run_id)
        except Exception:  # noqa: BLE001 - a stale id (store wiped): start afresh
            pass
    tags = {**dict(tags), **({PARENT_TAG: parent_run_id} if parent_run_id else {})}
    run = mlflow.start_run(experiment_id=exp_id, run_name=run_name, tags=tags)
    run_id_file.parent.mkdir(parents=True, exist_ok=True)
    run_id_file.write_text(run.info.run_id + "\n")
    return run


def open_parent_run(uri: str, experiment: str, artifacts: str, run_id_file: Path, run_name: str,
                    tags: Mapping[str, str]) -> str:
    """The id of the row's training run, which holds its stages' runs as children.

    Opened before the first stage and closed after the last (:func:`close_parent_run`), so its
    start and end times span the whole training. Made with the client, not as the active run:
    the active run is the stage's, which the Trainer callback logs into. A training started
    again after a kill reopens the run that ``run_id_file`` names.
    """
    mlflow = _mlflow()
    exp_id = ensure_experiment(uri, experiment, artifacts)
    client = mlflow.tracking.MlflowClient(uri)
    if run_id_file.is_file():
        run_id = run_id_file.read_text().strip()
        try:
            if client.get_run(run_id).info.lifecycle_stage == "active":
                client.update_run(run_id, status="RUNNING")
                return run_id
        except Exception:  # noqa: BLE001 - a stale id (store wiped): start afresh
            pass
    run_id = client.create_run(exp_id, run_name=run_name, tags=dict(tags)).info.run_id
    run_id_file.parent.mkdir(parents=True, exist_ok=True)
    run_id_file.write_text(run_id + "\n")
    return run_id


def close_parent_run(uri: str, run_id: str, ok: bool, params: Mapping[str, Any] | None = None,
                     artifacts: tuple[str | Path, ...] = ()) -> None:
    """End the row's training run FINISHED (after logging ``params`` and ``artifacts``) or FAILED."""
    mlflow = _mlflow()
    client = mlflow.tracking.MlflowClient(uri)
    if ok:
        have = client.get_run(run_id).data.params
        new = {k: v for k, v in flatten(params or {}).items() if k not in have}
        if new:
            client.log_batch(run_id, params=[mlflow.entities.Param(k, v) for k, v in new.items()])
        for a in artifacts:
            client.log_artifact(run_id, str(a))
    client.set_terminated(run_id, "FINISHED" if ok else "FAILED")
