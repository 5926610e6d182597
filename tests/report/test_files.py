"""The table built from MLflow equals the table the pipeline's DVC metrics files give.

Every row and baseline of params.yaml is "evaluated" through the stages' own writing code: the
evaluation's files and run (``metrics.json``, ``run.json``, one MLflow run replacing the row's
earlier ones) and decode_predictions' rates added to that run from its ``summary.json``, into a
real SQLite store. Only the per-image scores are invented. The files are found where the report
stage's deps in dvc.yaml say they are.
"""

from __future__ import annotations

import json
import shutil
import time
import zlib

import numpy as np
import pytest
import yaml

from sketch2minsurf.report.build import ReportSettings, build_report
from sketch2minsurf.report.files import pipeline_files, rows_from_files
from sketch2minsurf.report.render import markdown_table
from sketch2minsurf.report import table as tables

from .conftest import REPO, TEST_SETS, contract_tags

EXPERIMENT = "s2ms-eval-files"
BUILDERS = {"ablation": tables.ablation_table, "architecture": tables.architecture_table}


def default_keys() -> tuple[str, ...]:
    """The rows and baselines of the default run, whose stages dvc.yaml holds (the architecture
    profile's rows are not among them)."""
    default = yaml.safe_load((REPO / "params.yaml").read_text())
    return (*default["rows"], *default["baselines"])


def _report_deps() -> list[str]:
    return yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["report"]["deps"]


def _evaluate(root, params, key: str, seed: int) -> None:
    """What evaluate@<key> (or baseline@<key>) and then decode_predictions@<key> write and log."""
    from sketch2minsurf.evaluation.evaluate import _finish
    from sketch2minsurf.evaluation.surfaces import log_to_run
    from sketch2minsurf.metrics import METRIC_KEYS

    rng = np.random.default_rng(seed)
    lines = [{"row": key, "test_set": s, "id": f"{s}-{j}", "status": "ok" if rng.uniform() > 0.2 else "parse_failed",
              "metrics": {m: float(rng.uniform()) for m in METRIC_KEYS}} for s in TEST_SETS for j in range(3)]
    tags, run_params = contract_tags(key)
    out = root / "data" / "eval" / key
    _finish(key, tags["s2ms.name"], params, out, lines, tags, run_params, 3, 1, time.time())
    # v1_1: no parsed prediction, so no rates (the table shows them as not measured).
    parsed = 0 if key == "v1_1" else int(rng.integers(1, 16))
    summary = {"manifold_rate": float(rng.uniform()), "watertight_rate": float(rng.uniform()),
               "decode_failure_rate": float(rng.uniform(0, 0.3)), "parsed": parsed}
    summary_json = next(p for p in pipeline_files(_report_deps(), [key], root)[key] if p.name == "summary.json")
    summary_json.parent.mkdir(parents=True, exist_ok=True)
    summary_json.write_text(json.dumps(summary, indent=2) + "\n")
    log_to_run(out / "run.json", summary, None)


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    from sketch2minsurf.evaluation.params import EvaluateParams

    root = tmp_path_factory.mktemp("pipeline")
    uri = f"sqlite:///{root}/mlflow.db"
    params = EvaluateParams.from_dict({"test_sets": list(TEST_SETS), "held_out": [], "tracking": {
        "uri": uri, "artifacts": str(root / "artifacts"), "experiment": EXPERIMENT}})
    for key in default_keys():
        _evaluate(root, params, key, zlib.crc32(key.encode()))
    _evaluate(root, params, "v4_2", 7)  # a rerun replaces the row's run and its files
    settings = ReportSettings(tracking_uri=uri, experiment=EXPERIMENT, tables=tables.TABLES, test_sets=TEST_SETS)
    return root, build_report(settings)


def test_the_report_deps_hold_every_rows_files():
    files = pipeline_files(_report_deps(), default_keys())
    assert sorted(files) == sorted(default_keys())
    assert all(sorted(p.name for p in fs) == ["metrics.json", "summary.json"] for fs in files.values())


def test_table_from_mlflow_equals_table_from_dvc_metrics(pipeline):
    root, built = pipeline
    store = built["store"]
    assert sorted(r.key for r in store.rows) == sorted(default_keys()) and not [r for r in store.rows if r.superseded]
    from_files = rows_from_files(store.rows, pipeline_files(_report_deps(), default_keys(), root))
    for mine, theirs in zip(from_files, store.rows):
        assert mine.metrics == theirs.metrics, mine.key  # exactly: the files hold what the runs hold
    for name, table in built["tables"].items():
        other = BUILDERS[name](from_files)
        assert (other.row_keys, other.rows, other.bold()) == (table.row_keys, table.rows, table.bold()), name
        assert markdown_table(other) == markdown_table(table)
        assert markdown_table(tables.test_set_table(other, from_files, TEST_SETS)) == markdown_table(
            tables.test_set_table(table, store.rows, TEST_SETS))
    v11 = next(r for r in from_files if r.key == "v1_1")
    assert v11.metric("manifold_rate") is None and v11.metric("parsed_predictions") == 0.0


def test_a_stale_or_foreign_metrics_file_shows(pipeline, tmp_path):
    root, built = pipeline
    rows = built["store"].rows
    work = tmp_path / "copy"
    shutil.copytree(root / "data", work / "data")
    files = pipeline_files(_report_deps(), default_keys(), work)
    metrics = work / "data" / "eval" / "v4_2" / "metrics.json"
    m = json.loads(metrics.read_text())
    m["overall"]["score"] += 0.25  # a newer evaluation that the store never saw
    metrics.write_text(json.dumps(m))
    table = BUILDERS["ablation"](rows_from_files(rows, files))
    assert table.rows != built["tables"]["ablation"].rows
    run = metrics.parent / "run.json"
    run.write_text(json.dumps({**json.loads(run.read_text()), "mlflow_run_id": "0" * 32}))
    with pytest.raises(ValueError, match=r"run.json names MLflow run 0{32} but the store's run of row v4_2"):
        rows_from_files(rows, files)
    with pytest.raises(ValueError, match="row v1_0 is in the MLflow store but no metrics.json"):
        rows_from_files(rows, {k: v for k, v in files.items() if k != "v1_0"})
    with pytest.raises(ValueError, match="rows extra have DVC metrics files but no evaluation run"):
        rows_from_files(rows, {**files, "extra": files["v1_0"]})
