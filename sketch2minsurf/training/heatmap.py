"""A node heatmap at stride 8: a detection target finer than the image tokens, for pretraining the tower.

The image tokens of the tiny default model are the ResNet's last stage, one per 32-pixel cell
(7 x 7 at 224 pixels). Trained on the dense targets of those cells alone, the tower learns to name
a picture's shape and its usual node count rather than to count (docs/learning-check.md). A
heatmap on the second stage (stride 8, 28 x 28 cells) with a Gaussian around every node and
CenterNet's focal loss makes the early features find each node; its peaks count better than the
tokens, and trained beside the dense loss it raises the tokens' own count class. The heatmap head
is thrown away with the dense head; the saved model is the plain architecture.
"""

from __future__ import annotations

import numpy as np

__all__ = ["HEAT_STRIDE", "HEAT_SIGMA", "HEAT_SIGMAS", "heat_target", "focal_loss", "peak_counts", "heat_stage", "make_heat_head"]

#: Pixels per heatmap cell by default (the ResNet's second stage) and the Gaussian's width in cells.
HEAT_STRIDE, HEAT_SIGMA = 8, 0.8
#: The Gaussian's width in cells per stride: 6.4 pixels at stride 8, 4.8 at stride 4, narrower in
#: pixels so that two close nodes keep two peaks.
HEAT_SIGMAS = {8: HEAT_SIGMA, 4: 1.2}


def heat_target(gt, grid: int, sigma: float = HEAT_SIGMA) -> np.ndarray:
    """``(grid, grid)``: the max of a Gaussian around every node (camera frame), 1 in each node's cell."""
    t = np.zeros((grid, grid), np.float32)
    if gt is None:
        return t
    yy, xx = np.mgrid[0:grid, 0:grid].astype(np.float32) + 0.5
    for x, y in np.asarray(gt.positions)[:, :2]:
        c, r = (x + 1.0) / 2.0 * grid, (1.0 - y) / 2.0 * grid
        t = np.maximum(t, np.exp(-((xx - c) ** 2 + (yy - r) ** 2) / (2 * sigma ** 2)))
        t[min(max(int(r), 0), grid - 1), min(max(int(c), 0), grid - 1)] = 1.0
    return t


def focal_loss(logit, target):
    """CenterNet's penalty-reduced focal loss, per node: the cells near a node but not on it are
    forgiven by ``(1 - target) ** 4``, so the head learns one peak per node."""
    import torch

    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = target >= 1.0
    loss_pos = -((1 - p) ** 2 * torch.log(p))[pos].sum()
    loss_neg = -(((1 - target) ** 4) * p ** 2 * torch.log(1 - p))[~pos].sum()
    return (loss_pos + loss_neg) / pos.sum().clamp(min=1)


def peak_counts(heat, thresholds) -> dict[float, list[int]]:
    """Per threshold, the number of 3 x 3 local maxima above it in each ``(images, 1, H, W)`` heatmap."""
    import torch.nn.functional as F

    peak = heat == F.max_pool2d(heat, 3, 1, 1)
    return {th: ((heat > th) & peak).flatten(1).sum(1).tolist() for th in thresholds}


def heat_stage(model, cfg):
    """``(module, channels, grid)``: the fast_vlm ResNet stage whose output the heatmap reads, at
    ``cfg.heat_stride`` (8 by default) pixels a cell."""
    from sketch2minsurf.models.tiny import heat_stage_index

    if cfg.arch != "fast_vlm" or len(cfg.conv_widths) < 2:
        raise ValueError("base_model.pretrain.heatmap_weight needs arch fast_vlm with two or more conv_widths "
                         f"(the heatmap reads the ResNet's stride-8 stage); got arch {cfg.arch}: set heatmap_weight to 0")
    stage = heat_stage_index(cfg.heat_stride) - 1
    return model.model.vision_tower.encoder.stages[stage], cfg.conv_widths[stage], cfg.image_size // cfg.heat_stride


def make_heat_head(channels: int):
    """The heatmap head (:func:`sketch2minsurf.models.node_tokens.make_heat_head`: the node-token tower owns one)."""
    from sketch2minsurf.models.node_tokens import make_heat_head as make

    return make(channels)
