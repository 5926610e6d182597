"""Scoring predictions against ground truth, one sample or a batch (what ``s2ms score`` does).

A prediction may come in any of the shapes a user or the evaluation stage has at hand:

- a canonical skeleton object (``{"nodes": ..., "edges": ...}``), read in the camera frame;
- ``{"text": RAW_MODEL_OUTPUT, "version": "v4"}``: the text is parsed with
  :func:`~sketch2minsurf.description.parse` in that version's frame (``version`` may be left out
  for the camera frame);
- a description object (``{"adjacency": ..., "x": ...}``) or a raw string, parsed in the camera
  frame;
- ``None``: no prediction.

The ground truth is always a camera-frame skeleton with sizes. When the prediction is read in the
relative frame (v1, v2), the ground truth is moved into the relative frame before scoring, so
that both sides are compared in the frame the model wrote.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Iterable

from .description import ParseResult, parse
from .frames import to_frame
from .metrics import METRIC_BOUND, METRIC_KEYS, ZERO_METRICS, check_ground_truth, structural_metrics
from .skeleton import Skeleton, SkeletonError, check_skeleton_bounds

__all__ = ["interpret_prediction", "score_sample", "score_batch", "summarise"]


def interpret_prediction(obj: Any) -> ParseResult:
    """Turn one prediction entry (see the module docstring) into a :class:`ParseResult`."""
    if obj is None:
        return ParseResult("parse_failed", None, "no prediction (null)")
    if isinstance(obj, str):
        return parse(obj)
    if isinstance(obj, dict):
        if "nodes" in obj:
            try:
                return ParseResult("ok", Skeleton.from_dict(obj))
            except SkeletonError as e:
                return ParseResult("invalid", None, str(e))
        if "text" in obj:
            return parse(obj["text"], obj.get("version"))
        if "adjacency" in obj:
            return parse(json.dumps(obj))
    return ParseResult(
        "parse_failed", None,
        "expected a skeleton, {\"text\": ..., \"version\": ...}, a description or null",
    )


@dataclass(frozen=True)
class SampleScore:
    status: str  # "ok", "parse_failed: <reason>" or "invalid: <reason>"
    metrics: dict[str, float]

    def as_dict(self, index: int) -> dict[str, Any]:
        return {"index": index, "status": self.status, **self.metrics}


def score_sample(pred: ParseResult, gt: Skeleton) -> SampleScore:
    """Score one interpreted prediction; failures score 0 on every metric. Total for any
    prediction: one beyond the coordinate bound (docs/skeleton.md) is scored as ``invalid``;
    a ground truth that breaks a rule raises :class:`SkeletonError`."""
    check_ground_truth(gt)
    if not pred.ok or pred.skeleton is None:
        return SampleScore(pred.label, dict(ZERO_METRICS))
    try:
        # parse() and Skeleton.from_dict bound their skeletons already; one built in code may
        # not be, and beyond the bound distances overflow
        check_skeleton_bounds(pred.skeleton, METRIC_BOUND)
    except SkeletonError as e:
        return SampleScore(ParseResult("invalid", None, str(e)).label, dict(ZERO_METRICS))
    return SampleScore("ok", structural_metrics(pred.skeleton, to_frame(gt, pred.frame)))


def summarise(samples: list[SampleScore]) -> dict[str, Any]:
    """Mean of every metric over all samples (failures count as 0) and the failure counts."""
    n = len(samples)
    mean = {k: (sum(s.metrics[k] for s in samples) / n if n else 0.0) for k in METRIC_KEYS}
    parse_failed = sum(s.status.startswith("parse_failed") for s in samples)
    invalid = sum(s.status.startswith("invalid") for s in samples)
    return {
        "count": n,
        "failures": parse_failed + invalid,
        "parse_failed": parse_failed,
        "invalid": invalid,
        "mean": mean,
    }


def score_batch(preds: Iterable[Any], gts: Iterable[Skeleton]) -> dict[str, Any]:
    """Score prediction entries against ground-truth skeletons, pairwise, in order."""
    samples = [score_sample(interpret_prediction(p), g) for p, g in zip(preds, gts, strict=True)]
    out = summarise(samples)
    out["samples"] = [s.as_dict(i) for i, s in enumerate(samples)]
    return out
