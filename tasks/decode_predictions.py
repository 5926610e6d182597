"""DVC stage ``decode_predictions@<row>``: the surfaces of one row's predicted skeletons.

``decode_predictions(data, row, eval_dir, dataset_dir, out_dir)`` reads the ``decode_predictions``
section of the params mapping ``data`` and runs
:func:`sketch2minsurf.evaluation.surfaces.decode_row`: every distinct parsed skeleton of
``eval_dir/predictions.jsonl`` decoded once, ``surfaces.jsonl``, ``summary.json`` (DVC metrics:
manifold, watertight and decode-failure rates over the parsed predictions), ``meshes/`` and the
comparison sheet ``sheet.png`` in ``out_dir``; the rates and the sheet are added to the row's
MLflow evaluation run (the id ``eval_dir/run.json`` records). Skeletons the decoder refuses are
repaired first unless ``decode_predictions.repair`` is false; ``surfaces.jsonl`` lists each
skeleton's changes and ``summary.json`` the repaired count and share.

Run by ``dvc.yaml``::

    python -m tasks.decode_predictions --params params.yaml --row v1_0 --eval data/eval/v1_0 \
        --dataset data/datasets/v1 --out data/surfaces/v1_0
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Mapping

from sketch2minsurf.evaluation.sheets import decode_summary
from tasks._cli import run_stage


def decode_predictions(data: Mapping[str, Any], row: str, eval_dir: str | Path, dataset_dir: str | Path | None,
                       out_dir: str | Path, progress: bool = True, log_mlflow: bool = True) -> dict[str, Any]:
    """The stage's body; bad params or a missing evaluation raise ``ValueError`` naming the fix."""
    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams, decode_row

    if "decode_predictions" not in data:
        raise ValueError("params: no 'decode_predictions' section; add one (see the project's params.yaml)")
    known = set(data.get("rows") or {}) | set(data.get("baselines") or {})
    if known and row not in known:
        raise ValueError(f"no row {row!r} in params rows or baselines; known: {', '.join(sorted(known))}")
    params = DecodePredictionsParams.from_dict(data["decode_predictions"])
    ev = Path(eval_dir)
    if not (ev / "predictions.jsonl").is_file():
        raise ValueError(f"{ev}: no predictions.jsonl; run `dvc repro evaluate@{row}` first")
    if dataset_dir is not None and not Path(dataset_dir).is_dir():
        raise ValueError(f"{dataset_dir}: no such dataset folder; build it with `dvc repro dataset@vN`")
    return decode_row(ev, out_dir, params, dataset_dir=dataset_dir, row=row, log_mlflow=log_mlflow, progress=progress)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True)
    ap.add_argument("--row", required=True, help="row key (rows or baselines of params.yaml)")
    ap.add_argument("--eval", required=True, help="the row's evaluation folder (data/eval/<row>)")
    ap.add_argument("--dataset", default=None, help="dataset folder of the row's version (sheet images and truths)")
    ap.add_argument("--out", required=True, help="output folder (data/surfaces/<row>)")
    ap.add_argument("--no-mlflow", action="store_true", help="do not log to the row's MLflow run")
    ap.add_argument("--headline", default=None, help="also write the row's headline numbers here (data/metrics/<row>.json)")
    a = ap.parse_args(argv)

    def body() -> None:
        from tasks._cli import read_params

        data = read_params(a.params, "decode_predictions")
        summary = decode_predictions(data, a.row, a.eval, a.dataset, a.out, log_mlflow=not a.no_mlflow)
        if a.headline:
            from sketch2minsurf.evaluation.headline import write_headline

            write_headline(a.headline, a.eval, summary)
        return f"made {a.out}: " + decode_summary(summary)

    return run_stage(body, out=a.out, clean_stale=True,
                     start=f"decode_predictions {a.row}: decoding the parsed predictions of {a.eval} into {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
