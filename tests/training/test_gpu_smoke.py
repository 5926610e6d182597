"""benchmarks/gpu_smoke.py, the prepared GPU command, run at toy size on the CPU: the same code
path (random Qwen2-VL from its config, LoRA on all linear layers, S2MS loss, timing; then the
GPU profile with a random folder as base_models.vlm.path through dvc repro of two rows)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_card_peaks_are_looked_up_by_name():
    sys.path.insert(0, str(ROOT))
    from benchmarks.gpu_smoke import card_peak

    assert card_peak("NVIDIA H100 80GB HBM3", None) == 989.4 and card_peak("NVIDIA H100 PCIe", None) == 756.0
    assert card_peak("NVIDIA H200", None) == 989.4 and card_peak("Some Card", None) is None and card_peak("x", 100.0) == 100.0


@pytest.mark.slow
def test_gpu_smoke_runs_at_toy_size(tiny_data, tmp_path):
    ds, renders = tiny_data
    out = tmp_path / "smoke"
    res = subprocess.run([sys.executable, "-m", "benchmarks.gpu_smoke", "--toy", "--dataset", str(ds), "--renders", str(renders),
                          "--out", str(out), "--pipeline-timeout", "1500"],
                         cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert res.returncode == 0, (res.stdout[-2000:], res.stderr[-4000:])
    result = json.loads((out / "result.json").read_text())
    t = result["throughput"]
    assert t["steps"] == 2 and t["tokens_per_second"] > 0 and t["trainable_params"] > 0
    assert t["image_tokens_per_picture"] == 4  # 56 px: 2 x 2 merged tokens
    assert t["mfu"] is None and t["peak_gpu_memory_gib"] is None  # no card on a CPU
    p = result["pipeline"]
    assert set(p["rows"]) == {"v3_2", "v4_2"} and all(p["rows"].values())
    params = (out / "repo" / "params.yaml").read_text()
    assert "rank: 64" in params and str((out / "qwen2_vl_2b_random").resolve()) in params  # the GPU profile, on the folder
    train = json.loads((out / "repo" / "data" / "train" / "v4_2" / "train.json").read_text())
    assert train["recipe"] == "two_stage" and set(train["runs"]) == {"stage1", "stage2"}


def test_bad_paths_are_one_line_errors(tmp_path):
    res = subprocess.run([sys.executable, "-m", "benchmarks.gpu_smoke", "--toy", "--dataset", str(tmp_path), "--renders", str(tmp_path),
                          "--out", str(tmp_path / "o")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode != 0 and "train.jsonl missing; give a dataset folder" in res.stderr
