"""Structural metrics: answers worked out by hand, and invariants checked by hypothesis."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from _strategies import skeletons
from sketch2minsurf.metrics import METRIC_KEYS, ZERO_METRICS, score, structural_metrics
from sketch2minsurf.skeleton import Skeleton, SkeletonError


def approx(d: dict, **expected):
    for k, v in expected.items():
        assert d[k] == pytest.approx(v, abs=1e-12), k


def test_unequal_node_counts():
    # G: path of 3 nodes along x; P: its first two nodes with one solid edge.
    g = Skeleton([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [0.1, 0.1, 0.1], [(0, 1), (1, 2)], ["solid", "solid"])
    p = Skeleton([[0, 0, 0], [1, 0, 0]], [0.1, 0.2], [(0, 1)], ["solid"])
    m = structural_metrics(p, g)
    # Laplacian spectra: path P3 -> (0, 1, 3); one edge -> (0, 2) padded to (0, 0, 2).
    topo = 1 - math.sqrt(2) / math.sqrt(10)
    approx(m, node_num_acc=0, se_connect_acc=2 / 3, ve_connect_acc=1, connect_acc=5 / 6,
           topology_similarity=topo, position_acc=1.0, nodesize_acc=0.75, score=0.0)


def test_more_predicted_nodes_than_true_ones():
    # G: a path 0-1 solid, 1-2 virtual. P: a stray node first, then G's nodes in reverse order
    # with the same typed edges, so the matching pairs P1-G2, P2-G1, P3-G0.
    g = Skeleton([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [0.1] * 3, [(0, 1), (1, 2)], ["solid", "virtual"])
    p = Skeleton([[9, 9, 0], [2, 0, 0], [1, 0, 0], [0, 0, 0]], [0.1] * 4, [(3, 2), (2, 1)], ["solid", "virtual"])
    m = structural_metrics(p, g)
    approx(m, node_num_acc=0, se_connect_acc=1.0, ve_connect_acc=1.0, position_acc=1.0, score=0.0)
    # one more solid edge to the stray node: a false positive
    p2 = Skeleton(p.positions, p.sizes, [(3, 2), (2, 1), (0, 1)], ["solid", "virtual", "solid"])
    approx(structural_metrics(p2, g), se_connect_acc=2 / 3, ve_connect_acc=1.0)


def test_no_edges_on_either_side():
    g = Skeleton([[0, 0, 0], [1, 0, 0]], [0.1, 0.1])
    p = Skeleton([[0, 0, 0], [1, 1, 0]], [0.1, 0.1])
    m = structural_metrics(p, g)
    # squared distances 0 and 1 (extent 1): mean 0.5 -> position 1 / 1.5.
    approx(m, node_num_acc=1, se_connect_acc=1, ve_connect_acc=1, topology_similarity=1,
           position_acc=2 / 3, nodesize_acc=1, score=0.3 + 0.3 + 0.2 * 2 / 3 + 0.2)


def test_missing_and_partial_sizes():
    g = Skeleton([[0, 0, 0], [1, 0, 0]], [0.1, 0.1], [(0, 1)], ["solid"])
    none = Skeleton([[0, 0, 0], [1, 0, 0]], None, [(0, 1)], ["solid"])
    approx(structural_metrics(none, g), nodesize_acc=0.0, score=0.8)
    partial = Skeleton([[0, 0, 0], [1, 0, 0]], [0.1, None], [(0, 1)], ["solid"])
    approx(structural_metrics(partial, g), nodesize_acc=0.5, score=0.9)


def test_single_node():
    g = Skeleton([[0.3, 0.2, 0.1]], [0.2])
    p = Skeleton([[0.3, 0.2, 0.6]], [0.1])
    # G's extent is 0, so the divisor is 1: squared distance 0.25 -> position 0.8.
    approx(structural_metrics(p, g), node_num_acc=1, position_acc=0.8, nodesize_acc=0.5,
           topology_similarity=1, connect_acc=1, score=0.3 + 0.3 + 0.16 + 0.1)


def test_edge_types_must_agree():
    pos = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    g = Skeleton(pos, [0.1] * 3, [(0, 1), (1, 2), (0, 2)], ["solid", "solid", "virtual"])
    p = Skeleton(pos, [0.1] * 3, [(0, 1), (1, 2), (0, 2)], ["solid"] * 3)
    # SE: TP 2, FP 1, FN 0 -> 0.8; VE: TP 0, FN 1 -> 0; same union graph -> topology 1.
    approx(structural_metrics(p, g), se_connect_acc=0.8, ve_connect_acc=0.0, connect_acc=0.4,
           topology_similarity=1.0, score=0.3 * 0.4 + 0.3 + 0.2 + 0.2)


def test_normalisation_uses_the_ground_truth_box():
    # Scaling both skeletons by the same factor changes nothing.
    g = Skeleton([[0, 0, 0], [2, 0, 0], [2, 1, 0]], [0.1, 0.2, 0.3], [(0, 1), (1, 2)], ["solid", "virtual"])
    p = Skeleton([[0.1, 0, 0], [2, 0.2, 0], [2.2, 1, 0]], [0.1, 0.2, 0.3], [(0, 1)], ["solid"])
    a = structural_metrics(p, g)
    b = structural_metrics(p.with_positions(p.positions * 10), g.with_positions(g.positions * 10))
    for k in METRIC_KEYS:
        assert a[k] == pytest.approx(b[k], abs=1e-12)


def test_ground_truth_needs_sizes_and_failures_score_zero():
    g = Skeleton([[0, 0, 0]], None)
    with pytest.raises(SkeletonError, match="ground truth node 0 has no size"):
        structural_metrics(g, g)
    ok = Skeleton([[0, 0, 0]], [0.1])
    assert score(None, ok) == 0.0
    assert set(ZERO_METRICS) == set(METRIC_KEYS) and not any(ZERO_METRICS.values())


@given(skeletons())
def test_a_skeleton_scores_one_against_itself(s):
    m = structural_metrics(s, s)
    for k in METRIC_KEYS:
        assert m[k] == pytest.approx(1.0, abs=1e-9), k


@given(skeletons(min_nodes=1, max_nodes=12), st.randoms(use_true_random=False))
def test_scores_do_not_depend_on_the_order_of_predicted_nodes(p_and_g, rnd):
    p = p_and_g
    g = p.with_positions(p.positions + np.random.default_rng(1).normal(0, 0.05, p.positions.shape))
    order = list(range(p.n_nodes))
    rnd.shuffle(order)
    a, b = structural_metrics(p, g), structural_metrics(p.permuted(order), g)
    for k in METRIC_KEYS:
        assert a[k] == pytest.approx(b[k], abs=1e-9), k


@given(skeletons(sizes=False), skeletons())
def test_unrelated_pairs_permute_too_and_stay_in_range(p, g):
    m = structural_metrics(p, g)
    order = np.random.default_rng(p.n_nodes).permutation(p.n_nodes)
    m2 = structural_metrics(p.permuted(order), g)
    for k in METRIC_KEYS:
        assert 0.0 <= m[k] <= 1.0, (k, m[k])
        assert m[k] == pytest.approx(m2[k], abs=1e-9), k
    assert m["nodesize_acc"] == 0.0


@given(skeletons(), skeletons())
def test_every_metric_stays_in_the_unit_interval(p, g):
    m = structural_metrics(p, g)
    for k in METRIC_KEYS:
        assert 0.0 <= m[k] <= 1.0, (k, m[k])
    assert m["score"] <= m["node_num_acc"]


@given(skeletons(min_nodes=2, max_nodes=12), st.booleans())
def test_metrics_do_not_depend_on_what_is_cached(s, same_count):
    # Cold pairs take the batched spectra; warm ones and unequal counts take the cached ones.
    g = s.with_positions(s.positions + np.random.default_rng(2).normal(0, 0.05, s.positions.shape))
    p = s if same_count else Skeleton(s.positions[:-1], s.sizes[:-1])

    def copy(k):
        return Skeleton(k.positions, k.sizes, k.edges, k.edge_types, k.operators)

    cold = structural_metrics(copy(p), copy(g))
    warm_p, warm_g = copy(p), copy(g)
    _ = warm_p.laplacian_spectrum, warm_g.laplacian_spectrum, warm_g.adjacency
    assert structural_metrics(warm_p, warm_g) == cold  # bit for bit
    assert structural_metrics(warm_p, copy(g)) == cold
    one = copy(g)
    assert structural_metrics(one, one) == structural_metrics(copy(g), copy(g))
