"""DVC stage ``baseline@<key>``: a row that learns nothing, scored and decoded like a model row.

``baseline(data, key, dataset_dir, renders_dir, out_dir)`` reads ``baselines.<key>`` and
``evaluate`` from the params mapping ``data``: the classical baseline skeletonises each test
image (scikit-image, no learning), the prior answers every image with the most common training
skeleton of the version. It writes what ``evaluate@<row>`` writes (``predictions.jsonl``,
``metrics.json``, ``run.json``, one MLflow run that replaces the key's earlier ones), then
decodes the predicted skeletons into ``out_dir/surfaces/`` with the function the
``decode_predictions`` stage uses (settings: the ``decode_predictions`` section).

Run by ``dvc.yaml``::

    python -m tasks.baseline --params params.yaml --baseline classical --dataset data/datasets/v4 \
        --renders data/renders --out data/eval/classical
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Mapping

from tasks._cli import read_params, run_stage


def score_baseline(data: Mapping[str, Any], key: str, dataset_dir: str | Path, renders_dir: str | Path,
                   out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    """The evaluation half of the stage (no surfaces)."""
    from sketch2minsurf.evaluation.evaluate import evaluate_baseline
    from sketch2minsurf.evaluation.params import BASELINE_ORDER, EvaluateParams, load_baseline, row_order
    from sketch2minsurf.evaluation.provenance import provenance_tags

    bp = load_baseline(data.get("baselines"), key)
    params = EvaluateParams.from_dict(data["evaluate"])
    return evaluate_baseline(key, bp, params, dataset_dir, renders_dir, out_dir,
                             order=row_order(data["baselines"], key, BASELINE_ORDER), progress=progress,
                             provenance=provenance_tags(data, key))


def decode_surfaces(data: Mapping[str, Any], key: str, eval_dir: str | Path, dataset_dir: str | Path,
                    progress: bool = True) -> dict[str, Any]:
    """The surface half: the predictions of ``eval_dir`` decoded into ``eval_dir/surfaces`` (decode_predictions' function)."""
    from sketch2minsurf.evaluation.surfaces import decode_row

    return decode_row(eval_dir, Path(eval_dir) / "surfaces", data.get("decode_predictions"), dataset_dir=dataset_dir,
                      row=key, progress=progress)


def baseline(data: Mapping[str, Any], key: str, dataset_dir: str | Path, renders_dir: str | Path, out_dir: str | Path,
             progress: bool = True) -> dict[str, Any]:
    """Score, then decode: the whole stage. Returns ``{"metrics", "run", "surfaces"}``."""
    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams

    DecodePredictionsParams.from_dict(data.get("decode_predictions"))  # bad decode settings fail before the scoring
    res = score_baseline(data, key, dataset_dir, renders_dir, out_dir, progress)
    res["surfaces"] = decode_surfaces(data, key, out_dir, dataset_dir, progress)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True)
    ap.add_argument("--baseline", required=True, help="key of a baselines entry (classical, prior)")
    ap.add_argument("--dataset", required=True, help="dataset folder of the baseline's version")
    ap.add_argument("--renders", required=True, help="renders folder (ground truth)")
    ap.add_argument("--out", required=True, help="output folder (data/eval/<key>)")
    ap.add_argument("--headline", default=None, help="also write the headline numbers here (data/metrics/<key>.json)")
    a = ap.parse_args(argv)

    def body() -> None:
        res = baseline(read_params(a.params, "evaluate"), a.baseline, a.dataset, a.renders, a.out)
        o = res["metrics"]["overall"]
        s = res["surfaces"]
        if a.headline:
            from sketch2minsurf.evaluation.headline import write_headline

            write_headline(a.headline, a.out, s)
        return (f"made {a.out}: score {o['score']:.4f} +- {o['score_std']:.4f} over test sets, "
                f"parse failures {o['parse_failure_rate']:.1%}, manifold {s['manifold_rate']:.1%}, "
                f"watertight {s['watertight_rate']:.1%}, run {res['run']['mlflow_run_id']}")

    return run_stage(body, out=a.out,
                     start=f"baseline {a.baseline}: predicting, scoring and decoding the test sets of {a.dataset} "
                           f"into {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
