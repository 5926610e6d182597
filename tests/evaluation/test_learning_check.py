"""The learning check's pass rule itself: answers that copy the truth pass, a blind constant fails."""

from __future__ import annotations

import pytest

from sketch2minsurf.description import describe
from sketch2minsurf.evaluation.learning_check import count_table, judge, pass_rule
from sketch2minsurf.training.data import load_ground_truth, load_records


@pytest.fixture(scope="module")
def records(tiny_data):
    ds, renders = tiny_data
    recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    assert len({r.gt.n_nodes for r in recs}) > 1  # different skeletons: no constant answer fits them all
    return recs


def test_answers_that_copy_the_truth_pass(records):
    texts = [describe(r.gt, "v4") for r in records]
    v = judge(texts, records, records, "v4", loss_true=1.0, loss_shuffled=1.5)
    assert v["parse_rate"] == 1.0 and v["node_num_acc"] == 1.0 and v["mean_score"] > 0.95
    assert v["mean_score"] > v["blind_score_test"] + 0.02
    assert v["passed"] == {"parse_rate>=0.9": True, "beats_blind": True, "true_below_shuffled": True}
    # Copied positions are off by the 2-decimal rounding at most; the blind answer's are not.
    assert max(v["position_error_median"].values()) <= 0.005
    assert min(v["blind_position_error_median"].values()) > 0.01
    table = v["node_count_table"]
    assert sum(row["images"] for row in table.values()) == len(records)
    assert all(row["right"] == 1.0 and row["predicted"] == {n: row["images"]} for n, row in table.items())


def test_a_blind_constant_fails(records):
    from sketch2minsurf.baselines import best_blind_skeleton

    blind, _ = best_blind_skeleton([r.gt for r in records], seed=0)
    for constant in (describe(blind, "v4"), describe(records[0].gt, "v4")):
        v = judge([constant] * len(records), records, records, "v4", loss_true=1.0, loss_shuffled=1.0)
        assert v["parse_rate"] == 1.0 and v["distinct_outputs"] == 1
        assert v["mean_score"] <= v["blind_score_test"] + 1e-9  # the best blind answer is the best constant
        assert v["passed"] == {"parse_rate>=0.9": True, "beats_blind": False, "true_below_shuffled": False}


def test_the_count_table_shows_which_counts_are_never_written():
    # Counts of 5 and 7 read as the shape family's usual 4 and 6 and 8, one answer unparsed.
    table = count_table([4, 6, 8, None, 6, 4], [4, 5, 8, 7, 7, 4])
    assert table["4"] == {"images": 2, "right": 1.0, "predicted": {"4": 2}}
    assert table["5"] == {"images": 1, "right": 0.0, "predicted": {"6": 1}}
    assert table["7"] == {"images": 2, "right": 0.0, "predicted": {"6": 1, "none": 1}}
    assert list(table) == ["4", "5", "7", "8"]


def test_each_condition_has_its_margin():
    assert pass_rule(0.9, 0.53, 0.5, 1.0, 1.03) == {"parse_rate>=0.9": True, "beats_blind": True, "true_below_shuffled": True}
    assert pass_rule(0.89, 0.51, 0.5, 1.0, 1.01) == {"parse_rate>=0.9": False, "beats_blind": False, "true_below_shuffled": False}
    assert pass_rule(1.0, 0.51, 0.5, 1.0, 1.01, score_margin=0.0, loss_margin=0.0)["beats_blind"]
