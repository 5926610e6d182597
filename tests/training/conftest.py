"""Tiny training fixtures: hand-made skeletons drawn with PIL, ShareGPT records, a tiny VLM folder.

The records have the layout of ``tasks/dataset.py`` (image paths relative to the dataset folder,
one ``<image>`` tag per image) and the renders index holds the camera-frame ground truth, so the
training code reads them exactly as it reads the real datasets.
"""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "1")

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
pytest.importorskip("peft")

from tiny_fixtures import TINY_MODEL, make_tiny_dataset  # noqa: E402

@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    return make_tiny_dataset(tmp_path_factory.mktemp("s2ms_data"))


@pytest.fixture(scope="session")
def tiny_model_dir(tmp_path_factory, tiny_data):
    """A tiny Qwen2-VL folder: tokenizer trained on the records, random weights, saved like the stage does."""
    from sketch2minsurf.models.tiny import TinyModelConfig, build_tiny, make_processor, save_tiny
    from sketch2minsurf.models.tokenizer import train_tokenizer
    from sketch2minsurf.training.data import load_records

    ds, _ = tiny_data
    recs = load_records(ds / "train.jsonl")
    tok = train_tokenizer([r.target for r in recs] + [recs[0].prompt], TINY_MODEL["vocab_size"])
    cfg = TinyModelConfig(**TINY_MODEL)
    out = tmp_path_factory.mktemp("tiny_model")
    save_tiny(build_tiny(cfg, tok, seed=0), make_processor(tok, cfg.image_size), out, {"kind": "tiny-test"})
    return out


@pytest.fixture
def tracking(tmp_path):
    """A TrackingParams on a fresh SQLite store in tmp_path."""
    from sketch2minsurf.training.params import TrackingParams

    return TrackingParams(uri=f"sqlite:///{tmp_path}/mlruns/mlflow.db", artifacts=str(tmp_path / "mlruns" / "artifacts"),
                          experiment="test")
