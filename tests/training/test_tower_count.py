"""The stride-8 node heatmap (training/heatmap.py, benchmarks/tower_count.py) and benchmarks/count_ceiling.py."""

from __future__ import annotations

import numpy as np
import torch

from benchmarks.count_ceiling import through_node_bends
from sketch2minsurf.training.heatmap import focal_loss, heat_target, peak_counts
from sketch2minsurf.skeleton import SOLID, Skeleton


def _chain(xy, sizes=None):
    n = len(xy)
    pos = np.c_[np.asarray(xy, float), np.zeros(n)]
    return Skeleton(pos, np.full(n, 0.1) if sizes is None else np.asarray(sizes), [(i, i + 1) for i in range(n - 1)], [SOLID] * (n - 1))


def test_the_heatmap_of_the_truth_has_one_peak_per_node_and_the_least_loss():
    gt = _chain([[-0.6, 0.5], [0.0, -0.2], [0.55, 0.4]])
    target = torch.from_numpy(heat_target(gt, 28))[None, None]
    assert target.max() == 1.0 and int((target == 1.0).sum()) == 3
    assert peak_counts(target, (0.5,))[0.5] == [3]
    assert peak_counts(torch.zeros_like(target), (0.5,))[0.5] == [0]
    logit_true = torch.logit(target.clamp(1e-3, 1 - 1e-3))[:, 0]
    assert focal_loss(logit_true, target[:, 0]) < focal_loss(torch.zeros_like(logit_true), target[:, 0])


def test_a_straight_through_node_bends_by_nothing():
    bends = through_node_bends(_chain([[-0.5, 0.0], [0.0, 0.0], [0.5, 0.0], [0.5, 0.5]]))
    assert np.allclose(bends, [0.0, 90.0], atol=1e-3)
