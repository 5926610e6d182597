"""Typed, frozen evaluation settings read from ``params.yaml`` (``evaluate``, ``rows``, ``baselines``).

``evaluate`` says how every row is scored (test sets, held-out sets, images per set, samples per image, the
generation budget, the MLflow store); a ``rows`` entry names the training a table row evaluates
and how it samples; a ``baselines`` entry names a method that learns nothing. An unknown key or a
bad value is one line naming the allowed ones (a ``ValueError``, exit 2 in the stage CLIs).
This module imports no torch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

from sketch2minsurf.description import VERSIONS
from sketch2minsurf.grammar import GrammarLimits
from sketch2minsurf.intervals import BootstrapParams
from sketch2minsurf.settings import from_mapping
from sketch2minsurf.training.params import TrackingParams

__all__ = ["EvaluateParams", "RowParams", "BaselineParams", "METHODS", "row_order", "load_row", "load_baseline"]

METHODS = ("classical", "prior")
#: s2ms.order of the first baseline: baselines sort after every model row.
BASELINE_ORDER = 900


def _text_list(where: str, value: Any, allow_empty: bool = False) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise ValueError(f"params {where}: {value!r} must be a list of names, e.g. [line, overlay]")
    out = tuple(value)
    if not allow_empty and not out:
        raise ValueError(f"params {where}: must not be empty")
    if any(not isinstance(v, str) or not v or "," in v for v in out):
        raise ValueError(f"params {where}: {list(out)!r} must hold non-empty names without commas")
    if len(set(out)) != len(out):
        raise ValueError(f"params {where}: {list(out)!r} names one entry twice")
    return out


def _version(where: str, value: Any) -> None:
    if value not in VERSIONS:
        raise ValueError(f"params {where}.version: {value!r} is not allowed; allowed: {', '.join(VERSIONS)}")


def _int(where: str, value: Any, low: int, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        extra = " or null" if allow_none else ""
        raise ValueError(f"params {where}: {value!r} must be an integer >= {low}{extra}")


@dataclass(frozen=True)
class EvaluateParams:
    """``params.yaml`` section ``evaluate``: how every row and baseline is scored."""

    test_sets: tuple[str, ...] = field(default=("line", "overlay", "sketch", "sketch_overlay", "scan"),
                                       metadata={"help": "test files test_<name>.jsonl of the version, in table order"})
    held_out: tuple[str, ...] = field(default=("freehand",), metadata={
        "help": "held-out test files test_<name>.jsonl (drawing styles no training saw): scored and reported, "
                "left out of the overall means"})
    max_images: int | None = field(default=None, metadata={"help": "first N images of each test set (null: all)"})
    samples: int = field(default=1, metadata={"help": "generations per image (the sampling spread needs > 1)"})
    batch_size: int = field(default=100, metadata={"help": "images per generate() call (left-padded)"})
    max_new_tokens: int = field(default=320, metadata={"help": "generation budget per sample"})
    seed: int = field(default=0, metadata={"help": "torch seed of the sampling, per test set"})
    num_threads: int = field(default=1, metadata={"help": "torch CPU threads (of each worker process)"})
    workers: int = field(default=2, metadata={
        "help": "processes an evaluation splits its parts (training seed x test set) over, each with num_threads "
                "threads; the predictions do not depend on it; 1: generate in the stage's own process"})
    constrained: bool = field(default=True, metadata={"help": "generate under the description grammar (a row may override)"})
    grammar: GrammarLimits = field(default_factory=GrammarLimits,
                                   metadata={"help": "bounds of the grammar: min_nodes, max_nodes, coordinate_limit, size_limit"})
    tracking: TrackingParams = field(default_factory=lambda: TrackingParams(experiment="s2ms-eval"))
    bootstrap: BootstrapParams = field(default_factory=BootstrapParams, metadata={
        "help": "the score's interval over images (and the claims'): resamples, confidence, seed, method"})

    def __post_init__(self) -> None:
        object.__setattr__(self, "test_sets", _text_list("evaluate.test_sets", self.test_sets))
        object.__setattr__(self, "held_out", _text_list("evaluate.held_out", self.held_out, allow_empty=True))
        both = sorted(set(self.test_sets) & set(self.held_out))
        if both:
            raise ValueError(f"params evaluate.held_out: {both} also in evaluate.test_sets; a set is held out or not")
        _int("evaluate.max_images", self.max_images, 1, allow_none=True)
        for k in ("samples", "batch_size", "max_new_tokens", "num_threads", "workers"):
            _int(f"evaluate.{k}", getattr(self, k), 1)
        _int("evaluate.seed", self.seed, 0)
        if not isinstance(self.constrained, bool):
            raise ValueError(f"params evaluate.constrained: {self.constrained!r} must be true or false")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, where: str = "evaluate") -> "EvaluateParams":
        d = dict(d or {})
        if "grammar" in d:
            d["grammar"] = from_mapping(GrammarLimits, d["grammar"], f"{where}.grammar")
        if "bootstrap" in d:
            d["bootstrap"] = BootstrapParams.from_dict(d["bootstrap"], f"{where}.bootstrap")
        if "tracking" in d:
            d["tracking"] = from_mapping(TrackingParams, {"experiment": "s2ms-eval", **dict(d["tracking"] or {})},
                                         f"{where}.tracking")
        return from_mapping(cls, d, where)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class RowParams:
    """One entry of ``rows``: a table row, the training it evaluates and how it samples."""

    name: str = field(metadata={"help": "what the table prints (v1.0)"})
    training: str = field(metadata={"help": "key of train_rows: the folder data/train/<training>"})
    version: str = field(metadata={"help": "the training's dataset version, repeated as a check"})
    temperature: float = field(default=1.0, metadata={"help": "sampling temperature; 0 is greedy decoding"})
    top_p: float = field(default=0.95, metadata={"help": "nucleus sampling mass in (0, 1]"})
    label: str = field(default="", metadata={"help": "the row's description in the table"})
    tables: tuple[str, ...] = field(default=("ablation",), metadata={"help": "tables the row appears in"})
    arch: str | None = field(default=None, metadata={"help": "architecture group of the architecture table"})
    constrained: bool | None = field(default=None, metadata={"help": "generate under the grammar (null: evaluate.constrained)"})

    def __post_init__(self) -> None:
        where = f"rows.{self.name}"
        if self.constrained is not None and not isinstance(self.constrained, bool):
            raise ValueError(f"params {where}.constrained: {self.constrained!r} must be true, false or left out")
        _version(where, self.version)
        for k in ("name", "training", "label"):
            if not isinstance(getattr(self, k), str) or (k != "label" and not getattr(self, k)):
                raise ValueError(f"params {where}.{k}: {getattr(self, k)!r} must be a non-empty string")
        if isinstance(self.temperature, bool) or not isinstance(self.temperature, (int, float)) or self.temperature < 0:
            raise ValueError(f"params {where}.temperature: {self.temperature!r} must be a number >= 0 (0 is greedy)")
        if isinstance(self.top_p, bool) or not isinstance(self.top_p, (int, float)) or not 0 < self.top_p <= 1:
            raise ValueError(f"params {where}.top_p: {self.top_p!r} must be in (0, 1]")
        object.__setattr__(self, "tables", _text_list(f"{where}.tables", self.tables))
        if self.arch is not None and (not isinstance(self.arch, str) or not self.arch):
            raise ValueError(f"params {where}.arch: {self.arch!r} must be a non-empty string or left out")


@dataclass(frozen=True)
class BaselineParams:
    """One entry of ``baselines``: a row that learns nothing, scored the same way."""

    name: str = field(metadata={"help": "what the table prints"})
    method: str = field(metadata={"help": f"one of {', '.join(METHODS)}"})
    version: str = field(metadata={"help": "dataset version whose test sets (and training skeletons) it uses"})
    label: str = field(default="", metadata={"help": "the row's description in the table"})
    tables: tuple[str, ...] = field(default=("ablation",), metadata={"help": "tables the row appears in"})

    def __post_init__(self) -> None:
        where = f"baselines.{self.name}"
        _version(where, self.version)
        if self.method not in METHODS:
            raise ValueError(f"params {where}.method: {self.method!r} is not allowed; allowed: {', '.join(METHODS)}")
        if not isinstance(self.name, str) or not self.name or not isinstance(self.label, str):
            raise ValueError(f"params {where}: name must be a non-empty string and label a string")
        object.__setattr__(self, "tables", _text_list(f"{where}.tables", self.tables))


def _entry(cls, section: str, entries: Mapping[str, Any] | None, key: str):
    if not isinstance(entries, Mapping) or key not in entries:
        known = ", ".join(entries) if isinstance(entries, Mapping) and entries else "(none)"
        raise ValueError(f"no {section}.{key} in params; known: {known}")
    d = entries[key]
    if not isinstance(d, Mapping):
        raise ValueError(f"params {section}.{key}: expected a mapping of settings, got {type(d).__name__}")
    d = dict(d)
    d.setdefault("name", key)
    for k in ("name", "training", "version", "method"):
        if k in d and not isinstance(d[k], str) and d[k] is not None:
            d[k] = str(d[k])  # YAML reads `name: 1.0` as a number
    if cls is RowParams and ("training" not in d or "version" not in d):
        raise ValueError(f"params {section}.{key}: needs 'training' (a key of train_rows) and 'version'")
    if cls is BaselineParams and ("method" not in d or "version" not in d):
        raise ValueError(f"params {section}.{key}: needs 'method' ({', '.join(METHODS)}) and 'version'")
    try:
        return from_mapping(cls, d, f"{section}.{key}")
    except ValueError as e:  # the checks name the entry by its printed name; the fix needs its key
        raise ValueError(str(e).replace(f"{section}.{d['name']}", f"{section}.{key}", 1)) from None


def load_row(rows: Mapping[str, Any] | None, key: str) -> RowParams:
    """``rows.<key>`` as :class:`RowParams`; an unknown key names the known ones."""
    return _entry(RowParams, "rows", rows, key)


def load_baseline(baselines: Mapping[str, Any] | None, key: str) -> BaselineParams:
    """``baselines.<key>`` as :class:`BaselineParams`."""
    return _entry(BaselineParams, "baselines", baselines, key)


def row_order(section: Mapping[str, Any], key: str, start: int = 0) -> str:
    """``s2ms.order`` of ``key``: its position in the params section, zero-padded (rows 000.., baselines 900..)."""
    return f"{start + list(section).index(key):03d}"
