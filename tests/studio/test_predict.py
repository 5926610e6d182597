"""``POST /api/predict`` through a real (tiny, untrained) model: the same chain as ``s2ms predict``."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import httpx
import pytest

pytest.importorskip("torch")

_EVAL = Path(__file__).resolve().parent.parent / "evaluation"
_spec = importlib.util.spec_from_file_location("_s2ms_eval_conftest_studio", _EVAL / "conftest.py")
_eval = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_eval)
tiny_data = _eval.tiny_data  # noqa: F811 - the evaluation tests' tiny model and training folder
tiny_model_dir = _eval.tiny_model_dir
train_dir = _eval.train_dir

from sketch2minsurf.skeleton import Skeleton  # noqa: E402

from .conftest import running, studio_settings  # noqa: E402

pytestmark = pytest.mark.slow


def wait_model(url: str) -> dict:
    for _ in range(1200):  # 0.1 s polls: a count, not a deadline
        h = httpx.get(f"{url}/api/health").json()
        if h["model_state"] != "loading":
            return h
        time.sleep(0.1)
    raise AssertionError("the model did not finish loading")


def test_predict_reads_a_sketch_under_the_grammar(tiny_model_dir, train_dir, tmp_path):
    sketch = tiny_data_image(tmp_path)
    settings = studio_settings(tmp_path / "out", model=tiny_model_dir, adapter=train_dir, max_nodes=3, max_new_tokens=600)
    with running(settings) as (url, _):
        h = wait_model(url)
        assert h["model_state"] == "ready" and h["model"].startswith(tiny_model_dir.name), h
        r = httpx.post(f"{url}/api/predict", files={"image": ("bar.png", sketch.read_bytes(), "image/png")}, timeout=600)
        assert r.status_code == 200, r.text
        res = r.json()
        # random weights, but under the grammar every text that ends parses
        assert res["status"] == "ok" and res["text"].startswith('{"node_count":')
        sk = Skeleton.from_dict(res["skeleton"])
        assert 2 <= sk.n_nodes <= 3
        got = httpx.get(url + res["files"]["description.txt"]).text
        assert got.strip() == res["text"]


def test_predict_output_that_does_not_parse_is_422(tiny_model_dir, train_dir, tmp_path):
    sketch = tiny_data_image(tmp_path)
    settings = studio_settings(tmp_path / "out", model=tiny_model_dir, adapter=train_dir, max_new_tokens=4)
    with running(settings) as (url, _):
        wait_model(url)
        r = httpx.post(f"{url}/api/predict", files={"image": ("bar.png", sketch.read_bytes(), "image/png")}, timeout=600)
        assert r.status_code == 422 and "did not parse" in r.json()["error"] and "\n" not in r.json()["error"]
        assert httpx.get(f"{url}/api/health").json()["status"] == "ok"


def tiny_data_image(tmp_path: Path) -> Path:
    """The evaluation tests' hand-drawn bar."""
    path = tmp_path / "bar.png"
    _eval.draw(_eval.bar_skeleton()).save(path)
    return path
