"""The intervals and verdicts on constructed per-image scores, and claims.md from a real store.

The store's runs are written by the evaluation's own code (``_finish``: metrics.json,
image_scores.json, the MLflow run and its artifacts) from invented per-image scores, so the
claims are read exactly as the report stage reads them.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from sketch2minsurf.intervals import (HOLDS, NOT_RESOLVED, REVERSED, BootstrapParams, mean_interval, paired_interval,
                                      verdict)
from sketch2minsurf.report.claims import ClaimParams, load_claims, measure_claims, row_image_values

from .conftest import TEST_SETS, contract_tags, params

FAST = BootstrapParams(resamples=2000, seed=0)


def _scores(seed: int, n: int = 60, shift: float = 0.0) -> np.ndarray:
    return np.clip(np.random.default_rng(seed).uniform(0.2, 0.6, n) + shift, 0, 1)


# ------------------------------------------------------------------------------ intervals
def test_a_clear_win_holds_a_clear_loss_is_reversed_a_tie_is_not_resolved():
    base = _scores(1)
    noise = np.random.default_rng(2).normal(0, 0.05, base.size)
    noise -= noise.mean()  # a tie is a tie on average, whatever the draw
    win = paired_interval(base + 0.1 + noise, base, FAST)
    assert 0 < win.low < win.mean < win.high and win.n == base.size
    assert verdict(win.low, win.high, "higher") == HOLDS
    assert verdict(win.low, win.high, "lower") == REVERSED  # the same data read against the other claim
    loss = paired_interval(base - 0.1 + noise, base, FAST)
    assert verdict(loss.low, loss.high, "higher") == REVERSED and verdict(loss.low, loss.high, "lower") == HOLDS
    tie = paired_interval(base + noise, base, FAST)
    assert tie.low < 0 < tie.high and verdict(tie.low, tie.high, "higher") == NOT_RESOLVED
    same = paired_interval(base, base, FAST)  # no difference at all: a point at zero, never a win
    assert (same.low, same.high, same.method) == (0.0, 0.0, "none") and verdict(0.0, 0.0, "higher") == NOT_RESOLVED


def test_pairing_sees_what_unpaired_means_cannot():
    """Hard and easy images shared by both rows: the paired interval of a small steady gain
    excludes 0 though the two rows' own intervals overlap."""
    hard_easy = np.random.default_rng(3).uniform(0.0, 1.0, 80)
    a = hard_easy + 0.03 + np.random.default_rng(4).normal(0, 0.02, hard_easy.size)
    ia, ib = mean_interval(a, FAST), mean_interval(hard_easy, FAST)
    assert ia.low < ib.high  # the rows' own intervals overlap
    assert verdict(*_ends(paired_interval(a, hard_easy, FAST)), "higher") == HOLDS


def _ends(iv):
    return iv.low, iv.high


def test_a_margin_lets_a_small_cost_hold():
    base = _scores(4)
    noise = np.random.default_rng(5).normal(0, 0.02, base.size)
    cheaper = paired_interval(base - 0.01 + noise, base, FAST)
    assert cheaper.high < 0.0  # strictly worse ...
    assert verdict(cheaper.low, cheaper.high, "higher") == REVERSED
    assert verdict(cheaper.low, cheaper.high, "higher", margin=0.05) == HOLDS  # ... but within the margin
    costly = paired_interval(base - 0.2 + noise, base, FAST)
    assert verdict(costly.low, costly.high, "higher", margin=0.05) == REVERSED


def test_the_interval_is_deterministic_with_its_seed():
    x = _scores(6)
    one, two = mean_interval(x, FAST), mean_interval(x, FAST)
    assert one == two and one.method == "BCa" and one.low < x.mean() < one.high
    other = mean_interval(x, BootstrapParams(resamples=2000, seed=1))
    assert (other.low, other.high) != (one.low, one.high)  # the seed is what fixes it
    pct = mean_interval(x, BootstrapParams(resamples=2000, method="percentile"))
    assert pct.method == "percentile" and pct.low < x.mean() < pct.high
    wide = mean_interval(x, BootstrapParams(resamples=2000, confidence=0.99))
    assert wide.low < one.low and wide.high > one.high


def test_bad_inputs_are_one_line():
    with pytest.raises(ValueError, match="one or more values"):
        mean_interval([])
    with pytest.raises(ValueError, match="finite"):
        mean_interval([0.1, float("nan")])
    with pytest.raises(ValueError, match="same images"):
        paired_interval([0.1, 0.2], [0.1])
    with pytest.raises(ValueError, match="direction"):
        verdict(0, 1, "better")
    for bad in ({"resamples": 10}, {"confidence": 1.5}, {"seed": -1}, {"method": "bca"}, {"nope": 1}):
        with pytest.raises(ValueError, match="evaluate.bootstrap"):
            BootstrapParams.from_dict(bad)


# ------------------------------------------------------------------------------ claims params
def test_the_default_claims_name_rows_of_params_yaml():
    p = params()
    claims = load_claims(p)
    known = set(p["rows"]) | set(p["baselines"])
    assert claims and all(c.a in known and c.b in known for c in claims)
    assert {c.table for c in claims} == {"ablation", "architecture"}
    # every row a claim compares that has a training of its own runs three seeds or says it does not
    seeded = {k for k, v in p["train_rows"].items() if len(v.get("seeds") or [0]) >= 3}
    for pair in (("v3_2", "v4_2"), ("v1_0", "v1_2"), ("v2_0", "v2_2")):
        assert all(p["rows"][k]["training"] in seeded for k in pair), pair


def test_bad_claims_are_one_line():
    base = {"rows": {"x": {}, "y": {}}, "evaluate": {"test_sets": ["line"], "held_out": []}}
    for entry, match in (({"claim": "c", "a": "x", "b": "x"}, "both"), ({"claim": "c", "a": "x", "b": "y", "direction": "up"},
                         "direction"), ({"claim": "c", "a": "x", "b": "y", "metric": "nope"}, "metric"),
                         ({"claim": "c", "a": "x", "b": "y", "margin": -1}, "margin"),
                         ({"claim": "c", "a": "x", "b": "y", "test_sets": ["scan"]}, "test_sets"),
                         ({"a": "x", "b": "y"}, "claim"), ({"claim": "c", "a": "x", "b": "y", "colour": 1}, "unknown")):
        with pytest.raises(ValueError, match=match):
            load_claims({**base, "claims": {"k": entry}})


# ------------------------------------------------------------------------------ measuring
def _image_scores(row: str, per_seed: list[dict[str, list[float]]], ids: list[str]) -> dict:
    from sketch2minsurf.metrics import METRIC_KEYS

    return {"row": row, "metrics": list(METRIC_KEYS), "test_sets": list(per_seed[0]), "held_out": [],
            "runs": [{"seed": k, "test_sets": {s: {"ids": ids, **{m: v for m in METRIC_KEYS}} for s, v in run.items()}}
                     for k, run in enumerate(per_seed)]}


def test_per_image_values_average_test_sets_then_seeds():
    ids = ["a", "b"]
    s = _image_scores("r", [{"line": [0.0, 1.0], "scan": [0.2, 0.6]}, {"line": [0.4, 0.0], "scan": [0.2, 0.2]}], ids)
    assert row_image_values(s, "score", ["line", "scan"]) == pytest.approx({"a": 0.2, "b": 0.45})
    assert row_image_values(s, "score", ["line"]) == pytest.approx({"a": 0.2, "b": 0.5})
    with pytest.raises(ValueError, match="no test set 'sketch'"):
        row_image_values(s, "score", ["sketch"])


def test_measure_pairs_only_shared_images_and_names_what_it_cannot_measure():
    from sketch2minsurf.report.store import EvalRow

    def row(key):
        return EvalRow(key=key, name=key, label=key, method="model", tables=("ablation",), order="0", arch="", recipe="single",
                       run_id=f"run-{key}", status="FINISHED", start_time=0)

    ids = [f"i{j}" for j in range(40)]
    b = _scores(7, 40)
    arts = {"run-a": _image_scores("a", [{"line": list(b + 0.2)}, {"line": list(b + 0.1)}], ids),
            "run-b": _image_scores("b", [{"line": list(b)}], ids[:30] + [f"x{j}" for j in range(10)]),
            "run-c": None}
    claims = [ClaimParams(name="win", claim="a beats b", a="a", b="b"),
              ClaimParams(name="gone", claim="a beats z", a="a", b="z"),
              ClaimParams(name="old", claim="a beats c", a="a", b="c")]
    res = {r["name"]: r for r in measure_claims(claims, [row("a"), row("b"), row("c")], "", ["line"], FAST,
                                                fetch=arts.__getitem__)}
    win = res["win"]
    assert win["verdict"] == HOLDS and win["images"] == 30 and win["a"]["seeds"] == 2 and win["b"]["seeds"] == 1
    assert win["difference"] == pytest.approx(0.15) and win["low"] <= 0.15 <= win["high"]
    assert res["gone"]["verdict"] == "not measured" and "z" in res["gone"]["reason"]
    assert res["old"]["verdict"] == "not measured" and "image_scores.json" in res["old"]["reason"]


# ------------------------------------------------------------------------------ from a real store
def _lines(key: str, shift: float, seed: int) -> list[dict]:
    from sketch2minsurf.metrics import METRIC_KEYS

    rng = np.random.default_rng(seed)
    hard = np.random.default_rng(0).uniform(0.1, 0.7, 20)  # the same images are hard for every row
    return [{"row": key, "test_set": s, "id": f"test-{j:05d}", "sample": 0, "status": "ok",
             "metrics": {m: float(np.clip(hard[j] + shift + rng.normal(0, 0.03), 0, 1)) for m in METRIC_KEYS}}
            for s in TEST_SETS for j in range(20)]


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """v4_2 clearly above v3_2 (three seeds each), v1_1 level with v1_0, v1_2 clearly below v1_1:
    written and logged by the evaluation's own code."""
    from sketch2minsurf.evaluation.evaluate import _finish
    from sketch2minsurf.evaluation.params import EvaluateParams

    root = tmp_path_factory.mktemp("claims")
    uri = f"sqlite:///{root}/mlflow.db"
    ev = EvaluateParams.from_dict({"test_sets": list(TEST_SETS), "held_out": [], "bootstrap": {"resamples": 2000},
                                   "tracking": {"uri": uri, "artifacts": str(root / "artifacts"), "experiment": "claims"}})
    shifts = {"v3_2": 0.0, "v4_2": 0.15, "v1_0": 0.0, "v1_1": 0.0, "v1_2": -0.2}
    for n, (key, shift) in enumerate(shifts.items()):
        tags, run_params = contract_tags(key)
        seeds = [(s, _lines(key, shift, 10 * n + s)) for s in ((0, 1, 2) if key in ("v3_2", "v4_2") else (0,))]
        _finish(key, tags["s2ms.name"], ev, root / "eval" / key, seeds[0][1], tags, run_params, 20, 1, time.time(),
                seed_runs=seeds)
    return root, uri, ev


def test_claims_md_and_json_from_the_stores_current_runs(evaluated, tmp_path):
    from sketch2minsurf.report.build import ReportSettings, build_report, log_report_run
    from sketch2minsurf.report.table import TABLES

    root, uri, ev = evaluated
    p = params()
    claims = tuple(c for c in load_claims(p) if c.name in ("s2ms_loss", "sampling_diversity", "extended_training",
                                                           "grammar"))
    settings = ReportSettings(tracking_uri=uri, experiment="claims", tables=TABLES, test_sets=TEST_SETS, claims=claims,
                              bootstrap=ev.bootstrap)
    out = tmp_path / "reports"
    result = build_report(settings, out)
    data = json.loads((out / "claims.json").read_text())
    by = {c["name"]: c for c in data["claims"]}
    assert by["s2ms_loss"]["verdict"] == HOLDS and by["s2ms_loss"]["a"]["seeds"] == by["s2ms_loss"]["b"]["seeds"] == 3
    assert by["s2ms_loss"]["images"] == 20 and 0.1 < by["s2ms_loss"]["difference"] < 0.2
    assert by["sampling_diversity"]["verdict"] == NOT_RESOLVED
    assert by["extended_training"]["verdict"] == HOLDS  # claimed lower, and it is
    assert by["grammar"]["verdict"] == "not measured" and "v4_2_free" in by["grammar"]["reason"]
    md = (out / "claims.md").read_text()
    assert md == result["claims"]["markdown"]
    for c in data["claims"]:
        assert c["claim"] in md
    assert "| **holds** |" in md and "not resolved at this scale" in md and "How to read the verdicts" in md
    assert data["verdicts"] == {HOLDS: 2, NOT_RESOLVED: 1, "not measured": 1}

    # The tables show the seeds and every row's interval over images.
    from .conftest import parse_markdown

    headers, cells, _ = parse_markdown((out / "ablation.md").read_text(), "Model setting")
    by_row = {c[0].rsplit("(", 1)[-1].rstrip(")"): dict(zip(headers, c)) for c in cells}
    v42 = json.loads((root / "eval" / "v4_2" / "metrics.json").read_text())["overall"]
    assert by_row["v4.2"]["Seeds"] == "3" and float(by_row["v4.2"]["Score, seed mean"]) == pytest.approx(
        v42["score_seed_mean"], abs=5e-4)
    assert by_row["v4.2"]["Seed min–max"] == f"{v42['score_seed_min']:.3f}–{v42['score_seed_max']:.3f}"
    assert by_row["v1.0"]["Seeds"] == "1" and by_row["v1.0"]["Score, seed mean"] == "—"
    low, high = (float(x) for x in by_row["v1.0"]["Score CI"].split("–"))
    assert low < float(by_row["v1.0"]["Evaluation Score"]) < high

    # The report's MLflow run holds the files; a second report replaces it.
    first = log_report_run(settings, result)
    second = log_report_run(settings, result)
    from mlflow.tracking import MlflowClient

    c = MlflowClient(uri)
    assert c.get_run(first).info.lifecycle_stage == "deleted"
    run = c.get_run(second)
    assert run.data.tags["s2ms.kind"] == "report" and run.data.tags["s2ms.claim.s2ms_loss"] == HOLDS
    # beside the evaluation experiment, whose every run stays a row's evaluation
    assert c.get_experiment(run.info.experiment_id).name == "claims-report"
    evals = c.search_runs([c.get_experiment_by_name("claims").experiment_id])
    assert {r.data.tags["s2ms.kind"] for r in evals} == {"evaluation"}
    assert run.data.metrics["claim.s2ms_loss.difference"] == pytest.approx(by["s2ms_loss"]["difference"])
    assert {"claims.md", "claims.json", "ablation.md"} <= {a.path for a in c.list_artifacts(second)}
    # The report run is no row of the tables.
    assert [r.key for r in build_report(settings)["store"].rows] == ["v1_0", "v1_1", "v1_2", "v3_2", "v4_2"]
