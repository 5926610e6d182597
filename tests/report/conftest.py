"""A real MLflow SQLite store holding contract-shaped evaluation runs (docs/evaluation-contract.md).

The runs are logged the way the evaluate and baseline stages log them (tags, params, overall and
per-test-set metrics), with made-up but consistent numbers: overall = mean over the test sets,
score_std = their standard deviation. The component under test is the table, so the store is
real and only the numbers are invented.
"""

from __future__ import annotations

import functools
import os
import re
import zlib
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pytest
import yaml

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "1")

REPO = Path(__file__).resolve().parents[2]


def _with_architectures() -> Path:
    """params.yaml with the architecture profile merged in, as a user of that profile has it: the
    tables and claims are tested with every architecture's rows (the default run has fast_vlm's)."""
    import atexit
    import shutil
    import tempfile

    from flows.dag import merge_params

    base = yaml.safe_load((REPO / "params.yaml").read_text())
    merged = merge_params(base, yaml.safe_load((REPO / "params.arch.yaml").read_text()))
    folder = Path(tempfile.mkdtemp(prefix="s2ms-report-params-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    (folder / "params.yaml").write_text(yaml.safe_dump(merged, sort_keys=False))
    return folder / "params.yaml"


PARAMS = _with_architectures()
TEST_SETS = ("line", "overlay", "sketch", "sketch_overlay", "scan")
METRICS = ("node_num_acc", "se_connect_acc", "ve_connect_acc", "connect_acc", "topology_similarity",
           "position_acc", "nodesize_acc", "score", "parse_failure_rate")


@functools.cache
def _params_text() -> str:
    return PARAMS.read_text()


def params() -> dict[str, Any]:
    return yaml.safe_load(_params_text())


@functools.cache
def all_keys() -> tuple[str, ...]:
    p = params()
    return (*p["rows"], *p["baselines"])


def fake_metrics(seed: int, decoded: bool = True) -> dict[str, float]:
    """Per-test-set metrics, their means, the score's spread and (optionally) the decode rates."""
    rng = np.random.default_rng(seed)
    out: dict[str, float] = {}
    for m in METRICS:
        per_set = rng.uniform(0.0, 0.3 if m == "parse_failure_rate" else 1.0, len(TEST_SETS))
        for s, v in zip(TEST_SETS, per_set):
            out[f"{m}.{s}"] = float(v)
        out[m] = float(per_set.mean())
        if m == "score":
            out["score_std"] = float(per_set.std())
    if decoded:
        out.update(manifold_rate=float(rng.uniform()), watertight_rate=float(rng.uniform()),
                   decode_failure_rate=float(rng.uniform(0, 0.2)))
    return out


class EvalStore:
    """One SQLite MLflow store under a temporary folder; ``log_row`` writes one evaluation run."""

    def __init__(self, root: Path):
        from mlflow.tracking import MlflowClient

        self.root = root
        self.uri = f"sqlite:///{root}/mlflow.db"
        self.client = MlflowClient(tracking_uri=self.uri)
        self._clock = 1_700_000_000_000

    def experiment(self, name: str) -> str:
        exp = self.client.get_experiment_by_name(name)
        if exp is not None:
            return exp.experiment_id
        return self.client.create_experiment(name, artifact_location=(self.root / "artifacts" / name).as_uri())

    def log_run(self, experiment: str, tags: Mapping[str, str], run_params: Mapping[str, Any],
                metrics: Mapping[str, float], status: str = "FINISHED") -> str:
        from mlflow.entities import Metric, Param

        self._clock += 1000  # a later start time for every run: "newest" is well defined
        run = self.client.create_run(self.experiment(experiment), start_time=self._clock, tags=dict(tags),
                                     run_name=tags.get("s2ms.name"))
        rid = run.info.run_id
        self.client.log_batch(rid, metrics=[Metric(k, float(v), self._clock, 0) for k, v in metrics.items()],
                              params=[Param(k, str(v)) for k, v in run_params.items()])
        self.client.set_terminated(rid, status=status, end_time=self._clock + 500)
        return rid

    def log_row(self, experiment: str, key: str, seed: int | None = None, decoded: bool = True,
                overrides: Mapping[str, str] | None = None, status: str = "FINISHED") -> tuple[str, dict[str, float]]:
        """The run the evaluate (or baseline) stage would log for params.yaml's row ``key``."""
        tags, run_params = contract_tags(key)
        tags.update(overrides or {})
        metrics = fake_metrics(seed if seed is not None else zlib.crc32(key.encode()), decoded)
        return self.log_run(experiment, tags, run_params, metrics, status), metrics


def contract_tags(key: str) -> tuple[dict[str, str], dict[str, Any]]:
    """Tags and params of row (or baseline) ``key`` of the project's params.yaml, per the contract."""
    from sketch2minsurf.evaluation.provenance import provenance_tags

    p = params()
    rows, baselines = p["rows"], p["baselines"]
    if key in rows:
        row = rows[key]
        order = f"{list(rows).index(key):03d}"
        train = {**p["train"]}
        for k, v in p["train_rows"][row["training"]].items():
            train[k] = {**train.get(k, {}), **v} if isinstance(v, dict) and isinstance(train.get(k), dict) else v
        recipe = train["recipe"]
        if recipe == "single":
            steps, b1, b2 = train["single"]["steps"], 0.0, 0.0
        else:
            steps, b1, b2 = train["stage1"]["steps"] + train["stage2"]["steps"], train["stage1"]["beta"], train["stage2"]["beta"]
        base = train.get("base_model", "tiny")
        arch = row.get("arch") or {**p["base_model"]["model"], **p["base_models"][base].get("model", {})}["arch"]
        method, temperature, top_p, training = "model", row["temperature"], row["top_p"], row["training"]
    else:
        row = baselines[key]
        order = f"{900 + list(baselines).index(key):03d}"
        recipe, steps, b1, b2, base, arch = "none", 0, 0.0, 0.0, "none", row["method"]
        method, temperature, top_p, training = row["method"], 0.0, 0.0, "none"
    tags = {
        "s2ms.kind": "evaluation", "s2ms.row": key, "s2ms.name": row["name"], "s2ms.label": row["label"],
        "s2ms.method": method, "s2ms.tables": ",".join(row["tables"]), "s2ms.order": order, "s2ms.arch": arch,
        "s2ms.recipe": recipe, "s2ms.training_runs": "",
        **provenance_tags(p, key),
    }
    run_params = {"version": row["version"], "training": training, "recipe": recipe, "steps": steps,
                  "beta_stage1": b1, "beta_stage2": b2, "temperature": temperature, "top_p": top_p, "samples": 1,
                  "images_per_set": 10, "data_fraction": 1.0, "prompt": "default", "base_model": base}
    return tags, run_params


def parse_markdown(text: str, first_header: str) -> tuple[list[str], list[list[str]], list[list[bool]]]:
    """The first Markdown table whose first header is ``first_header``: headers, cells, bold flags."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_header} |"))

    def split(line: str) -> list[str]:
        return [c.strip().replace(r"\|", "|") for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]

    headers = split(lines[start])
    cells, bold = [], []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        raw = split(line)
        assert len(raw) == len(headers), line
        bold.append([c.startswith("**") and c.endswith("**") for c in raw])
        cells.append([c.strip("*") for c in raw])
    return headers, cells, bold


@pytest.fixture(scope="session")
def store(tmp_path_factory) -> EvalStore:
    return EvalStore(tmp_path_factory.mktemp("mlflow"))


@pytest.fixture(scope="session")
def full_experiment(store) -> tuple[str, dict[str, tuple[str, dict[str, float]]]]:
    """Every row and baseline of params.yaml, logged in reverse order (the table must sort them);
    v1_1 has no decode metrics yet (decode_predictions not run)."""
    name = "s2ms-eval-full"
    logged = {k: store.log_row(name, k, decoded=(k != "v1_1")) for k in reversed(all_keys())}
    # Noise the table must ignore: a training run, a deleted evaluation run, a failed one.
    store.log_run(name, {"s2ms.kind": "training", "s2ms.row": "v1_0"}, {}, {"score": 9.0})
    deleted, _ = store.log_row(name, "v1_2", seed=99)
    store.client.delete_run(deleted)
    store.log_row(name, "v2_0", seed=98, status="FAILED")
    return name, logged
