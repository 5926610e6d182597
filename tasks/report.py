"""DVC stage ``report``: the ablation and architecture tables from the MLflow store alone.

``make_report(params_path, out_dir)`` reads the ACTIVE evaluation runs of ``evaluate.tracking``
(one per row, in the paper's order) and writes ``ablation.md/.tex/.png``,
``architectures.md/.tex/.png`` (the tables of ``report.tables``), ``report.json`` and, with
claims in the params, ``claims.md`` and ``claims.json`` into ``out_dir`` (see
:mod:`sketch2minsurf.report`), and logs them as the artifacts of one report run in the
experiment beside the evaluation one (``s2ms-eval-report``, ``s2ms.kind=report``, replacing the
earlier one). No evaluation run in the store exits 2 with one
line that says to run the evaluate stages first.

Run by ``dvc.yaml``::

    python -m tasks.report --params params.yaml --out reports
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from tasks._cli import run_stage


def make_report(params_path: str | Path, out_dir: str | Path, tracking_uri: str | None = None,
                experiment: str | None = None, log_run: bool = True) -> dict[str, Any]:
    """Build the report into ``out_dir``; with ``log_run`` also log it as the experiment's report
    run (:func:`sketch2minsurf.report.build.log_report_run`; its id is ``result["report_run"]``)."""
    from sketch2minsurf.report.build import build_report, log_report_run, report_settings

    settings = report_settings(params_path, tracking_uri, experiment)
    result = build_report(settings, out_dir)
    if log_run:
        result["report_run"] = log_report_run(settings, result)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True, help="params.yaml (evaluate.tracking, evaluate.test_sets, report)")
    ap.add_argument("--out", required=True, help="output folder of the tables")
    ap.add_argument("--tracking-uri", default=None, help="MLflow store (default: evaluate.tracking.uri)")
    ap.add_argument("--experiment", default=None, help="MLflow experiment (default: evaluate.tracking.experiment)")
    a = ap.parse_args(argv)

    def body() -> None:
        from sketch2minsurf.report.build import report_notes

        result = make_report(a.params, a.out, a.tracking_uri, a.experiment)
        for line in report_notes(result):
            print(line, file=sys.stderr)
        store = result["store"]
        verdicts = ((result.get("claims") or {}).get("json") or {}).get("verdicts") or {}
        claims = ("; claims: " + ", ".join(f"{n} {v}" for v, n in verdicts.items())) if verdicts else ""
        return (f"made {a.out}: {len(result['files'])} files from {len(store.rows)} rows of {store.experiment}{claims}; "
                f"report run {result['report_run']}")

    return run_stage(body, (ValueError, OSError), out=a.out,
                     start=f"report: building the tables and charts of the MLflow runs into {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
