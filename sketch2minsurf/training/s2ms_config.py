"""``S2MSConfig``: ``TrainingArguments`` plus the two settings of the S2MS loss.

Kept beside ``s2ms_trainer.py`` as TRL keeps ``sft_config.py`` beside ``sft_trainer.py``: the
trainer reads ``beta`` (the weight of the reward factor) and ``version`` (how the decoded
description is parsed: which frame, which keys) from here and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from transformers import TrainingArguments

from sketch2minsurf.description import VERSIONS

__all__ = ["S2MSConfig"]


@dataclass
class S2MSConfig(TrainingArguments):
    beta: float = field(default=0.0, metadata={"help": "S2MS weight: loss = (1 + beta (1 - Accuracy)) CE; 0 is plain CE"})
    version: str = field(default="v4", metadata={"help": f"dataset version of the targets, one of {', '.join(VERSIONS)}"})

    def __post_init__(self):
        if self.version not in VERSIONS:
            raise ValueError(f"S2MSConfig.version: {self.version!r}; allowed: {', '.join(VERSIONS)}")
        if not self.beta >= 0:
            raise ValueError(f"S2MSConfig.beta: {self.beta} must be >= 0")
        super().__post_init__()
