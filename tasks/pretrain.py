"""DVC stage ``base_model``: the tiny default VLM, pretrained from scratch on every version's training set.

``make_base_model(params, dataset_dirs, renders_dir, out_dir)`` pools the training records of the
given dataset folders (their descriptions train the tokenizer and the language side; their
ground-truth skeletons give the vision tower its dense targets) and writes a local Hugging Face
model folder that :func:`sketch2minsurf.models.load_vlm` reads like a real VLM. See
:mod:`sketch2minsurf.models.pretrain` for the recipe.

Run by ``dvc.yaml``::

    python -m tasks.pretrain --params params.yaml --datasets data/datasets/v1 ... --renders data/renders --out data/models/tiny
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Sequence

from tasks._cli import run_stage


def make_base_model(params, dataset_dirs: Sequence[str | Path], renders_dir: str | Path, out_dir: str | Path,
                    progress: bool = True) -> dict[str, Any]:
    """Pool the records, pretrain, save into ``out_dir``; returns the summary."""
    from sketch2minsurf.models.pretrain import pretrain_tiny
    from sketch2minsurf.training.data import load_ground_truth, load_records

    gt = load_ground_truth(renders_dir)
    records = [r for d in dataset_dirs for r in load_records(Path(d) / "train.jsonl", gt)]
    return pretrain_tiny(params, records, out_dir, progress=progress)


def main(argv: list[str] | None = None) -> int:
    from sketch2minsurf.models.pretrain import BaseModelParams
    from tasks.subjects import load_section

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True, help="params.yaml with a 'base_model' section")
    ap.add_argument("--datasets", nargs="+", required=True, help="dataset folders whose train.jsonl are pooled")
    ap.add_argument("--renders", required=True, help="renders folder (ground truth for the dense targets)")
    ap.add_argument("--out", required=True, help="model folder to write")
    a = ap.parse_args(argv)

    def body() -> None:
        params = BaseModelParams.from_dict(load_section(a.params, "base_model"))
        make_base_model(params, a.datasets, a.renders, a.out)

    return run_stage(body)


if __name__ == "__main__":
    raise SystemExit(main())
