"""What made an evaluation run: the params hash of its row, the git commit, the DVC experiment.

Every evaluation run carries three tags (:func:`provenance_tags`):

- ``s2ms.params_hash``: SHA-256 (first 16 hex digits) of the params sections that decide the
  row's numbers (:func:`row_params`): its ``rows`` (or ``baselines``) entry, its training's
  ``train_rows`` entry with the shared ``train`` section, its base model's sections, the data
  sections of its dataset version, and ``evaluate`` without the tracking store and the worker
  count (the predictions do not depend on it). The report computes the same hash from the
  params file it reads, so a run of an earlier state of the pipeline (another profile, a
  changed row) is recognised as stale and left out;
- ``s2ms.git_commit``: ``git rev-parse HEAD`` of the working folder (``unknown`` outside git);
- ``s2ms.dvc_exp``: the DVC experiment the stage ran in (``DVC_EXP_NAME``, which
  ``dvc exp run`` sets for its stages; empty in a plain ``dvc repro``).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from typing import Any, Mapping

__all__ = ["PARAMS_HASH", "GIT_COMMIT", "DVC_EXP", "row_params", "params_hash", "git_commit", "dvc_experiment",
           "provenance_tags", "store_root", "rooted_tracking"]

PARAMS_HASH, GIT_COMMIT, DVC_EXP = "s2ms.params_hash", "s2ms.git_commit", "s2ms.dvc_exp"
# The data sections every row depends on through its dataset.
_DATA = ("subjects", "renders")
# The evaluate settings that change where the numbers go or how fast they come, not the numbers.
_NOT_NUMBERS = ("tracking", "workers")


def _section(data: Mapping[str, Any], *path: str) -> Any:
    node: Any = data
    for p in path:
        if not isinstance(node, Mapping):
            return None
        node = node.get(p)
    return node


def row_params(data: Mapping[str, Any], key: str) -> dict[str, Any]:
    """The params sections behind row (or baseline) ``key`` of the params mapping ``data``.

    Raises ValueError when ``key`` is neither a row nor a baseline.
    """
    rows = data.get("rows") or {}
    baselines = data.get("baselines") or {}
    evaluate = {k: v for k, v in (data.get("evaluate") or {}).items() if k not in _NOT_NUMBERS}
    out: dict[str, Any] = {s: data.get(s) for s in _DATA}
    out["dataset.common"] = _section(data, "dataset", "common")
    out["evaluate"] = evaluate
    if key in rows:
        row = rows[key] or {}
        training = str(row.get("training", key))
        trow = _section(data, "train_rows", training) or {}
        base = str(trow.get("base_model", "tiny"))
        version = str(trow.get("version", row.get("version", "")))
        out.update({"rows": row, "train_rows": trow, "train": {k: v for k, v in (data.get("train") or {}).items() if k != "tracking"},
                    "base_model": data.get("base_model"), "base_models": _section(data, "base_models", base),
                    "dataset.version": _section(data, "dataset", "versions", version)})
    elif key in baselines:
        b = baselines[key] or {}
        out.update({"baselines": b, "dataset.version": _section(data, "dataset", "versions", str(b.get("version", ""))),
                    "decode_predictions": data.get("decode_predictions")})
    else:
        raise ValueError(f"{key!r} is neither a key of rows nor of baselines in the params; add it or pass a row that exists")
    return out


def params_hash(data: Mapping[str, Any], key: str) -> str:
    """16 hex digits of SHA-256 over :func:`row_params` as canonical JSON."""
    text = json.dumps(row_params(data, key), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def git_commit(cwd: str | os.PathLike[str] | None = None) -> str:
    """``git rev-parse HEAD`` of ``cwd`` (the working folder), or ``unknown`` outside a repository."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def dvc_experiment() -> str:
    """The DVC experiment a stage runs in (``DVC_EXP_NAME``), empty outside ``dvc exp run``."""
    return os.environ.get("DVC_EXP_NAME", "")


def provenance_tags(data: Mapping[str, Any], key: str) -> dict[str, str]:
    """The three provenance tags of row ``key``'s evaluation run (module docstring)."""
    return {PARAMS_HASH: params_hash(data, key), GIT_COMMIT: git_commit(), DVC_EXP: dvc_experiment()}


def store_root() -> str | None:
    """The repository root a relative MLflow store lies in when a stage runs in a DVC experiment's
    temporary copy (``DVC_ROOT``, which ``dvc exp run`` sets to the project's root); else None
    (the working folder, as in ``dvc repro``). Without it a queued experiment's runs would go into
    a store inside the copy, which DVC removes afterwards."""
    return os.environ.get("DVC_ROOT") or None


def rooted_tracking(tracking):
    """``tracking`` (a ``TrackingParams``) with a relative SQLite store and artifact folder taken
    from :func:`store_root` when set."""
    from dataclasses import replace
    from pathlib import Path

    root = store_root()
    if root is None:
        return tracking
    prefix = "sqlite:///"
    uri, art = tracking.uri, tracking.artifacts
    if uri.startswith(prefix) and not uri.startswith(prefix + "/"):
        uri = prefix + str(Path(root) / uri[len(prefix):])
    if art and "://" not in art and not Path(art).is_absolute():
        art = str(Path(root) / art)
    return replace(tracking, uri=uri, artifacts=art)
