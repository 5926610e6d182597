"""Check commands say no: ``s2ms learning-check`` exits 1 with the failed conditions in one line
when its pass rule fails, and 0 when it holds."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from sketch2minsurf.cli import app
from sketch2minsurf.evaluation.cli import failed_criteria

runner = CliRunner()


def _args(model, ds, renders, out):
    return ["learning-check", "--base-model", str(model), "--dataset", str(ds), "--renders", str(renders),
            "--test-file", "train.jsonl", "--limit", "2", "--max-new-tokens", "8", "--out", str(out)]


@pytest.mark.slow
def test_an_untrained_model_fails_the_check_with_exit_1_and_one_line(tiny_model_dir, tiny_data, tmp_path):
    ds, renders = tiny_data
    r = runner.invoke(app, _args(tiny_model_dir, ds, renders, tmp_path / "report.json"))
    assert r.exit_code == 1, (r.stdout[-2000:], r.stderr[-2000:])
    report = json.loads((tmp_path / "report.json").read_text())  # the report is still written
    assert not all(report["passed"].values())
    lines = [line for line in r.stderr.splitlines() if line.startswith("learning check failed: ")]
    assert len(lines) == 1, r.stderr
    for name, ok in report["passed"].items():
        assert (name in lines[0]) is (not ok)
    assert "parse rate" in lines[0] or "mean score" in lines[0] or "loss with the true images" in lines[0]


def test_a_passing_report_exits_0_and_a_failing_one_1(tiny_data, tmp_path, monkeypatch):
    """The exit path on the pass rule's own verdicts: answers that copy the truth pass, a blind
    constant fails (the real judge on the tiny records; only the model run is left out)."""
    from sketch2minsurf.baselines import best_blind_skeleton
    from sketch2minsurf.description import describe
    from sketch2minsurf.evaluation import learning_check as lc
    from sketch2minsurf.training.data import load_ground_truth, load_records

    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    blind, _ = best_blind_skeleton([r.gt for r in recs], seed=0)
    verdicts = {
        "copy": lc.judge([describe(r.gt, "v4") for r in recs], recs, recs, "v4", loss_true=1.0, loss_shuffled=1.5),
        "blind": lc.judge([describe(blind, "v4")] * len(recs), recs, recs, "v4", loss_true=1.0, loss_shuffled=1.0),
    }
    for name, want in (("copy", 0), ("blind", 1)):
        report = {k: v for k, v in verdicts[name].items() if k != "scores"}
        monkeypatch.setattr(lc, "learning_check", lambda *a, _r=report, **k: _r)
        r = runner.invoke(app, _args(tmp_path, ds, renders, tmp_path / f"{name}.json"))
        assert r.exit_code == want, (name, r.stdout[-1000:], r.stderr[-1000:])
        assert json.loads(r.stdout)["passed"] == report["passed"]
        failed = [line for line in r.stderr.splitlines() if line.startswith("learning check failed")]
        if want == 0:
            assert failed == []
        else:
            assert failed == ["learning check failed: beats_blind (mean score "
                              f"{report['mean_score']:.3f} not above the blind answer's {report['blind_score_test']:.3f} + 0.02); "
                              "true_below_shuffled (loss with the true images 1.000 not 2% below the shuffled images' 1.000)"]


def test_a_report_without_a_pass_rule_is_a_failure():
    assert failed_criteria({}) == ["no pass rule in the report"]
    assert failed_criteria({"passed": {"x": True}}) == []
    assert failed_criteria({"passed": {"parse_rate>=0.9": False}, "parse_rate": 0.5}) == ["parse_rate>=0.9 (parse rate 0.500 < 0.9)"]
