"""Evaluation fixtures: the training tests' tiny model and data, a training folder, hand-drawn test sets.

The tiny Qwen2-VL folder and its records come from ``tests/training`` (its conftest and
``tiny_fixtures``), so both suites test the same model. ``train_dir`` is a training folder as
the ``train`` stage writes it (``train.json`` and a LoRA adapter), ``eval_data`` the tiny
dataset with the five test files, and :func:`drawn_dataset` writes a dataset of hand-drawn
images (a ring, a bar) whose right answers are known, for the baselines.
"""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pytest

_TRAINING = Path(__file__).resolve().parent.parent / "training"

_spec = importlib.util.spec_from_file_location("_s2ms_training_conftest", _TRAINING / "conftest.py")
_training = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_training)
tiny_data = _training.tiny_data  # noqa: F811 - re-exported fixtures of the training tests
tiny_model_dir = _training.tiny_model_dir

from sketch2minsurf.frames import camera_to_pixel  # noqa: E402
from sketch2minsurf.skeleton import Skeleton  # noqa: E402

TEST_SETS = ("line", "overlay", "sketch", "sketch_overlay", "scan")
SIZE = 750  # the classical baseline's settings are in pixels of a 750-pixel render


@pytest.fixture(scope="session")
def eval_data(tiny_data, tmp_path_factory):
    """``(dataset_dir, renders_dir)``: the tiny records, their first three as each of the five test sets."""
    from tiny_fixtures import make_tiny_dataset

    ds, renders = make_tiny_dataset(tmp_path_factory.mktemp("eval_data"))
    first = "".join(ds.joinpath("train.jsonl").read_text().splitlines(keepends=True)[:3])
    for name in TEST_SETS:
        (ds / f"test_{name}.jsonl").write_text(first)
    return ds, renders


@pytest.fixture(scope="session")
def train_dir(tiny_model_dir, tmp_path_factory):
    """A two-stage training folder: ``train.json`` naming a (fresh) LoRA adapter of the tiny model."""
    from peft import LoraConfig, get_peft_model

    from sketch2minsurf.models.load import load_vlm

    out = tmp_path_factory.mktemp("train")
    model, _ = load_vlm(tiny_model_dir, dtype="float32")
    peft = get_peft_model(model, LoraConfig(r=2, lora_alpha=4, target_modules="all-linear"))
    peft.save_pretrained(str(out / "stage2" / "adapter"), safe_serialization=True)
    summary = {"recipe": "two_stage", "version": "v4", "row": "t", "adapter": "stage2/adapter",
               "base_model": str(tiny_model_dir), "runs": {"stage1": "run-one", "stage2": "run-two"},
               "params": {"version": "v4", "recipe": "two_stage", "single": {"beta": 0.0, "steps": 9},
                          "stage1": {"beta": 0.5, "steps": 3}, "stage2": {"beta": 1.6, "steps": 4},
                          "data_fraction": 0.5, "prompt": None, "base_model": "tiny"}}
    (out / "train.json").write_text(json.dumps(summary))
    return out


@pytest.fixture(scope="session")
def model(train_dir):
    """``(model, processor)``: the training folder's base model with its adapter merged."""
    from sketch2minsurf.evaluation.generate import load_model, load_training

    info = load_training(train_dir)
    return load_model(info.base_model, info.adapter, dtype="float32")


@pytest.fixture(scope="session")
def records(eval_data):
    """Four tiny records with prompts of four lengths, so a batch of them must be padded."""
    from dataclasses import replace

    from sketch2minsurf.training.data import load_records

    ds, _ = eval_data
    recs = load_records(ds / "train.jsonl")[:4]
    return [replace(r, prompt=r.prompt + " Be brief." * (3 * i)) for i, r in enumerate(recs)]


@pytest.fixture(scope="session")
def store(tmp_path_factory):
    """One MLflow SQLite store for the session (creating one costs seconds); tests use their own experiments."""
    return tmp_path_factory.mktemp("mlruns")


def write_params(path: Path, store: Path, experiment: str = "eval-test", **evaluate) -> Path:
    """A params file with two rows, two baselines and ``evaluate`` (overrides) on the store ``store``;
    one process unless ``workers`` says otherwise (a worker process costs seconds of imports)."""
    import yaml

    # No held-out set: the fixtures' datasets hold the five test sets only.
    ev = {"test_sets": list(TEST_SETS), "held_out": [], "max_images": 2, "samples": 1, "batch_size": 4, "max_new_tokens": 6,
          "seed": 0, "num_threads": 1, "workers": 1,
          "tracking": {"uri": f"sqlite:///{store}/mlflow.db", "artifacts": str(store / "artifacts"), "experiment": experiment}}
    ev.update(evaluate)
    data = {
        "rows": {"r0": {"name": "v0.0", "label": "first", "training": "t", "version": "v4", "temperature": 0.1,
                        "top_p": 0.5, "tables": ["ablation"]},
                 "r1": {"name": "v0.1", "label": "sampled", "training": "t", "version": "v4", "temperature": 1.0,
                        "top_p": 0.95, "tables": ["ablation", "architecture"], "arch": "qwen2_vl"}},
        "baselines": {"classical": {"name": "classical", "label": "no learning", "method": "classical", "version": "v4",
                                    "tables": ["ablation"]},
                      "prior": {"name": "prior", "label": "most common", "method": "prior", "version": "v4",
                                "tables": ["ablation"]}},
        "evaluate": ev,
        # a short relaxation: the tests check the stage's wiring, the decoder has its own tests
        "decode_predictions": {"max_skeletons": None, "sheet_count": 2, "decoder": {"max_iterations": 3}},
    }
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# ------------------------------------------------------------------------------ drawings
def ring_skeleton(radius: float = 0.5, size: float = 0.1) -> Skeleton:
    """Four nodes on a circle joined in a cycle of solid edges."""
    ang = np.deg2rad([90, 0, 270, 180])
    nodes = [{"x": float(radius * np.cos(a)), "y": float(radius * np.sin(a)), "z": 0.0, "size": size} for a in ang]
    return Skeleton.from_dict({"nodes": nodes, "edges": [{"source": i, "target": (i + 1) % 4, "type": "solid"} for i in range(4)]})


def bar_skeleton(half: float = 0.5, size: float = 0.1) -> Skeleton:
    return Skeleton.from_dict({"nodes": [{"x": -half, "y": 0.0, "z": 0.0, "size": size}, {"x": half, "y": 0.0, "z": 0.0, "size": size}],
                               "edges": [{"source": 0, "target": 1, "type": "solid"}]})


def draw(sk: Skeleton):
    """A line drawing of a ring or bar skeleton: the outlines of its tube, 3 pixels wide."""
    from PIL import Image, ImageDraw

    im = Image.new("L", (SIZE, SIZE), 255)
    d = ImageDraw.Draw(im)
    t = float(sk.sizes[0]) * (SIZE - 1) / 2
    col, row = camera_to_pixel(sk.positions[:, 0], sk.positions[:, 1], SIZE, SIZE)
    if sk.n_nodes == 4:  # a ring around the image centre
        c = (SIZE - 1) / 2
        r = float(np.hypot(col[0] - c, row[0] - c))
        for rr in (r + t, r - t):
            d.ellipse([c - rr, c - rr, c + rr, c + rr], outline=0, width=3)
    else:  # a bar with round ends
        (x0, x1), y = (float(col[0]), float(col[1])), float(row[0])
        d.line([(x0, y - t), (x1, y - t)], fill=0, width=3)
        d.line([(x0, y + t), (x1, y + t)], fill=0, width=3)
        d.arc([x0 - t, y - t, x0 + t, y + t], 90, 270, fill=0, width=3)
        d.arc([x1 - t, y - t, x1 + t, y + t], 270, 90, fill=0, width=3)
    return im


def drawn_dataset(root: Path, test: list[Skeleton], train: list[Skeleton], version: str = "v4") -> tuple[Path, Path]:
    """``(dataset_dir, renders_dir)`` laid out like the dataset stage's: drawn ``test`` images as
    every test set, ``train`` skeletons as the training records."""
    from sketch2minsurf.description import describe

    renders, ds = root / "renders", root / "datasets" / version
    (renders / "images").mkdir(parents=True, exist_ok=True)
    ds.mkdir(parents=True, exist_ok=True)
    index, tests, trains = [], [], []
    for split, sks, recs in (("test", test, tests), ("train", train, trains)):
        for k, sk in enumerate(sks):
            rid = f"{split}-{k:03d}"
            rel = f"images/{rid}_line.png"
            draw(sk).save(renders / rel)
            index.append({"id": rid, "split": split, "skeleton": sk.to_dict(), "images": {"line": rel}})
            recs.append({"messages": [{"role": "user", "content": "<image>Describe the skeleton."},
                                      {"role": "assistant", "content": describe(sk, version)}],
                         "images": [os.path.relpath(renders / rel, ds)], "id": rid})
    (renders / "index.jsonl").write_text("".join(json.dumps(e) + "\n" for e in index))
    (ds / "train.jsonl").write_text("".join(json.dumps(r) + "\n" for r in trains))
    for name in TEST_SETS:
        (ds / f"test_{name}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in tests))
    (ds / "card.json").write_text(json.dumps({"version": version, "prompt": "TextDetailed"}))
    return ds, renders
