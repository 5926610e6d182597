"""One source of truth per setting: every parameter dataclass's defaults equal ``params.yaml``.

The dataclasses sit beside the code they configure; ``params.yaml`` is what the pipeline runs.
A key the file sets must have the file's value as its dataclass default, so that reading a
setting in either place gives the same number (keys the file leaves out keep the default).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


def _sections():
    from sketch2minsurf.evaluation.params import EvaluateParams
    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams
    from sketch2minsurf.training.params import TrainParams
    from sketch2minsurf.training.pretrain import BaseModelParams
    from tasks.dataset import SheetParams
    from tasks.renders import RendersParams
    from tasks.subjects import SubjectsParams

    return {
        "subjects": SubjectsParams(), "renders": RendersParams(), "dataset.common": SheetParams(), "base_model": BaseModelParams(),
        "train": TrainParams(), "evaluate": EvaluateParams(), "decode_predictions": DecodePredictionsParams(),
    }


def _plain(v: Any) -> Any:
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def mismatches(file_value: Any, default: Any, where: str) -> list[str]:
    """Where ``default`` (a dataclass instance or a value) differs from the file's ``file_value``."""
    if dataclasses.is_dataclass(default) and isinstance(file_value, dict):
        names = {f.name for f in dataclasses.fields(default)}
        out = [f"{where}.{k}: in params.yaml but no field of {type(default).__name__}" for k in file_value if k not in names]
        for k, v in file_value.items():
            if k in names:
                out += mismatches(v, getattr(default, k), f"{where}.{k}")
        return out
    if _plain(file_value) != _plain(default):
        return [f"{where}: params.yaml has {file_value!r}, the dataclass default is {default!r}"]
    return []


@pytest.fixture(scope="module")
def params():
    return yaml.safe_load((ROOT / "params.yaml").read_text(encoding="utf-8"))


@pytest.mark.parametrize("section", ["subjects", "renders", "dataset.common", "base_model", "train", "evaluate", "decode_predictions"])
def test_dataclass_defaults_equal_params_yaml(params, section):
    value = params
    for key in section.split("."):
        value = value[key]
    bad = mismatches(value or {}, _sections()[section], section)
    assert not bad, "; ".join(bad)


def test_the_comparison_can_fail():
    from sketch2minsurf.training.params import TrainParams

    assert mismatches({"learning_rate": 1.0}, TrainParams(), "train") == [
        f"train.learning_rate: params.yaml has 1.0, the dataclass default is {TrainParams().learning_rate!r}"]
    assert mismatches({"lora": {"rank": 3}}, TrainParams(), "train")[0].startswith("train.lora.rank:")
    assert "no field" in mismatches({"nope": 1}, TrainParams(), "train")[0]
