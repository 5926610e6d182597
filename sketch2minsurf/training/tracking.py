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

__all__ = ["open_run", "ensure_experiment", "flatten", "dataset_hash"]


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

    lock = yaml.safe_load(Path(lock_path).read_text()) or {}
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
        return mlflow.create_experiment(experiment, artifact_location=Path(artifacts).resolve().as_uri())
    return exp.experiment_id


def open_run(uri: str, experiment: str, artifacts: str, run_id_file: Path, run_name: str, tags: Mapping[str, str]):
    """Start (or resume, if ``run_id_file`` names an unfinished run) the stage's MLflow run."""
    mlflow = _mlflow()
    exp_id = ensure_experiment(uri, experiment, artifacts)
    if run_id_file.is_file():
        run_id = run_id_file.read_text().strip()
        try:
            mlflow.get_run(run_id)
            return mlflow.start_run(run_id=run_id)
        except Exception:  # noqa: BLE001 - a stale id (store wiped): start afresh
            pass
    run = mlflow.start_run(experiment_id=exp_id, run_name=run_name, tags=dict(tags))
    run_id_file.parent.mkdir(parents=True, exist_ok=True)
    run_id_file.write_text(run.info.run_id + "\n")
    return run
