"""The studio's settings: one frozen dataclass, so a test can shrink a limit (the decode time
limit, the body limit, how many output folders are kept) without reaching into a module."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

__all__ = ["StudioSettings", "DEFAULT_ROW", "default_model"]

#: The study's best row (params.yaml ``rows``): its base model and training are what the studio
#: loads when no ``--model`` is given and the pipeline has made them.
DEFAULT_ROW = "v4_2"


@dataclass(frozen=True)
class StudioSettings:
    """What ``s2ms studio`` runs with; every limit is a size, a count or the decode time limit."""

    out_dir: Path = field(metadata={"help": "folder of the per-request output folders"})
    model: Path | None = field(default=None, metadata={"help": "base model folder; None: editing and decoding only"})
    adapter: Path | None = field(default=None, metadata={"help": "LoRA adapter folder or training folder (train.json)"})
    version: str = field(default="v4", metadata={"help": "description version the model writes (v3, v4: camera frame)"})
    images_dir: Path | None = field(default=None, metadata={"help": "folder of test sketches the page offers"})
    examples_dir: Path | None = field(default=None, metadata={"help": "folder of example skeleton JSON files"})
    workers: int = field(default=2, metadata={"help": "decoder processes"})
    max_pending: int = field(default=8, metadata={"help": "decodes queued or running before a new one is refused (busy)"})
    decode_timeout: float = field(
        # The safety cap of one decode, not a budget: a 16-node skeleton takes about half a
        # second; a decode that runs past it is killed with its worker and answered with an error.
        default=60.0, metadata={"help": "seconds a decode may run before it is cancelled"}
    )
    max_body_bytes: int = field(default=20 * 1024 * 1024, metadata={"help": "largest request body"})
    keep_last: int = field(default=32, metadata={"help": "output folders kept: the newest N ..."})
    keep_seconds: float = field(default=3600.0, metadata={"help": "... and none older than this"})
    max_new_tokens: int = field(default=1024, metadata={"help": "generation budget of one prediction"})
    max_nodes: int = field(default=16, metadata={"help": "most nodes the description grammar allows"})

    def __post_init__(self) -> None:
        if self.workers < 1 or self.max_pending < self.workers:
            raise ValueError(f"workers must be >= 1 and max_pending >= workers (got {self.workers}, {self.max_pending})")
        if not self.decode_timeout > 0 or self.max_body_bytes < 1 or self.keep_last < 1 or not self.keep_seconds > 0:
            raise ValueError("decode_timeout, max_body_bytes, keep_last and keep_seconds must be > 0")
        if self.adapter is not None and self.model is None:
            raise ValueError("--adapter needs --model (the base model the adapter was trained on)")

    def replace(self, **changes: Any) -> "StudioSettings":
        return replace(self, **changes)


def default_model(root: Path) -> tuple[Path | None, Path | None]:
    """``(base model, training folder)`` of :data:`DEFAULT_ROW` under ``root`` where the pipeline
    made them (``data/models/<key>``, ``data/train/<training>``), else ``(None, None)``."""
    import yaml

    params = root / "params.yaml"
    try:
        p = yaml.safe_load(params.read_text(encoding="utf-8")) or {}
        training = p["rows"][DEFAULT_ROW]["training"]
        base = p["train_rows"][training]["base_model"]
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return None, None
    model, train = root / "data" / "models" / str(base), root / "data" / "train" / str(training)
    if not (model / "config.json").is_file():
        return None, None
    return model, (train if (train / "train.json").is_file() else None)
