"""Bootstrap intervals over test images, and the verdict on a claim from a paired interval.

The unit of resampling is the test image (one subject, drawn in every test set): a row's score is
the mean over images of each image's score (the mean over its test sets, samples and, for a row
trained with several seeds, seeds), so resampling image ids with replacement gives the interval
of that mean. Two rows scored on the same images are compared PAIRED: the interval is that of the
mean of the per-image differences, which cancels what makes one image hard for both.

:func:`mean_interval` is ``scipy.stats.bootstrap`` (BCa by default) with a fixed seed, so the same
scores always give the same interval. Data with no spread (every value equal, or one value) has
the interval of its mean alone; a BCa interval that cannot be formed (too few distinct values)
falls back to the percentile one, and says so.

:func:`verdict` reads a claim "A is higher (or lower) than B", optionally "by no more than
``margin`` the other way" (a claim that something costs little), against the interval of A - B:
``holds`` when the whole interval lies on the claimed side, ``reversed`` when it lies wholly on
the other, ``not resolved at this scale`` when it straddles the line.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["BootstrapParams", "Interval", "mean_interval", "paired_interval", "verdict", "VERDICTS", "DIRECTIONS",
           "HOLDS", "REVERSED", "NOT_RESOLVED"]

HOLDS, REVERSED, NOT_RESOLVED = "holds", "reversed", "not resolved at this scale"
VERDICTS = (HOLDS, REVERSED, NOT_RESOLVED)
#: A claim's direction: A's value is claimed higher, or lower, than B's.
DIRECTIONS = ("higher", "lower")
_METHODS = ("BCa", "percentile", "basic")


@dataclass(frozen=True)
class BootstrapParams:
    """``evaluate.bootstrap``: how every interval of the tables and claims is drawn."""

    resamples: int = field(default=9999, metadata={"help": "bootstrap resamples of the image ids"})
    confidence: float = field(default=0.95, metadata={"help": "confidence level of the intervals"})
    seed: int = field(default=0, metadata={"help": "seed of the resampling: the same scores give the same interval"})
    method: str = field(default="BCa", metadata={"help": f"scipy.stats.bootstrap method, one of {', '.join(_METHODS)}"})

    def __post_init__(self) -> None:
        if isinstance(self.resamples, bool) or not isinstance(self.resamples, int) or self.resamples < 100:
            raise ValueError(f"params evaluate.bootstrap.resamples: {self.resamples!r} must be an integer >= 100")
        if isinstance(self.confidence, bool) or not isinstance(self.confidence, (int, float)) or not 0 < self.confidence < 1:
            raise ValueError(f"params evaluate.bootstrap.confidence: {self.confidence!r} must be in (0, 1), e.g. 0.95")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"params evaluate.bootstrap.seed: {self.seed!r} must be an integer >= 0")
        if self.method not in _METHODS:
            raise ValueError(f"params evaluate.bootstrap.method: {self.method!r} is not allowed; allowed: {', '.join(_METHODS)}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, where: str = "evaluate.bootstrap") -> "BootstrapParams":
        from .settings import from_mapping

        return from_mapping(cls, d, where)


@dataclass(frozen=True)
class Interval:
    mean: float
    low: float
    high: float
    n: int               # images
    method: str          # the bootstrap method used (``none`` for data with no spread)

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "low": self.low, "high": self.high, "n": self.n, "method": self.method}


def mean_interval(values: Sequence[float], params: BootstrapParams = BootstrapParams()) -> Interval:
    """The bootstrap interval of the mean of ``values`` (one value per image)."""
    from scipy import stats

    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError("a bootstrap interval needs one or more values, one per image")
    if not np.isfinite(x).all():
        raise ValueError("a bootstrap interval needs finite values; a score is NaN or infinite")
    m = float(x.mean())
    if x.size == 1 or float(np.ptp(x)) == 0.0:
        return Interval(m, m, m, int(x.size), "none")
    method = params.method
    for attempt in (method, "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", stats.DegenerateDataWarning)
            res = stats.bootstrap((x,), np.mean, n_resamples=params.resamples, confidence_level=params.confidence,
                                  method=attempt, vectorized=True, rng=np.random.default_rng(params.seed))
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if np.isfinite(low) and np.isfinite(high):
            return Interval(m, low, high, int(x.size), attempt)
    raise ValueError("the bootstrap gave no finite interval")  # pragma: no cover - percentile always does


def paired_interval(a: Sequence[float], b: Sequence[float], params: BootstrapParams = BootstrapParams()) -> Interval:
    """The paired bootstrap interval of mean(a) - mean(b): ``a[i]`` and ``b[i]`` score the same image."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"a paired interval needs the same images on both sides (got {a.size} and {b.size})")
    return mean_interval(a - b, params)


def verdict(low: float, high: float, direction: str, margin: float = 0.0) -> str:
    """The verdict on "A is ``direction`` than B (by no more than ``margin`` the other way)" from
    the interval ``[low, high]`` of A - B (module docstring)."""
    if direction not in DIRECTIONS:
        raise ValueError(f"claim direction {direction!r}: use one of {', '.join(DIRECTIONS)}")
    if margin < 0:
        raise ValueError(f"claim margin {margin!r} must be >= 0")
    s = 1.0 if direction == "higher" else -1.0
    lo, hi = sorted((s * low, s * high))
    if lo > -margin:
        return HOLDS
    if hi < -margin:
        return REVERSED
    return NOT_RESOLVED
