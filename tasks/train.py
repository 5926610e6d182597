"""DVC stage ``train``: one ablation row's LoRA fine-tuning (single- or two-stage S2MS).

``train_row(params, base_model, dataset_dir, renders_dir, out_dir)`` runs
:func:`sketch2minsurf.training.run.run_training` and writes ``out_dir/train.json`` (the recipe,
the final adapter and the MLflow run id of every stage). A training's settings are the ``train``
section of params.yaml overlaid by ``train_rows.<key>`` (``--row``); ``dvc.yaml`` declares one
``train@<key>`` stage per entry with ``foreach``, and the table rows evaluate them. A row with
``seeds: [0, 1, 2]`` trains once per seed in this one process (``out_dir/seeds/<seed>/`` for every
seed after the first; :func:`sketch2minsurf.training.run.run_seeds`).

Run by ``dvc.yaml``::

    python -m tasks.train --params params.yaml --row v4_2 --base-model data/models/tiny \
        --dataset data/datasets/v4 --renders data/renders --out data/train/v4_2
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any, Mapping

from tasks._cli import run_stage


def row_params(section: Mapping[str, Any], rows: Mapping[str, Any] | None, row: str | None):
    """The ``train`` section with the row's overrides merged in (:func:`sketch2minsurf.settings.overlay`)."""
    from sketch2minsurf.training.params import TrainParams

    from sketch2minsurf.settings import overlay

    d = dict(section or {})
    if row:
        if not rows or row not in rows:
            raise ValueError(f"no train_rows.{row} in params; known rows: {', '.join(sorted(rows or {})) or '(none)'}")
        d = overlay(d, rows[row])
    return TrainParams.from_dict(d, f"train (row {row})" if row else "train")


def row_title(rows: Mapping[str, Any] | None, training: str | None) -> str | None:
    """The table's names of the rows that evaluate ``training`` (``v4.2``; ``v1.0, v1.1`` for a
    training two rows share), for the MLflow run names; the training's key when no row uses it."""
    names = [str(r["name"]) for r in (rows or {}).values()
             if isinstance(r, Mapping) and r.get("training") == training and r.get("name") is not None]
    return ", ".join(dict.fromkeys(names)) or training


def train_row(params, base_model: str | Path, dataset_dir: str | Path, renders_dir: str | Path, out_dir: str | Path,
              lock_path: str | Path | None = "dvc.lock", row: str | None = None, title: str | None = None) -> dict[str, Any]:
    from sketch2minsurf.training.run import run_seeds

    return run_seeds(params, base_model=base_model, dataset_dir=dataset_dir, renders_dir=renders_dir,
                        out_dir=out_dir, lock_path=lock_path, row=row, title=title)


def main(argv: list[str] | None = None) -> int:
    from tasks._cli import read_params

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True)
    ap.add_argument("--base-model", required=True, help="local model folder (tiny, or a real VLM)")
    ap.add_argument("--dataset", required=True, help="dataset folder with train.jsonl")
    ap.add_argument("--renders", required=True, help="renders folder (ground truth for the Accuracy)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--row", default=None, help="name of a train_rows entry to overlay")
    ap.add_argument("--lock", default="dvc.lock", help="dvc.lock to read the dataset hash from")
    a = ap.parse_args(argv)

    def body() -> None:
        data = read_params(a.params, "train")
        params = row_params(data["train"], data.get("train_rows"), a.row)
        s = train_row(params, a.base_model, a.dataset, a.renders, a.out, a.lock, a.row, row_title(data.get("rows"), a.row))
        if "stages" not in s:  # another rank's process of a distributed run
            return f"done (rank {os.environ.get('RANK')})"
        steps = ", ".join(f"{k} {v['global_step']} steps" for k, v in s["stages"].items())
        seeds = f", seeds {', '.join(map(str, s['seeds']))}" if s.get("seeds") else ""
        return f"made {a.out}: the {s['recipe']} adapter {s['adapter']} ({steps}{seeds}), train.json"

    return run_stage(body, out=a.out,
                     start=f"train{' ' + a.row if a.row else ''}: training a LoRA adapter on {a.base_model} with "
                           f"{a.dataset} into {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
