"""Subject generator: determinism, the shape rules, hashing, and disjoint splits."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from sketch2minsurf.skeleton import SOLID, VIRTUAL
from sketch2minsurf.subjects import (
    FAMILIES,
    SubjectConfig,
    SubjectError,
    check_subject,
    content_hash,
    generate_subject,
    generate_subjects,
)


@pytest.fixture(scope="module")
def batch():
    return list(generate_subjects(11, 120))


def test_same_seed_same_subject():
    a, b = generate_subject(3, 17), generate_subject(3, 17)
    assert a.skeleton.to_json() == b.skeleton.to_json()
    assert a.hash == b.hash and a.family == b.family
    assert generate_subject(4, 17).hash != a.hash


def test_rules_hold_across_a_batch(batch):
    cfg = SubjectConfig()
    for s in batch:
        sk = s.skeleton
        assert 3 <= sk.n_nodes <= 16
        assert sk.components() == 1
        assert sk.has_sizes and (sk.sizes > 0).all()
        check_subject(sk, cfg)  # perpendicular virtual edges, clearance, decoder's own check
        assert content_hash(sk) == s.hash


def test_batch_covers_families_and_operators(batch):
    fam = Counter(s.family for s in batch)
    assert set(fam) == set(FAMILIES)
    ops = Counter(op for s in batch for op in s.skeleton.operators if op is not None)
    assert set(ops) == {"link", "merge", "offlink"}
    n_virtual = sum(int((s.skeleton.edge_types == VIRTUAL).sum()) for s in batch)
    n_solid = sum(int((s.skeleton.edge_types == SOLID).sum()) for s in batch)
    assert n_solid > n_virtual > 0


def test_virtual_edges_are_near_perpendicular(batch):
    tol = np.sin(np.radians(SubjectConfig().perpendicular_tol_deg)) + 1e-9
    for s in batch:
        sk = s.skeleton
        p = sk.positions
        for (a, b), t in zip(sk.edges.tolist(), sk.edge_types.tolist()):
            if t != VIRTUAL:
                continue
            v = (p[b] - p[a]) / np.linalg.norm(p[b] - p[a])
            for c, d in sk.edges_of_type(SOLID).tolist():
                if {c, d} & {a, b}:
                    w = (p[d] - p[c]) / np.linalg.norm(p[d] - p[c])
                    assert abs(v @ w) <= tol


def test_hash_ignores_node_order_but_not_geometry():
    sk = generate_subject(0, 5).skeleton
    order = np.random.default_rng(0).permutation(sk.n_nodes)
    assert content_hash(sk.permuted(order)) == content_hash(sk)
    moved = sk.positions.copy()
    moved[0, 0] += 0.01
    assert content_hash(sk.with_positions(moved)) != content_hash(sk)


def test_generate_subjects_skips_excluded_hashes():
    first = list(generate_subjects(2, 3))
    again = list(generate_subjects(2, 3, exclude={first[0].hash}))
    assert first[0].hash not in {s.hash for s in again}
    assert len({s.hash for s in again}) == 3


def test_check_subject_names_the_rule():
    sk = generate_subject(0, 1).skeleton
    squeezed = sk.with_positions(sk.positions * 0.05)
    with pytest.raises(SubjectError, match="apart|decoder check"):
        check_subject(squeezed)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"families": ["blob"]}, "allowed: dendritic"),
        ({"min_nodes": 2}, "3..16"),
        ({"max_nodes": 20}, "3..16"),
        ({"operator_weights": {"weld": 1.0}}, "link, merge, offlink"),
        ({"size_range": [0.2, 0.1]}, "low <= high"),
        ({"colour": "red"}, "unknown subjects setting"),
    ],
)
def test_config_rejects_bad_values(bad, match):
    with pytest.raises(SubjectError, match=match):
        SubjectConfig.from_dict(bad)


def test_stage_is_deterministic_and_splits_are_disjoint(tmp_path):
    from tasks.subjects import SubjectsParams, make_subjects

    p = SubjectsParams.from_dict({"seed": 5, "n_train": 8, "n_val": 3, "n_test": 4})
    make_subjects(p, tmp_path / "a", progress=False)
    make_subjects(p, tmp_path / "b", progress=False)
    for split in ("train", "val", "test"):
        assert (tmp_path / "a" / f"{split}.jsonl").read_bytes() == (tmp_path / "b" / f"{split}.jsonl").read_bytes()
    hashes = {
        split: [json.loads(x)["hash"] for x in (tmp_path / "a" / f"{split}.jsonl").read_text().splitlines()]
        for split in ("train", "val", "test")
    }
    assert [len(v) for v in hashes.values()] == [8, 3, 4]
    allh = sum(hashes.values(), [])
    assert len(set(allh)) == len(allh)
    # The test subjects do not depend on how many training subjects are drawn.
    bigger = SubjectsParams.from_dict({"seed": 5, "n_train": 12, "n_val": 3, "n_test": 4})
    make_subjects(bigger, tmp_path / "c", progress=False)
    assert (tmp_path / "c" / "test.jsonl").read_bytes() == (tmp_path / "a" / "test.jsonl").read_bytes()
