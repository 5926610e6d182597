"""Pretraining the tiny VLM from scratch, so that each ablation row can fine-tune it with LoRA.

What was measured before this module existed: a from-scratch tiny Qwen2-VL trained on the
descriptions alone learns the output format and ignores the picture (the vision tower's output
collapses to one vector; the loss is the same with a shuffled image). The language model can
lower its loss on the format faster than the vision tower can learn to see, so nothing ever
pushes the vision side to carry information.

So the vision tower gets its own dense, image-grounded signal for the whole of pretraining: a
linear head on the merged vision tokens (one per 28 x 28 pixel cell) predicts, per cell, whether
a node lies in it, whether a solid or a virtual edge crosses it, and the node's size and depth.
These targets come straight from the ground-truth skeleton through the camera frame of SPEC
section 2, so they cost nothing to make. The total loss is ``LM CE + dense_weight x dense MSE``;
the head is thrown away after pretraining (the saved model is the plain architecture).

Recipe (:func:`pretrain_tiny`):

1. train the BPE tokenizer on the union of training descriptions and prompts;
2. build the tiny model and its processor;
3. train all weights for ``steps`` (or until ``max_minutes``), batch ``batch_size``, AdamW with
   a cosine schedule, the dense head on a forward hook of the vision tower;
4. save the model folder (safetensors) with ``s2ms_model.json``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .tiny import TinyModelConfig

__all__ = ["PretrainParams", "BaseModelParams", "dense_targets", "pretrain_tiny", "DENSE_CHANNELS"]

#: node presence, solid edge, virtual edge, node size (x10), node depth
DENSE_CHANNELS = 5


@dataclass(frozen=True)
class PretrainParams:
    """``base_model.pretrain``: the from-scratch training of the tiny model."""

    steps: int = field(default=550, metadata={"help": "optimiser steps (the cosine schedule's length)"})
    max_minutes: float = field(default=10.0, metadata={"help": "stop early after this wall time"})
    batch_size: int = field(default=8, metadata={"help": "records per step"})
    learning_rate: float = field(default=2e-3, metadata={"help": "peak learning rate (from scratch)"})
    warmup_steps: int = field(default=20, metadata={"help": "linear warm-up"})
    weight_decay: float = field(default=0.01, metadata={"help": "AdamW weight decay"})
    dense_weight: float = field(default=2.0, metadata={"help": "weight of the vision tower's dense loss; 0 turns it off"})
    max_length: int = field(default=1024, metadata={"help": "longest sequence"})
    seed: int = field(default=0, metadata={"help": "init and data order"})
    num_threads: int = field(default=2, metadata={"help": "torch CPU threads"})
    log_every: int = field(default=20, metadata={"help": "steps between log lines"})

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1 or self.learning_rate <= 0 or self.dense_weight < 0:
            raise ValueError("params base_model.pretrain: steps >= 1, batch_size >= 1, learning_rate > 0, dense_weight >= 0 needed")


@dataclass(frozen=True)
class BaseModelParams:
    """``params.yaml`` section ``base_model``."""

    model: TinyModelConfig = field(default_factory=TinyModelConfig)
    pretrain: PretrainParams = field(default_factory=PretrainParams)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "BaseModelParams":
        from sketch2minsurf.training.params import from_mapping

        d = dict(d or {})
        extra = set(d) - {"model", "pretrain"}
        if extra:
            raise ValueError(f"params base_model: unknown key(s) {sorted(extra)}; allowed: model, pretrain")
        return cls(TinyModelConfig.from_dict(d.get("model")), from_mapping(PretrainParams, d.get("pretrain"), "base_model.pretrain"))


def dense_targets(gt, grid: int) -> np.ndarray:
    """Per-cell targets ``(grid * grid, DENSE_CHANNELS)`` of a camera-frame skeleton, row-major cells."""
    t = np.zeros((grid, grid, DENSE_CHANNELS), dtype=np.float32)
    if gt is None:
        return t.reshape(-1, DENSE_CHANNELS)
    pos = gt.positions
    # camera x in [-1, 1] spans the image width; y = 1 is the top row (SPEC section 2).
    col = np.clip((pos[:, 0] + 1.0) / 2.0 * grid, 0, grid - 1e-6)
    row = np.clip((1.0 - pos[:, 1]) / 2.0 * grid, 0, grid - 1e-6)
    sizes = np.nan_to_num(gt.sizes, nan=0.0)
    for i in range(gt.n_nodes):
        r, c = int(row[i]), int(col[i])
        t[r, c, 0] = 1.0
        t[r, c, 3] = sizes[i] * 10.0
        t[r, c, 4] = pos[i, 2]
    from sketch2minsurf.skeleton import SOLID

    for (a, b), ty in zip(gt.edges.tolist(), gt.edge_types.tolist()):
        ch = 1 if ty == SOLID else 2
        for s in np.linspace(0.0, 1.0, 4 * grid):
            r = int(row[a] + s * (row[b] - row[a]))
            c = int(col[a] + s * (col[b] - col[a]))
            t[r, c, ch] = 1.0
    return t.reshape(-1, DENSE_CHANNELS)


def _texts(records) -> list[str]:
    # Real frequencies: the prompt comes with every record, so BPE compresses it hardest.
    return [r.target for r in records] + [r.prompt for r in records]


def pretrain_tiny(params: BaseModelParams, records: Sequence, out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    """Steps 1-4 of the module docstring on ``records`` (with ground truth); returns the summary."""
    import torch
    from tqdm import tqdm

    from sketch2minsurf.skeleton import atomic_write_text
    from sketch2minsurf.training.data import S2MSCollator

    from .tiny import build_tiny, make_processor, save_tiny, vision_tokens_module
    from .tokenizer import train_tokenizer

    p = params.pretrain
    torch.set_num_threads(p.num_threads)
    torch.manual_seed(p.seed)
    rng = np.random.default_rng(p.seed)
    if not records:
        raise ValueError("pretrain: no training records; build the datasets first (dvc repro dataset)")
    # 1-2. Tokenizer, model, processor.
    tok = train_tokenizer(_texts(records), params.model.vocab_size)
    model = build_tiny(params.model, tok, seed=p.seed)
    processor = make_processor(tok, params.model.image_size, params.model.arch)
    collate = S2MSCollator(processor, p.max_length, cache=True)
    grid = params.model.image_size // 28
    head = torch.nn.Linear(params.model.hidden_size, DENSE_CHANNELS)
    captured: list[torch.Tensor] = []
    vis_module, vis_rows = vision_tokens_module(model)
    hook = vis_module.register_forward_hook(lambda m, i, o: captured.append(vis_rows(o)))
    opt = torch.optim.AdamW(list(model.parameters()) + list(head.parameters()), lr=p.learning_rate, weight_decay=p.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / max(1, p.warmup_steps)) * 0.5 * (1 + math.cos(math.pi * min(1.0, s / p.steps)))
    )
    # 3. Train.
    model.train()
    t0 = time.time()
    log: list[dict[str, float]] = []
    bar = tqdm(range(p.steps), desc="pretrain", disable=not progress)
    order = rng.permutation(len(records))
    k = 0
    step = 0
    for step in bar:
        if k + p.batch_size > len(order):
            order, k = rng.permutation(len(records)), 0
        batch_recs = [records[i] for i in order[k:k + p.batch_size]]
        k += p.batch_size
        batch = collate(batch_recs)
        labels = batch.pop("labels")
        batch.pop("s2ms_gt")
        captured.clear()
        out = model(**batch, labels=labels)
        loss = out.loss
        dense = torch.zeros(())
        if p.dense_weight > 0 and captured:
            n_img = [len(r.images) for r in batch_recs]
            tgt = torch.from_numpy(np.concatenate([dense_targets(r.gt, grid) for r, n in zip(batch_recs, n_img) for _ in range(n)]))
            dense = torch.nn.functional.mse_loss(head(captured[0]), tgt)
            loss = loss + p.dense_weight * dense
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if step % p.log_every == 0 or step == p.steps - 1:
            log.append({"step": step, "lm_loss": float(out.loss), "dense_loss": float(dense), "lr": sched.get_last_lr()[0]})
            bar.set_postfix(lm=f"{float(out.loss):.3f}", dense=f"{float(dense):.4f}")
        if (time.time() - t0) / 60.0 > p.max_minutes:
            break
    hook.remove()
    # 4. Save.
    model.eval()
    summary = {
        "steps_done": step + 1, "minutes": (time.time() - t0) / 60.0, "records": len(records),
        "params": {"model": asdict(params.model), "pretrain": asdict(p)},
        "n_parameters": sum(x.numel() for x in model.parameters()), "log": log,
    }
    save_tiny(model, processor, out_dir, {"kind": "tiny", **summary["params"]})
    atomic_write_text(Path(out_dir) / "pretrain.json", json.dumps(summary, indent=2) + "\n")
    return summary
