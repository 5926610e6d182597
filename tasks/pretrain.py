"""DVC stage ``base_model``: the tiny default VLM, pretrained from scratch on every version's training set.

``make_base_model(params, dataset_dirs, renders_dir, out_dir)`` pools the training records of the
given dataset folders (their descriptions train the tokenizer and the language side; their
ground-truth skeletons give the vision tower its dense targets) and writes a local Hugging Face
model folder that :func:`sketch2minsurf.models.load_vlm` reads like a real VLM. See
:mod:`sketch2minsurf.training.pretrain` for the recipe.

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
    from sketch2minsurf.training.data import load_ground_truth, load_records
    from sketch2minsurf.training.pretrain import pretrain_tiny

    gt = load_ground_truth(renders_dir)
    records = [r for d in dataset_dirs for r in load_records(Path(d) / "train.jsonl", gt, images_root=renders_dir)]
    return pretrain_tiny(params, records, out_dir, progress=progress)


def link_model(path: str | Path, out_dir: str | Path) -> dict[str, Any]:
    """A base model that is a local VLM folder: ``out_dir/s2ms_link.json`` points at it."""
    import json

    from sketch2minsurf.io import atomic_write_text

    src = Path(path).expanduser().resolve()
    if not (src / "config.json").is_file():
        raise ValueError(f"base model path {src}: not a Hugging Face model folder (no config.json); give the local folder of the VLM")
    info = {"path": str(src), "model_type": json.loads((src / "config.json").read_text()).get("model_type", "")}
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(out_dir) / "s2ms_link.json", json.dumps(info, indent=2) + "\n")
    return info


def main(argv: list[str] | None = None) -> int:
    from sketch2minsurf.training.pretrain import BaseModelParams, PretrainCapError
    from sketch2minsurf.settings import overlay
    from tasks._cli import read_params

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True, help="params.yaml with a 'base_model' section")
    ap.add_argument("--datasets", nargs="+", required=True, help="dataset folders whose train.jsonl are pooled")
    ap.add_argument("--renders", required=True, help="renders folder (ground truth for the dense targets)")
    ap.add_argument("--out", required=True, help="model folder to write")
    ap.add_argument("--model", default=None, help="key of base_models: its overlay on base_model, or its local VLM path")
    a = ap.parse_args(argv)

    def body() -> None:
        data = read_params(a.params, "base_model")
        section = data["base_model"] or {}
        if a.model:
            models = data.get("base_models") or {}
            if a.model not in models:
                raise ValueError(f"{a.params}: no base_models.{a.model}; known: {', '.join(models) or '(none)'}")
            entry = dict(models[a.model] or {})
            if "path" in entry:
                path = entry.pop("path")
                link_model(path, a.out)
                if entry:
                    raise ValueError(f"params base_models.{a.model}: a 'path' entry takes no other keys, got {sorted(entry)}")
                return f"made {a.out}: a link to the local model {path}"
            section = overlay(section, entry)
        s = make_base_model(BaseModelParams.from_dict(section), a.datasets, a.renders, a.out)
        return (f"made {a.out}: a {s['n_parameters']:,}-parameter model, {s['vision_steps_done']} vision and "
                f"{s['steps_done']} joint steps on {s['records']} records")

    # A safety cap that fires fails the stage in one line, like bad input (no model is written).
    return run_stage(body, errors=(ValueError, PretrainCapError), out=a.out,
                     start=f"base_model{' ' + a.model if a.model else ''}: making the base model from "
                           f"{', '.join(a.datasets)} into {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
