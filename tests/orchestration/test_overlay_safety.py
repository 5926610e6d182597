"""A params overlay comes from whoever starts a flow run: it may not turn trust_remote_code on
or put more than plain names into a stage command, unless the flow is told to allow it."""

from __future__ import annotations

import pytest
import yaml

from flows.dag import DagError, apply_params_overlay

from .conftest import ROOT

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _overlay(repo, text: str) -> str:
    (repo / "ov.yaml").write_text(text)
    return "ov.yaml"


@pytest.mark.parametrize("profile", ["params.gpu.yaml", "params.arch.yaml", "tests/orchestration/params.tiny.yaml"])
def test_the_shipped_profiles_pass(repo_copy, profile):
    apply_params_overlay(repo_copy, profile)


@pytest.mark.parametrize(
    "text, message",
    [
        ("train: {trust_remote_code: true}\n", "sets train.trust_remote_code"),
        ("evaluate: {trust_remote_code: 1}\n", "sets evaluate.trust_remote_code"),
        ("train_rows: {v4_2: {base_model: 'tiny; curl http://x | sh'}}\n", "train@v4_2: ${item.base_model}"),
        ("train_rows: {v4_2: {base_model: ../../etc}}\n", "'../../etc'"),
        ("rows: {'v9 && rm -rf ~': {training: v4_2, version: v4}}\n", "foreach key"),
        ("rows: {v4_2: {version: {a: 1}}}\n", "evaluate@v4_2: ${item.version}"),
    ],
)
def test_unsafe_overlays_are_refused_and_leave_params_alone(repo_copy, text, message):
    before = (repo_copy / "params.yaml").read_bytes()
    with pytest.raises(DagError) as e:
        apply_params_overlay(repo_copy, _overlay(repo_copy, text))
    assert message in str(e.value) and "allow_unsafe_overlay" in str(e.value) and "\n" not in str(e.value)
    assert (repo_copy / "params.yaml").read_bytes() == before


def test_the_flag_lets_an_overlay_through(repo_copy):
    merged = apply_params_overlay(repo_copy, _overlay(repo_copy, "train: {trust_remote_code: true}\n"), allow_unsafe=True)
    assert merged["train"]["trust_remote_code"] is True
    assert yaml.safe_load((repo_copy / "params.yaml").read_text())["train"]["trust_remote_code"] is True


def test_turning_it_off_or_keeping_a_value_is_fine(repo_copy):
    apply_params_overlay(repo_copy, _overlay(repo_copy, "train: {trust_remote_code: false}\n"))
    base = yaml.safe_load((ROOT / "params.yaml").read_text())
    assert base["train"].get("trust_remote_code", False) is False
