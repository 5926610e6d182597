"""Structural metrics and the score of a predicted skeleton against the ground truth (SPEC 4).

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

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from .skeleton import SOLID, VIRTUAL, Skeleton, SkeletonError

__all__ = ["METRIC_KEYS", "ZERO_METRICS", "structural_metrics", "score", "check_ground_truth"]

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


def check_ground_truth(gt: Skeleton) -> None:
    """Raise :class:`SkeletonError` unless ``gt`` can serve as ground truth (every size given)."""
    if not gt.has_sizes:
        i = int(np.flatnonzero(np.isnan(gt.sizes))[0])
        raise SkeletonError(f"ground truth node {i} has no size; the ground truth needs every size")


def _edge_f1(pred: Skeleton, gt: Skeleton, partner: np.ndarray, code: int) -> float:
    pe = pred.edges[pred.edge_types == code]
    n_gt = int(np.count_nonzero(gt.edge_types == code))
    if len(pe) == 0 and n_gt == 0:
        return 1.0
    a = partner[pe[:, 0]]
    b = partner[pe[:, 1]]
    both = (a >= 0) & (b >= 0)
    tp = int(np.count_nonzero(gt.adjacency[a[both], b[both]] == code))
    fp = len(pe) - tp
    fn = n_gt - tp
    return 2.0 * tp / (2.0 * tp + fp + fn)


def _topology_similarity(pred: Skeleton, gt: Skeleton) -> float:
    lp, lg = pred.laplacian_spectrum, gt.laplacian_spectrum
    k = max(lp.size, lg.size)
    # Padding with zeros and then sorting ascending puts the padding first.
    lp = np.sort(np.concatenate([lp, np.zeros(k - lp.size)]))
    lg = np.sort(np.concatenate([lg, np.zeros(k - lg.size)]))
    denom = max(float(np.linalg.norm(lp)), float(np.linalg.norm(lg)))
    if denom < _EPS:
        return 1.0
    return float(min(1.0, max(0.0, 1.0 - np.linalg.norm(lp - lg) / denom)))


def _nodesize_acc(pred: Skeleton, gt: Skeleton, rows: np.ndarray, cols: np.ndarray) -> float:
    ps = pred.sizes
    if np.isnan(ps).all():
        return 0.0
    s_max = max(float(np.nanmax(ps)), float(gt.sizes.max()))
    if s_max <= 0.0:
        return 1.0  # every size is 0 on both sides: they agree exactly
    err = np.abs(ps[rows] - gt.sizes[cols])
    err[np.isnan(err)] = s_max  # a missing size is as wrong as a size can be
    return max(0.0, 1.0 - float(err.mean()) / s_max)


def structural_metrics(pred: Skeleton, gt: Skeleton) -> dict[str, float]:
    """The seven metrics and the score of ``pred`` against ``gt`` (see the module docstring)."""
    check_ground_truth(gt)
    # 1. normalise both by the ground truth's bounding box
    g = gt.positions
    lo = g.min(axis=0)
    extent = float((g.max(axis=0) - lo).max())
    if extent == 0.0:
        extent = 1.0
    pn = (pred.positions - lo) / extent
    gn = (g - lo) / extent
    # 2. Hungarian matching on Euclidean distance
    dist = cdist(pn, gn)
    rows, cols = linear_sum_assignment(dist)
    partner = np.full(pred.n_nodes, -1, dtype=np.int64)
    partner[rows] = cols
    # 3.-7. the metrics
    node_num = 1.0 if pred.n_nodes == gt.n_nodes else 0.0
    se = _edge_f1(pred, gt, partner, SOLID)
    ve = _edge_f1(pred, gt, partner, VIRTUAL)
    connect = 0.5 * (se + ve)
    topo = _topology_similarity(pred, gt)
    position = 1.0 / (1.0 + float(np.mean(dist[rows, cols] ** 2)))
    nodesize = _nodesize_acc(pred, gt, rows, cols)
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


def score(pred: Skeleton | None, gt: Skeleton) -> float:
    """The score alone; ``None`` (a failed prediction) scores 0."""
    if pred is None:
        check_ground_truth(gt)
        return 0.0
    return structural_metrics(pred, gt)["score"]
