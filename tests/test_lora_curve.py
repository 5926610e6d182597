"""benchmarks/lora_curve.py refuses settings that cannot make a curve, with one line, before any
model loads (the measured curve itself is benchmarks/RESULTS-lora-curve.md)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "lora_curve.py"


def _curve():
    spec = importlib.util.spec_from_file_location("lora_curve", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _argv(tmp_path: Path, *extra: str) -> list[str]:
    # folders that exist but hold nothing: a refusal must come from the arguments, first
    return ["--params", str(ROOT / "params.yaml"), "--base-model", str(tmp_path), "--dataset", str(tmp_path),
            "--renders", str(tmp_path), "--out", str(tmp_path / "c.json"), *extra]


@pytest.mark.parametrize("extra, says", [
    (["--recipes", "v4_2", "--steps", "5"], "multiples of 2"),
    (["--recipes", "no_such_row"], "not in train_rows"),
    (["--recipes", "v3_2", "--steps", "0"], "must be >= 1"),
    (["--recipes", "v3_2", "--steps", "6", "6"], "given twice"),
    (["--recipes", "v3_2", "--repeat-steps", "6"], "needs --repeat-seed"),
    (["--recipes", "v3_2", "v2_0"], "one dataset version"),
    (["--recipes", "v3_2", "--images", "-1"], "--images -1"),
    (["--recipes", "v3_2", "--learning-rate", "0"], "positive rate"),
])
def test_bad_arguments_are_one_line_and_exit_2(tmp_path, capsys, extra, says):
    assert _curve().main(_argv(tmp_path, *extra)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and says in err and "\n" not in err
    assert not (tmp_path / "c.json").exists()


def test_good_arguments_pass_the_checks_and_reach_the_folders(tmp_path, capsys):
    # the same call with good arguments gets past every argument check (so the refusals above
    # come from the arguments) and stops at the empty dataset folder
    assert _curve().main(_argv(tmp_path, "--recipes", "v4_2", "v3_2", "--steps", "6", "12")) == 2
    assert "no train.jsonl" in capsys.readouterr().err


def test_two_stage_steps_split_half_and_half(tmp_path):
    import yaml

    data = yaml.safe_load((ROOT / "params.yaml").read_text())
    p = _curve().recipe_params(data, "v4_2", 12, 1, 1, tmp_path)
    assert [(n, s.beta, s.steps) for n, s in p.stages()] == [("stage1", 0.5, 6), ("stage2", 1.6, 6)]
    assert p.seed == 1 and p.seeds is None and p.num_threads == 1
    assert p.tracking.uri.startswith("sqlite:///") and str(tmp_path.resolve()) in p.tracking.uri
    single = _curve().recipe_params(data, "v3_2", 12, 0, 1, tmp_path, learning_rate=2e-3)
    assert single.learning_rate == 2e-3 and p.learning_rate == data["train"]["learning_rate"]
    assert [(n, s.beta, s.steps) for n, s in single.stages()] == [("single", 0.0, 12)]
