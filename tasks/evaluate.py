"""DVC stage ``evaluate@<row>``: one table row's trained model scored on the five test sets.

``evaluate(data, row, train_dir, dataset_dir, renders_dir, out_dir)`` reads the ``rows.<row>``
and ``evaluate`` sections of the params mapping ``data`` and runs
:func:`sketch2minsurf.evaluation.evaluate.evaluate_row`, which writes ``predictions.jsonl``,
``metrics.json`` (DVC metrics) and ``run.json`` (the MLflow run id) under ``out_dir`` and logs
the row's run to the evaluation experiment, replacing the row's earlier runs
(docs/evaluation-contract.md). The generation is split over ``evaluate.workers`` processes
(default 2, one per core of a small machine; 1 generates in this process), with the same files.

Run by ``dvc.yaml``::

    python -m tasks.evaluate --params params.yaml --row v1_0 --train data/train/v1_0 \
        --dataset data/datasets/v1 --renders data/renders --out data/eval/v1_0
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Mapping

from tasks._cli import read_params, run_stage


def evaluate(data: Mapping[str, Any], row: str, train_dir: str | Path, dataset_dir: str | Path, renders_dir: str | Path,
             out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    from sketch2minsurf.evaluation.evaluate import evaluate_row
    from sketch2minsurf.evaluation.params import EvaluateParams, load_row, row_order
    from sketch2minsurf.evaluation.provenance import provenance_tags

    rp = load_row(data.get("rows"), row)
    params = EvaluateParams.from_dict(data["evaluate"])
    return evaluate_row(row, rp, params, train_dir, dataset_dir, renders_dir, out_dir,
                        order=row_order(data["rows"], row), progress=progress, provenance=provenance_tags(data, row))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True)
    ap.add_argument("--row", required=True, help="key of a rows entry (e.g. v1_0)")
    ap.add_argument("--train", required=True, help="the row's training folder with train.json (data/train/<training>)")
    ap.add_argument("--dataset", required=True, help="dataset folder of the row's version (test_<set>.jsonl)")
    ap.add_argument("--renders", required=True, help="renders folder (ground truth)")
    ap.add_argument("--out", required=True, help="output folder (data/eval/<row>)")
    a = ap.parse_args(argv)

    def body() -> None:
        res = evaluate(read_params(a.params, "evaluate"), a.row, a.train, a.dataset, a.renders, a.out)
        o = res["metrics"]["overall"]
        return (f"made {a.out}: score {o['score']:.4f} +- {o['score_std']:.4f} over test sets, "
                f"parse failures {o['parse_failure_rate']:.1%}, run {res['run']['mlflow_run_id']}")

    return run_stage(body, out=a.out,
                     start=f"evaluate {a.row}: generating and scoring predictions on the test sets of {a.dataset} "
                           f"into {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
