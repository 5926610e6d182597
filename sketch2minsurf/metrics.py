"""Structural metrics and the score of a prediction against the ground truth (docs/metrics.md).

All seven metrics and the score lie in [0, 1]:

1. both skeletons are normalised by the ground truth's bounding box (subtract its minimum
   corner, divide by its largest extent, or by 1 where that is 0);
2. nodes are matched by the Hungarian algorithm (:func:`scipy.optimize.linear_sum_assignment`)
   on Euclidean distance, ``min(|P|, |G|)`` pairs;
3. ``node_num_acc`` is 1 when the node counts agree;
4. ``se_connect_acc`` / ``ve_connect_acc`` are F1 scores over solid / virtual edges, a predicted
   edge counting as a true positive when both its ends are matched and the ground truth has an
   edge of the same type between their partners (1 when neither has an edge of that type);
   ``connect_acc`` is their mean;
5. ``topology_similarity`` compares the sorted Laplacian spectra of the union graphs, the shorter
   padded with zeros: ``1 - |l_P - l_G| / max(|l_P|, |l_G|)``, 1 when both norms are 0;
6. ``position_acc`` is ``1 / (1 + mean squared distance)`` over matched pairs;
7. ``nodesize_acc`` is ``max(0, 1 - MAE / s_max)`` over matched pairs, ``s_max`` the largest
   size in either skeleton. A prediction without sizes scores 0; a matched node whose size is
   missing counts as an error of ``s_max``, so a partial set of sizes scores in between. When
   every size is 0 on both sides the sizes agree exactly and the metric is 1;
8. ``score = node_num_acc * (0.3 connect + 0.3 topology + 0.2 position + 0.2 nodesize)``.

A prediction that failed to parse or is invalid scores 0 everywhere (:data:`ZERO_METRICS`).
The ground truth must be a valid skeleton with every size given. This module imports numpy
and scipy only.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from .skeleton import MAX_COORD, SOLID, Skeleton, SkeletonError, check_skeleton_bounds, laplacian_spectra

__all__ = ["METRIC_KEYS", "ZERO_METRICS", "structural_metrics", "score", "check_ground_truth", "METRIC_BOUND",
           "matched_position_errors"]

METRIC_KEYS: tuple[str, ...] = (
    "node_num_acc",
    "se_connect_acc",
    "ve_connect_acc",
    "connect_acc",
    "topology_similarity",
    "position_acc",
    "nodesize_acc",
    "score",
)
ZERO_METRICS: dict[str, float] = dict.fromkeys(METRIC_KEYS, 0.0)
# Norms below this count as zero (spectra of edgeless graphs carry round-off only).
_EPS = 1e-12
#: Largest coordinate or size the metrics take: twice the input bound, because the relative
#: frame of a bounded skeleton moves its coordinates by up to MAX_COORD.
METRIC_BOUND = 2 * MAX_COORD
# Smallest extent a distance is divided by: with coordinates within METRIC_BOUND, normalised
# distances stay below about 1e97, so their squares and sums stay finite and the matching's
# cost matrix stays feasible (position_acc is 0 long before).
_MIN_EXTENT = 1e-90
# ufunc reductions called directly: the ndarray methods add a Python wrapper per call, which
# shows at the thousands of small arrays a second the metrics see.
_add = np.add.reduce
_min = np.minimum.reduce


def check_ground_truth(gt: Skeleton) -> None:
    """Raise :class:`SkeletonError` unless ``gt`` can serve as ground truth (every size given,
    coordinates and sizes within :data:`METRIC_BOUND`)."""
    if "_gt_checked" in gt.__dict__:  # skeletons are immutable: one check per ground truth
        return
    check_skeleton_bounds(gt, METRIC_BOUND)
    if not gt.has_sizes:
        i = int(np.flatnonzero(np.isnan(gt.sizes))[0])
        raise SkeletonError(f"ground truth node {i} has no size; the ground truth needs every size")
    gt.__dict__["_gt_checked"] = True


def _f1(tp: int, n_pred: int, n_gt: int) -> float:
    if n_pred == 0 and n_gt == 0:
        return 1.0
    return 2.0 * tp / (n_pred + n_gt)  # 2TP / (2TP + FP + FN) with FP = n_pred - TP, FN = n_gt - TP


def _padded(spectrum: np.ndarray, k: int) -> np.ndarray:
    # Spectra are ascending and >= 0, so zeros in front keep them sorted (pad, then sort).
    return spectrum if spectrum.size == k else np.concatenate([np.zeros(k - spectrum.size), spectrum])


def _topology_similarity(pred: Skeleton, gt: Skeleton, n_pred: int, n_gt: int) -> float:
    if n_pred == n_gt:
        # one LAPACK call for both spectra when neither is cached yet (see laplacian_spectra)
        lp, lg = laplacian_spectra(pred, gt)
    else:
        k = max(n_pred, n_gt)
        lp = _padded(pred.laplacian_spectrum, k)
        lg = _padded(gt.laplacian_spectrum, k)
    denom = math.sqrt(max(float(lp @ lp), float(lg @ lg)))
    if denom < _EPS:
        return 1.0
    diff = lp - lg
    return min(1.0, max(0.0, 1.0 - math.sqrt(float(diff @ diff)) / denom))


def _nodesize_acc(pred: Skeleton, gt: Skeleton, rows: np.ndarray | None, cols: np.ndarray) -> float:
    # ``rows`` is None when every predicted node is matched, in order (pair k is node k).
    if not pred.has_any_size:
        return 0.0
    s_max = max(pred.max_size, gt.max_size)
    if s_max <= 0.0:
        return 1.0  # every size is 0 on both sides: they agree exactly
    err = np.abs((pred.sizes if rows is None else pred.sizes[rows]) - gt.sizes[cols])
    if not pred.has_sizes:
        err[np.isnan(err)] = s_max  # a missing size is as wrong as a size can be
    # the sum over the count is what ndarray.mean computes, without its Python wrapper
    return max(0.0, 1.0 - float(_add(err)) / err.size / s_max)


def _true_positives(pred: Skeleton, gt: Skeleton, rows: np.ndarray | None, cols: np.ndarray) -> tuple[int, int]:
    """Solid and virtual predicted edges whose ends are matched to G nodes joined by an edge of
    the same type (``rows`` as in :func:`_nodesize_acc`)."""
    if not len(pred.edges) or not len(gt.edges):
        return 0, 0
    if rows is None:
        ends = cols[pred.edges]  # pred node k is matched to G node cols[k]
        types = pred.edge_types
    else:  # more predicted nodes than true ones: drop edges with an unmatched end
        partner = np.full(len(pred.positions), -1, dtype=np.int64)
        partner[rows] = cols
        ends = partner[pred.edges]
        kept = _min(ends, axis=1) >= 0
        ends, types = ends[kept], pred.edge_types[kept]
    a, b = ends.T
    hits = types[gt.adjacency[a, b] == types].tolist()
    tp_solid = hits.count(SOLID)
    return tp_solid, len(hits) - tp_solid


def structural_metrics(pred: Skeleton, gt: Skeleton) -> dict[str, float]:
    """The seven metrics and the score of ``pred`` against ``gt`` (see the module docstring)."""
    check_ground_truth(gt)
    # 1. Normalising by G's box is a translation and a uniform scale, so distances between
    #    normalised points are plain distances divided by G's largest extent.
    extent = gt._extent or 1.0
    if extent < _MIN_EXTENT:
        extent = _MIN_EXTENT
    # 2. Hungarian matching on Euclidean distance
    dist = cdist(pred.positions, gt.positions)
    dist /= extent
    rows, cols = linear_sum_assignment(dist)
    # 3.-4. node count and typed-edge F1. Pair k is (rows[k], cols[k]); linear_sum_assignment
    #       returns rows in order, so when the prediction is the smaller side rows is 0..n-1.
    n_pred, n_gt = len(pred.positions), len(gt.positions)
    node_num = 1.0 if n_pred == n_gt else 0.0
    in_order = n_pred <= n_gt
    tp_solid, tp_virtual = _true_positives(pred, gt, None if in_order else rows, cols)
    (ps, pv), (gs, gv) = pred.type_counts, gt.type_counts
    se = _f1(tp_solid, ps, gs)
    ve = _f1(tp_virtual, pv, gv)
    connect = 0.5 * (se + ve)
    # 5.-7. spectra, positions, sizes
    topo = _topology_similarity(pred, gt, n_pred, n_gt)
    d = dist[rows, cols]
    position = 1.0 / (1.0 + float(d @ d) / d.size)
    nodesize = _nodesize_acc(pred, gt, None if in_order else rows, cols)
    total = node_num * (0.3 * connect + 0.3 * topo + 0.2 * position + 0.2 * nodesize)
    return {
        "node_num_acc": node_num,
        "se_connect_acc": se,
        "ve_connect_acc": ve,
        "connect_acc": connect,
        "topology_similarity": topo,
        "position_acc": position,
        "nodesize_acc": nodesize,
        "score": total,
    }


def matched_position_errors(pred: Skeleton, gt: Skeleton) -> np.ndarray:
    """``(pairs, 3)`` absolute x, y, z differences of the node pairs the metrics match (the
    Hungarian matching on Euclidean distance of step 2), in the skeletons' own units: for the
    camera frame the picture spans [-1, 1], so 0.05 is 2.5 % of its width."""
    if not len(pred.positions) or not len(gt.positions):
        return np.zeros((0, 3))
    rows, cols = linear_sum_assignment(cdist(pred.positions, gt.positions))
    return np.abs(pred.positions[rows] - gt.positions[cols])


def score(pred: Skeleton | None, gt: Skeleton) -> float:
    """The score alone; ``None`` (a failed prediction) scores 0."""
    if pred is None:
        check_ground_truth(gt)
        return 0.0
    return structural_metrics(pred, gt)["score"]
