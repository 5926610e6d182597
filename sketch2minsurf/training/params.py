"""Typed, frozen training settings read from ``params.yaml`` (section ``train``; ``base_model`` is in :mod:`.pretrain`).

Every section is a frozen dataclass with ``from_dict``; an unknown key or a bad value is one
line that names the allowed ones, raised before any model is loaded. The defaults are
``params.yaml``'s (the CPU settings of the tiny model). The same settings drive the tiny CPU model
and a 72B VLM on a GPU node: only the numbers change (see the ``gpu`` profile).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

from sketch2minsurf.description import VERSIONS
from sketch2minsurf.settings import from_mapping

__all__ = ["LoraParams", "StageParams", "TrainParams", "TrackingParams", "RECIPES", "stage_names"]

RECIPES = ("single", "two_stage")
_SCHEDULERS = ("cosine", "linear", "constant", "constant_with_warmup")
_DTYPES = ("auto", "float32", "bfloat16", "float16")


def stage_names(recipe: str) -> tuple[str, ...]:
    """The sections of ``train`` a recipe runs, in order: the one rule of single- against
    two-stage training (the trainer runs them; the evaluation reads a training's steps and betas
    from them)."""
    _choice("train.recipe", recipe, RECIPES)
    return ("single",) if recipe == "single" else ("stage1", "stage2")


def _choice(where: str, value: Any, allowed) -> None:
    if value not in allowed:
        raise ValueError(f"params {where}: {value!r} is not allowed; allowed: {', '.join(map(str, allowed))}")


@dataclass(frozen=True)
class LoraParams:
    """``train.lora``: the adapter (peft ``LoraConfig``)."""

    rank: int = field(default=16, metadata={"help": "LoRA rank r (paper: 64)"})
    alpha: int = field(default=32, metadata={"help": "LoRA alpha (paper: 128)"})
    dropout: float = field(default=0.0, metadata={"help": "dropout on the LoRA path"})
    target_modules: str | tuple[str, ...] = field(
        default="all-linear", metadata={"help": "'all-linear' (paper) or a list of module names"}
    )

    def __post_init__(self) -> None:
        if self.rank < 1 or self.alpha <= 0:
            raise ValueError(f"params train.lora: rank >= 1 and alpha > 0 needed (got rank={self.rank}, alpha={self.alpha})")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"params train.lora.dropout: {self.dropout} must be in [0, 1)")
        if isinstance(self.target_modules, list):
            object.__setattr__(self, "target_modules", tuple(self.target_modules))


@dataclass(frozen=True)
class StageParams:
    """One training stage: beta of the S2MS loss and its optimiser steps."""

    beta: float = field(default=0.0, metadata={"help": "S2MS factor weight; 0 is plain cross-entropy"})
    steps: int = field(default=100, metadata={"help": "optimiser steps of this stage"})

    def __post_init__(self) -> None:
        if self.beta < 0 or self.steps < 1:
            raise ValueError(f"params train stage: beta >= 0 and steps >= 1 needed (got beta={self.beta}, steps={self.steps})")


@dataclass(frozen=True)
class TrackingParams:
    """``train.tracking``: where MLflow writes."""

    uri: str = field(default="sqlite:///mlruns/mlflow.db", metadata={"help": "MLflow tracking URI"})
    artifacts: str = field(default="mlruns/artifacts", metadata={"help": "artifact root of new experiments"})
    experiment: str = field(default="s2ms-train", metadata={"help": "experiment name"})


@dataclass(frozen=True)
class TrainParams:
    """``params.yaml`` section ``train``: one ablation row's fine-tuning."""

    version: str = field(default="v4", metadata={"help": f"dataset version, one of {', '.join(VERSIONS)}"})
    recipe: str = field(default="two_stage", metadata={"help": f"one of {', '.join(RECIPES)}"})
    single: StageParams = field(default_factory=lambda: StageParams(0.0, 600))
    stage1: StageParams = field(default_factory=lambda: StageParams(0.5, 300))
    stage2: StageParams = field(default_factory=lambda: StageParams(1.6, 300))
    lora: LoraParams = field(default_factory=LoraParams)
    tracking: TrackingParams = field(default_factory=TrackingParams)
    learning_rate: float = field(default=5e-4, metadata={"help": "peak learning rate (paper: 2e-5)"})
    scheduler: str = field(default="cosine", metadata={"help": f"one of {', '.join(_SCHEDULERS)}"})
    warmup_ratio: float = field(default=0.0, metadata={"help": "fraction of steps warming up"})
    batch_size: int = field(default=2, metadata={"help": "per-device batch (paper: 1)"})
    grad_accum: int = field(default=1, metadata={"help": "gradient accumulation steps (paper: 8)"})
    max_length: int = field(default=1024, metadata={"help": "longest token sequence; longer targets are cut"})
    dtype: str = field(default="auto", metadata={"help": f"one of {', '.join(_DTYPES)}; auto is bf16 on a GPU"})
    gradient_checkpointing: bool = field(default=False, metadata={"help": "trade compute for memory (GPU)"})
    save_steps: int = field(default=10, metadata={"help": "checkpoint interval in optimiser steps"})
    save_total_limit: int = field(default=2, metadata={"help": "checkpoints kept"})
    logging_steps: int = field(default=5, metadata={"help": "curve interval in optimiser steps"})
    seed: int = field(default=0, metadata={"help": "seed of data order and LoRA init"})
    seeds: tuple[int, ...] | None = field(default=None, metadata={
        "help": "train the row once per seed (replaces seed): the first into the row's folder, "
                "the others into its seeds/<seed>/ (the spread over seeds of the tables and claims)"})
    num_threads: int = field(default=1, metadata={"help": "torch CPU threads (one: two threads on two shared cores cost 4-12 times the CPU time)"})
    trust_remote_code: bool = field(default=False, metadata={"help": "run model code shipped in the model folder"})
    data_fraction: float = field(default=1.0, metadata={"help": "keep this share of the training records (a seeded draw)"})
    prompt: str | None = field(default=None, metadata={"help": "a prompt name of sketch2minsurf.prompts replacing the dataset's"})
    base_model: str = field(default="tiny", metadata={"help": "key of base_models: the model folder data/models/<key>"})
    tower_order: bool = field(default=True, metadata={"help": "with a node-copy base model (no effect on others): answers taught in the order its tower finds the nodes, as base_model.pretrain.tower_order"})
    cache_images: bool = field(default=True, metadata={"help": "keep processed images in memory (~1.2 MB per 224-px image)"})

    def __post_init__(self) -> None:
        _choice("train.version", self.version, VERSIONS)
        _choice("train.recipe", self.recipe, RECIPES)
        _choice("train.scheduler", self.scheduler, _SCHEDULERS)
        _choice("train.dtype", self.dtype, _DTYPES)
        if self.learning_rate <= 0 or self.batch_size < 1 or self.grad_accum < 1 or self.max_length < 16:
            raise ValueError("params train: learning_rate > 0, batch_size >= 1, grad_accum >= 1 and max_length >= 16 needed")
        if not 0.0 <= self.warmup_ratio < 1.0:
            raise ValueError(f"params train.warmup_ratio: {self.warmup_ratio} must be in [0, 1)")
        if self.save_steps < 1 or self.logging_steps < 1:
            raise ValueError("params train: save_steps and logging_steps must be >= 1")
        if not 0.0 < self.data_fraction <= 1.0:
            raise ValueError(f"params train.data_fraction: {self.data_fraction} must be in (0, 1]")
        if not isinstance(self.tower_order, bool):
            raise ValueError(f"params train.tower_order: {self.tower_order!r} must be true or false")
        if self.seeds is not None:
            seeds = self.seeds
            if (isinstance(seeds, (str, bytes)) or not isinstance(seeds, (list, tuple)) or not seeds
                    or any(isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in seeds)
                    or len(set(seeds)) != len(seeds)):
                raise ValueError(f"params train.seeds: {seeds!r} must be a non-empty list of distinct integers >= 0, "
                                 "e.g. [0, 1, 2] (or left out: one training with train.seed)")
            object.__setattr__(self, "seeds", tuple(seeds))
        if self.prompt is not None:
            from sketch2minsurf.prompts import get_prompt

            try:
                get_prompt(self.prompt)
            except (KeyError, ValueError) as e:
                raise ValueError(f"params train.prompt: {' '.join(str(e).split())}") from e

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, where: str = "train") -> "TrainParams":
        d = dict(d or {})
        sub = {
            "single": StageParams, "stage1": StageParams, "stage2": StageParams,
            "lora": LoraParams, "tracking": TrackingParams,
        }
        for key, kind in sub.items():
            if key in d:
                d[key] = from_mapping(kind, d[key], f"{where}.{key}")
        return from_mapping(cls, d, where)

    def seed_list(self) -> tuple[int, ...]:
        """The seeds the row trains with, the first into the row's own folder."""
        return self.seeds if self.seeds is not None else (self.seed,)

    def stages(self) -> list[tuple[str, StageParams]]:
        """The stages this recipe runs, in order."""
        return [(name, getattr(self, name)) for name in stage_names(self.recipe)]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
