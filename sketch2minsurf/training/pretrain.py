"""Pretraining the tiny VLM from scratch, so that each ablation row can fine-tune it with LoRA.

What was measured before: a from-scratch tiny Qwen2-VL trained on the descriptions learns the
output format and ignores the picture (the vision tower's output collapses to one vector; the
loss is the same with a shuffled image). The language model lowers its loss on the format
faster than the vision tower learns to see, so nothing pushes the vision side to carry
information, and by the time it could, the language model has learnt to look elsewhere.

What this module does about it:

- **A dense, image-grounded task for the vision tower.** A linear head on the merged vision
  tokens (one per 28 x 28 pixel cell, 32 x 32 for fast_vlm: the tokens the language model reads) predicts per cell
  whether a node lies in it and whether a solid or a virtual edge crosses it (logistic loss),
  the node's camera x, y, size and depth (squared error, where a node is), the cell centre's x
  and y, and the picture's node count (squared error, everywhere, and as one of
  ``COUNT_CLASSES`` classes with a cross-entropy in every cell, weighted ``count_class_weight``,
  so that each image token carries the count as one direction per value). The targets come straight
  from the ground-truth skeleton through the camera frame (docs/frames.md). The head is
  thrown away afterwards (the saved model is the plain architecture; its weights are kept
  beside it for diagnostics, :func:`dense_head_of`).
- **Optionally, a finer detection target** (``heatmap_weight``, off by default): a node heatmap on
  the ResNet's stride-8 stage with CenterNet's focal loss, beside the dense loss in the vision
  phase (:mod:`sketch2minsurf.training.heatmap`); its head is saved beside the model too.
  With ``model.node_tokens`` the heatmap head is the tower's own: its peaks become one image
  token per node (:mod:`sketch2minsurf.models.node_tokens`), whose linear map learns in the
  joint phase while the rest of the tower stays frozen, and the pointer loss (``pointer_weight``)
  then points each number at its node's token.
- **The vision tower first.** ``vision_steps`` steps train the tower and the head on the dense
  task alone (no language model forward, so they are cheap), so that the image tokens already
  differ from picture to picture when the language model starts.
- **Then everything together**, ``LM CE + dense loss``, the vision tower at
  ``vision_lr_scale`` times the learning rate, and the answer's first token, which holds the
  node count (the factor of every score), weighted ``count_weight`` in the cross-entropy.
- **Where a token lies.** The Qwen vision towers have no absolute position embedding, so the
  processor adds coordinate channels (:mod:`sketch2minsurf.models.processor`).

Recipe (:func:`pretrain_tiny`):

1. train the BPE tokenizer on the union of training descriptions and prompts;
2. build the tiny model and its processor;
3. the vision phase: ``vision_steps`` AdamW steps (cosine) on the dense loss, ``vision_batch_size``
   images each;
4. the joint phase: ``steps`` AdamW steps (cosine), batch ``batch_size``, each answer in the
   order the tower found its nodes (``tower_order``, :func:`tower_order_targets`). The budget is these
   steps; ``max_minutes`` is only a safety stop over both phases: when it fires the stage fails
   (:class:`PretrainCapError`) and writes no model, so a busy machine never yields a smaller one;
5. save the model folder (safetensors) with ``s2ms_model.json``, the dense head and
   ``pretrain.json`` (the loss curves of both phases).
"""


from __future__ import annotations

import dataclasses
import json
import math
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from sketch2minsurf.models.tiny import TinyModelConfig
from sketch2minsurf.models.tokenizer import number_values
from sketch2minsurf.settings import from_mapping

__all__ = ["tower_order", "tower_order_targets", "PretrainParams", "BaseModelParams", "PretrainCapError", "dense_targets", "dense_loss", "dense_counts", "dense_head_of", "COUNT_CLASSES", "pretrain_tiny", "DENSE_CHANNELS",
           "DENSE_HEAD"]

#: Per-cell channels of :func:`dense_targets`: node presence, solid edge, virtual edge (the three
#: binary ones, trained with a logistic loss), the node's camera x and y, size (x10) and depth
#: (trained where a node is), the cell centre's x and y, and the image's node count / 10 (trained
#: everywhere: they put absolute position and the count into every image token), then the node
#: count as a class (``COUNT_CLASSES`` one-hot channels, the same in every cell, trained with a
#: cross-entropy in every cell): every image token then carries the count as one direction per
#: value, which the language model can read with any attention over the image tokens.
#: Last, the node's place inside its cell (x and y, in cell widths from the cell's centre, in
#: [-0.5, 0.5]), trained where a node is: a convolutional tower sees where a node lies relative
#: to its cell far better than where the cell lies in the picture, and the two together put the
#: node's position, to a fraction of a cell, into the token the language model reads.
COUNT_CLASSES = 17  # 0 .. 16 nodes; more are clipped to 16
DENSE_CHANNELS = 12 + COUNT_CLASSES
_BINARY = slice(0, 3)
_AT_NODE = slice(3, 7)
_EVERYWHERE = slice(7, 10)
_CLASSES = slice(10, 10 + COUNT_CLASSES)
_OFFSETS = slice(10 + COUNT_CLASSES, 12 + COUNT_CLASSES)
#: The dense head's weights, written beside the model (which does not load them).
DENSE_HEAD = "dense_head.safetensors"
#: The stride-8 heatmap head (``heatmap_weight``), written beside the model likewise.
HEAT_HEAD = "heat_head.safetensors"


class PretrainCapError(RuntimeError):
    """The wall-clock safety cap ``base_model.pretrain.max_minutes`` fired; no model was written."""


def _check_cap(p: "PretrainParams", t0: float, phase: str, done: int, total: int) -> None:
    minutes = (time.time() - t0) / 60.0
    if minutes > p.max_minutes:
        raise PretrainCapError(
            f"pretraining hit its safety cap base_model.pretrain.max_minutes = {p.max_minutes:g} after {minutes:.1f} min "
            f"({phase} phase, step {done} of {total}); no model was written. The budget is the steps, so on a busy or "
            "slow machine raise max_minutes in params.yaml (base_model.pretrain, or the base_models entry) and rerun"
        )


@dataclass(frozen=True)
class PretrainParams:
    """``base_model.pretrain``: the from-scratch training of the tiny model."""

    steps: int = field(default=800, metadata={"help": "joint optimiser steps (the cosine schedule's length)"})
    max_minutes: float = field(default=120.0, metadata={"help": "safety cap on the wall time of both phases: past it the stage fails, writing no model"})
    batch_size: int = field(default=8, metadata={"help": "records per joint step"})
    learning_rate: float = field(default=2e-3, metadata={"help": "peak learning rate (from scratch)"})
    warmup_steps: int = field(default=20, metadata={"help": "linear warm-up of each phase"})
    weight_decay: float = field(default=0.01, metadata={"help": "AdamW weight decay"})
    vision_steps: int = field(default=500, metadata={"help": "dense-only steps of the vision tower before the joint phase"})
    vision_batch_size: int = field(default=16, metadata={"help": "images per dense-only step"})
    vision_lr_scale: float = field(default=0.0, metadata={"help": "the vision tower's learning rate in the joint phase, relative"})
    count_weight: float = field(default=4.0, metadata={"help": "weight of the answer's first token (it holds the node count) in the LM loss"})
    count_class_weight: float = field(default=1.0, metadata={"help": "weight of the node-count class (every image token) in the dense loss"})
    heatmap_weight: float = field(default=1.0, metadata={"help": "fast_vlm: weight of the node heatmap at stride 8 (training/heatmap.py) in the vision phase; 0: none"})
    presence_weight: float = field(default=4.0, metadata={"help": "weight of a node cell's presence in the dense loss (empty cells weigh 1)"})
    pointer_weight: float = field(default=0.0, metadata={"help": "weight of the pointer loss: one attention head per layer of pointer_layers looks at the image token of the node whose number comes next"})
    copy_weight: float = field(default=1.0, metadata={"help": "with model.node_copy: weight of the copy head's supervision (which node token, x or y or neither) in the joint phase"})
    tower_order: bool = field(default=True, metadata={"help": "with model.node_copy (no effect without it): teacher-force every camera-frame answer in the order the tower found its nodes (each true node in the place of the found node it matches, missed ones last), the order the model writes in"})
    pointer_layers: int = field(default=2, metadata={"help": "the last this many language-model layers have a pointer head (head 0)"})
    augment: float = field(default=0.5, metadata={"help": "share of training pictures given other paper, ink, noise and blur (training/augment.py); 0: none"})
    number_sigma: float = field(default=0.05, metadata={"help": "a loss that knows numbers: a number token's target spread over the number tokens by a Gaussian of this width (0: plain one-hot)"})
    max_length: int = field(default=1024, metadata={"help": "longest sequence"})
    seed: int = field(default=0, metadata={"help": "init and data order"})
    num_threads: int = field(default=2, metadata={"help": "torch CPU threads"})
    log_every: int = field(default=20, metadata={"help": "steps between log lines"})

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1 or self.learning_rate <= 0 or not self.max_minutes > 0:
            raise ValueError("params base_model.pretrain: steps >= 1, batch_size >= 1, learning_rate > 0, max_minutes > 0 needed")
        if self.vision_steps < 0 or self.vision_batch_size < 1 or self.vision_lr_scale < 0 or self.count_class_weight < 0:
            raise ValueError("params base_model.pretrain: vision_steps >= 0, vision_batch_size >= 1, vision_lr_scale >= 0, count_class_weight >= 0 needed")
        if not 0.0 <= self.augment <= 1.0:
            raise ValueError(f"params base_model.pretrain.augment: {self.augment} must lie in [0, 1] (a share of the pictures)")
        if self.heatmap_weight < 0:
            raise ValueError(f"params base_model.pretrain.heatmap_weight: {self.heatmap_weight} must be >= 0 (0 turns it off)")
        if self.copy_weight < 0:
            raise ValueError(f"params base_model.pretrain.copy_weight: {self.copy_weight} must be >= 0 (0 leaves the copy head to the language model's loss)")
        if not isinstance(self.tower_order, bool):
            raise ValueError(f"params base_model.pretrain.tower_order: {self.tower_order!r} must be true or false")
        if self.number_sigma < 0:
            raise ValueError(f"params base_model.pretrain.number_sigma: {self.number_sigma} must be >= 0 (0 turns it off)")


@dataclass(frozen=True)
class BaseModelParams:
    """``params.yaml`` section ``base_model``."""

    model: TinyModelConfig = field(default_factory=TinyModelConfig)
    pretrain: PretrainParams = field(default_factory=PretrainParams)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "BaseModelParams":
        d = dict(d or {})
        extra = set(d) - {"model", "pretrain"}
        if extra:
            raise ValueError(f"params base_model: unknown key(s) {sorted(extra)}; allowed: model, pretrain")
        return cls(TinyModelConfig.from_dict(d.get("model")), from_mapping(PretrainParams, d.get("pretrain"), "base_model.pretrain"))


def dense_targets(gt, grid: int) -> np.ndarray:
    """Per-cell targets ``(grid * grid, DENSE_CHANNELS)`` of a camera-frame skeleton, row-major cells."""
    t = np.zeros((grid, grid, DENSE_CHANNELS), dtype=np.float32)
    centres = (np.arange(grid, dtype=np.float32) + 0.5) / grid * 2.0 - 1.0
    t[..., 7] = centres[None, :]  # camera x grows to the right
    t[..., 8] = -centres[:, None]  # and y upwards, row 0 being the top
    if gt is None:
        return t.reshape(-1, DENSE_CHANNELS)
    t[..., 9] = gt.n_nodes / 10.0
    t[..., 10 + min(gt.n_nodes, COUNT_CLASSES - 1)] = 1.0
    pos = gt.positions
    # camera x in [-1, 1] spans the image width; y = 1 is the top row (docs/frames.md).
    col = np.clip((pos[:, 0] + 1.0) / 2.0 * grid, 0, grid - 1e-6)
    row = np.clip((1.0 - pos[:, 1]) / 2.0 * grid, 0, grid - 1e-6)
    sizes = np.nan_to_num(gt.sizes, nan=0.0)
    for i in range(gt.n_nodes):
        r, c = int(row[i]), int(col[i])
        t[r, c, 0] = 1.0
        t[r, c, 3:7] = pos[i, 0], pos[i, 1], sizes[i] * 10.0, pos[i, 2]
        t[r, c, _OFFSETS] = col[i] - c - 0.5, row[i] - r - 0.5
    from sketch2minsurf.skeleton import SOLID

    for (a, b), ty in zip(gt.edges.tolist(), gt.edge_types.tolist()):
        ch = 1 if ty == SOLID else 2
        for s in np.linspace(0.0, 1.0, 4 * grid):
            r = int(row[a] + s * (row[b] - row[a]))
            c = int(col[a] + s * (col[b] - col[a]))
            t[r, c, ch] = 1.0
    return t.reshape(-1, DENSE_CHANNELS)


def dense_loss(pred, target, class_weight: float = 1.0, presence_weight: float = 1.0):
    """``(total, parts)``: logistic loss on the binary channels (a node cell's presence weighted
    ``presence_weight``: a picture has a few node cells among many empty ones), squared error on
    the others (the per-node ones only in cells holding a node), and ``class_weight`` x the
    cross-entropy of every cell's node-count class."""
    import torch
    import torch.nn.functional as F

    weight = torch.ones_like(pred[:, _BINARY])
    weight[:, 0] = torch.where(target[:, 0] > 0, presence_weight, 1.0)
    binary = F.binary_cross_entropy_with_logits(pred[:, _BINARY], target[:, _BINARY], weight=weight)
    mask = target[:, :1]
    per_node = torch.cat([pred[:, _AT_NODE] - target[:, _AT_NODE], pred[:, _OFFSETS] - target[:, _OFFSETS]], dim=1)
    at_node = ((per_node ** 2) * mask).sum() / (mask.sum() * per_node.shape[1]).clamp(min=1.0)
    everywhere = F.mse_loss(pred[:, _EVERYWHERE], target[:, _EVERYWHERE])
    total = binary + at_node + everywhere
    parts = {"binary": float(binary.detach()), "at_node": float(at_node.detach()), "everywhere": float(everywhere.detach())}
    if class_weight:
        count = F.cross_entropy(pred[:, _CLASSES], target[:, _CLASSES])
        total = total + class_weight * count
        parts["count_class"] = float(count.detach())
    return total, parts


def dense_counts(pred, cells: int):
    """Per-image node counts read from the dense head's output ``(images x cells, DENSE_CHANNELS)``:
    ``(the count class of the cells' mean logits, the count channel's mean x 10 unrounded)``."""
    classes = pred[:, _CLASSES].reshape(-1, cells, COUNT_CLASSES).mean(1).argmax(-1)
    return classes, pred[:, 9].reshape(-1, cells).mean(1) * 10.0


def dense_head_of(model_dir: str | Path):
    """The dense head saved by :func:`pretrain_tiny` in ``model_dir`` (a ``torch.nn.Linear``)."""
    import torch
    from safetensors.torch import load_file

    path = Path(model_dir) / DENSE_HEAD
    if not path.is_file():
        raise ValueError(f"{path}: missing; the model folder was not written by pretrain_tiny (dvc repro base_model)")
    sd = load_file(str(path))
    head = torch.nn.Linear(sd["weight"].shape[1], sd["weight"].shape[0])
    head.load_state_dict(sd)
    return head.eval()


def _texts(records) -> list[str]:
    # Real frequencies: the prompt comes with every record, so BPE compresses it hardest.
    return [r.target for r in records] + [r.prompt for r in records]


def _lm_loss(logits, labels, first_weight: float = 1.0, numbers=None, sigma: float = 0.0):
    """Token-mean next-token cross-entropy over the answer span, its first token weighted ``first_weight``.

    With ``numbers`` (:func:`number_values`) and ``sigma > 0``, where the next token is a number
    its target is spread over the number tokens, ``exp(-(v - y)^2 / 2 sigma^2)`` normalised: a
    one-hot target counts 0.46 for 0.47 as wrong as 0.9, so its gradient carries nothing of
    the numbers' order and the cheapest answer under doubt is the commonest value; the soft
    target tells the model how near it was (the idea of Number Token Loss and of Gaussian label
    smoothing for quantised coordinates).
    """
    import torch
    import torch.nn.functional as F

    logits, labels = logits[:, :-1].float(), labels[:, 1:]
    mask = labels != -100
    ce = F.cross_entropy(logits.transpose(1, 2), labels.clamp(min=0), reduction="none") * mask
    if numbers is not None and sigma > 0:
        vals = numbers.to(logits.device)
        is_num = ~torch.isnan(vals)
        target_val = vals[labels.clamp(min=0)]
        at = mask & ~torch.isnan(target_val)
        if at.any():
            logp = F.log_softmax(logits[at], dim=-1)
            d = vals[is_num][None, :] - target_val[at][:, None]
            soft = torch.softmax(-(d ** 2) / (2 * sigma ** 2), dim=-1)
            ce = ce.masked_scatter(at, -(soft * logp[:, is_num]).sum(-1)) * mask
    if first_weight != 1.0:
        first = mask & (mask.cumsum(1) == 1)
        ce = ce * torch.where(first, first_weight, 1.0)
    return ce.sum() / mask.sum().clamp(min=1)


def _cosine(step: int, warmup: int, total: int) -> float:
    return min(1.0, (step + 1) / max(1, warmup)) * 0.5 * (1 + math.cos(math.pi * min(1.0, step / max(1, total))))


_LISTS = re.compile(r'"(x|y|z|size)":\[([^\]]*)\]')
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?")


def list_numbers(tokenizer, target: str) -> list[tuple[int, int, str, float]]:
    """``(answer token index, node k, list, value)`` for the first token of every number of the
    target's ``x``, ``y``, ``z`` and ``size`` lists: the k-th number of each list is node k's."""
    offsets = tokenizer(target, add_special_tokens=False, return_offsets_mapping=True)["offset_mapping"]
    starts = np.array([a for a, _ in offsets])
    out: list[tuple[int, int, str, float]] = []
    for m in _LISTS.finditer(target):
        for k, num in enumerate(_NUMBER.finditer(m.group(2))):
            at = m.start(2) + num.start()
            i = int(np.searchsorted(starts, at, side="right")) - 1
            if i >= 0 and offsets[i][0] <= at < max(offsets[i][1], offsets[i][0] + 1):
                out.append((i, k, m.group(1), float(num.group())))
    return out


def pointer_pairs(tokenizer, target: str) -> list[tuple[int, int]]:
    """``(answer token index, node k)`` of :func:`list_numbers`."""
    return [(i, k) for i, k, _, _ in list_numbers(tokenizer, target)]


#: A true node and the node token the copy loss points its numbers at lie at most this far apart
#: (camera units; the heatmap's cell is 0.07): a node the tower missed is the language model's to write.
COPY_MATCH = 0.1


def _copy_loss(model, labels, records, tokenizer):
    """The copy head's supervision (models/node_tokens.py): at every answer position its selector's
    cross-entropy against "x", "y" (the next token is the first of an x or y number whose node the
    tower found, within ``COPY_MATCH``) or "neither" (every other token, z and size, a node the
    tower missed), plus at those x and y numbers its attention's cross-entropy against the found
    node's token. Without it the copy path, which starts pointing at the nodes' mean, is switched
    off by the selector before its attention has learnt anything. Labelling only the number
    positions (the copy moves number tokens only) was measured worse (docs/learning-check.md)."""
    import torch
    import torch.nn.functional as F

    index, seen = model.copy_first_image
    tower = model.model.vision_tower
    found_x, found_y, found = tower.node_x[index], tower.node_y[index], tower.node_present[index] & seen[:, None]
    select = torch.full(labels.shape, -100, dtype=torch.long)
    rows, queries, keys = [], [], []
    for b, rec in enumerate(records):
        answer = (labels[b] != -100).nonzero().flatten()
        if not len(answer):
            continue
        start = int(answer[0])
        select[b, start - 1:int(answer[-1])] = 2
        numbers = list_numbers(tokenizer, rec.target)
        truth = {(name, k): v for _, k, name, v in numbers}
        on = found[b].nonzero().flatten()
        for i, k, name, _ in numbers:
            q = start + i - 1
            if name not in ("x", "y") or not len(on) or ("x", k) not in truth or ("y", k) not in truth or q + 1 >= labels.shape[1]:
                continue
            d = torch.hypot(found_x[b, on] - truth["x", k], found_y[b, on] - truth["y", k])
            j = int(d.argmin())
            if float(d[j]) <= COPY_MATCH:
                select[b, q] = 0 if name == "x" else 1
                rows.append(b), queries.append(q), keys.append(int(on[j]))
    loss = F.cross_entropy(model.copy_select_logits.float().transpose(1, 2), select, ignore_index=-100)
    if rows:
        scores = model.copy_scores[torch.tensor(rows), torch.tensor(queries)].float()
        loss = loss + F.cross_entropy(scores, torch.tensor(keys))
    return loss


def tower_order(truth: np.ndarray, found: np.ndarray, radius: float = COPY_MATCH) -> list[int]:
    """The true nodes (camera ``(n, 2+)``) in the order the tower lists the nodes it found
    (``found``, ``(m, 2)``, in the tower's reading order), ``order[k]`` being the true node written
    k-th: each true node matched one to one to a found node within ``radius`` (the nearest pairs,
    Hungarian) in its node's place, then the ones the tower missed, in the order given. Missed
    nodes go last so that they shift no found node's place: the k-th found node is then the k-th
    written one, up to the tower's false finds."""
    from scipy.optimize import linear_sum_assignment

    n = len(truth)
    place = np.full(n, np.inf)
    if len(found) and n:
        d = np.hypot(truth[:, None, 0] - found[None, :, 0], truth[:, None, 1] - found[None, :, 1])
        rows, cols = linear_sum_assignment(d)
        near = d[rows, cols] <= radius
        place[rows[near]] = cols[near]
    return [int(k) for k in np.argsort(place, kind="stable")]


def tower_order_targets(model):
    """The collator's ``retarget`` (training/data.py) for ``tower_order``: every record's
    description with its nodes in the order the frozen tower finds them in the record's (augmented)
    first picture. Teacher forcing in the truth's reading order disagrees with the tower's for
    about a fifth of the nodes (near ties in height swap places), and there the copy head's k-th
    node token is another node, so the language model's loss taught the copy head to distrust x."""
    import torch

    from sketch2minsurf.description import reorder_description

    tower = model.model.vision_tower

    def retarget(records, encs):
        texts = [r.target for r in records]
        if not records:
            return texts
        training = getattr(tower, "training", False)
        with torch.no_grad():  # in eval mode: the batch norms' statistics stay as they are
            if training:
                tower.eval()
            tower(pixel_values=torch.cat([e["pixel_values"][:1] for e in encs]))
            if training:
                tower.train()
        xs, ys, present = tower.node_x.numpy(), tower.node_y.numpy(), tower.node_present.numpy()
        for b, rec in enumerate(records):
            if rec.gt is None or rec.gt.n_nodes < 2:
                continue
            on = present[b]
            written = json.loads(rec.target)
            listed = np.column_stack([written["x"], written["y"]]).astype(np.float64)
            truth = rec.gt.positions[:, :2]
            if len(listed) != len(truth) or np.abs(listed[:, None] - truth[None]).max(-1).min(1).max() > 0.011:
                continue  # the relative frame (v1, v2): its first node is the origin, which another order would move
            order = tower_order(listed, np.column_stack([xs[b][on], ys[b][on]]))
            retarget.answers += 1
            if order != list(range(rec.gt.n_nodes)):
                texts[b] = reorder_description(rec.target, order)
                retarget.rewritten += 1
        return texts

    retarget.answers = retarget.rewritten = 0  # camera-frame answers seen, and those given another order
    return retarget


def _pointer_loss(attentions, batch_ids, labels, records, tokenizer, image_token_id: int, grid: int, layers: int, nodes: int = 0):
    """Mean ``-log`` attention of head 0 in the last ``layers`` layers, from the position that
    predicts a node's number to the image token (of the first image) whose cell holds that node,
    over every number of the batch's answers; with ``nodes`` node tokens after the grid's
    (models/node_tokens.py), to the node token of the same place in the reading order. Nodes are
    in reading order in the descriptions."""
    import torch

    from sketch2minsurf.frames import reading_order

    queries, keys, rows = [], [], []
    for b, rec in enumerate(records):
        if rec.gt is None:
            continue
        image_pos = (batch_ids[b] == image_token_id).nonzero().flatten()[: grid * grid + nodes]
        answer = (labels[b] != -100).nonzero().flatten()
        if len(image_pos) < grid * grid + nodes or not len(answer):
            continue
        order = reading_order(rec.gt.positions)
        pos = rec.gt.positions[order]
        col = np.clip((pos[:, 0] + 1.0) / 2.0 * grid, 0, grid - 1e-6).astype(int)
        row = np.clip((1.0 - pos[:, 1]) / 2.0 * grid, 0, grid - 1e-6).astype(int)
        start = int(answer[0])
        for i, k in pointer_pairs(tokenizer, rec.target):
            q = start + i - 1
            if k < len(order) and start <= q + 1 < labels.shape[1] and (not nodes or k < nodes):
                queries.append(q)
                keys.append(int(image_pos[grid * grid + k] if nodes else image_pos[row[k] * grid + col[k]]))
                rows.append(b)
    if not queries:
        return torch.zeros(())
    b, q, k = (torch.tensor(x) for x in (rows, queries, keys))
    losses = [-torch.log(a[b, 0, q, k].float() + 1e-6).mean() for a in attentions[-layers:]]
    return torch.stack(losses).mean()


class _Batches:
    """Record batches in a seeded, reshuffled-every-epoch order."""

    def __init__(self, n: int, rng: np.random.Generator):
        self.n, self.rng = n, rng
        self.order, self.k = rng.permutation(n), 0

    def take(self, size: int) -> np.ndarray:
        if self.k + size > self.n:
            self.order, self.k = self.rng.permutation(self.n), 0
        out = self.order[self.k:self.k + size]
        self.k += size
        return out


def pretrain_tiny(params: BaseModelParams, records: Sequence, out_dir: str | Path, progress: bool = True) -> dict[str, Any]:
    """Steps 1-5 of the module docstring on ``records`` (with ground truth); returns the summary."""
    import torch
    from sketch2minsurf.progress import progress as progress_bar

    from sketch2minsurf.io import atomic_write_text
    from sketch2minsurf.models.tiny import (build_tiny, image_features, node_token_count, processor_for, save_tiny, token_grid,
                                            vision_modules, vision_tokens_module)
    from sketch2minsurf.models.tokenizer import train_tokenizer

    from .data import S2MSCollator

    p = params.pretrain
    ordering = p.tower_order and bool(node_token_count(params.model)) and params.model.node_copy
    if ordering and p.vision_lr_scale != 0:
        raise ValueError("params base_model.pretrain.tower_order needs vision_lr_scale: 0 (the answers follow the order the frozen "
                         "tower finds the nodes in); set tower_order: false to train the tower in the joint phase")
    torch.set_num_threads(p.num_threads)
    torch.manual_seed(p.seed)
    rng = np.random.default_rng(p.seed)
    if not records:
        raise ValueError("pretrain: no training records; build the datasets first (dvc repro dataset)")
    # 1-2. Tokenizer, model, processor.
    tok = train_tokenizer(_texts(records), params.model.vocab_size)
    model = build_tiny(params.model, tok, seed=p.seed)
    processor = processor_for(params.model, tok)
    from .augment import DrawingAugment

    augment = DrawingAugment(p.augment, p.seed + 1) if p.augment > 0 else None
    collate = S2MSCollator(processor, p.max_length, cache=True, image_size=params.model.image_size, augment=augment)
    grid = token_grid(params.model)
    head = torch.nn.Linear(params.model.hidden_size, DENSE_CHANNELS)
    captured: list[torch.Tensor] = []
    vis_module, vis_rows = vision_tokens_module(model)
    hook = vis_module.register_forward_hook(lambda m, i, o: captured.append(vis_rows(o)))
    heat_head, heat_hook, heat_grid, early = None, None, 0, []
    nodes = node_token_count(params.model)
    # The heatmap reads fast_vlm's ResNet; the other towers have no stride-8 stage, and skip it.
    heating = p.heatmap_weight > 0 and p.vision_steps > 0 and params.model.arch == "fast_vlm"
    if nodes and not heating:
        raise ValueError("params base_model.model.node_tokens needs base_model.pretrain.heatmap_weight > 0 and vision_steps > 0 "
                         "(the node tokens are the heatmap's peaks): set both, or node_tokens to 0")
    if heating:
        from .heatmap import heat_stage, make_heat_head

        stage, channels, heat_grid = heat_stage(model, params.model)
        if nodes:  # the model's own heat head, whose peaks become the node tokens
            tower = model.model.vision_tower
            heat_hook = tower.heat_head.register_forward_hook(lambda m, i, o: early.append(o))
        else:
            heat_head = make_heat_head(channels)
            heat_hook = stage.register_forward_hook(lambda m, i, o: early.append(o))
    # The node tokens' linear map learns in the joint phase, from the language model's loss.
    late = {id(x) for x in model.model.vision_tower.node_proj.parameters()} if nodes else set()
    vision_params = [x for m in vision_modules(model) for x in m.parameters() if id(x) not in late]
    vision_ids = {id(x) for x in vision_params}
    other_params = [x for x in model.parameters() if id(x) not in vision_ids]
    targets: dict[int, torch.Tensor] = {}

    def dense_of(idx: Sequence[int]) -> torch.Tensor:
        for i in idx:
            if i not in targets:
                targets[i] = torch.from_numpy(dense_targets(records[i].gt, grid))
        return torch.cat([targets[i] for i in idx for _ in records[i].images])

    model.train()
    t0 = time.time()
    log: list[dict[str, float]] = []
    # 3. The vision tower alone on the dense task.
    vision_done = 0
    if p.vision_steps:
        heads = list(head.parameters()) + (list(heat_head.parameters()) if heat_head is not None else [])
        opt = torch.optim.AdamW(vision_params + heads, lr=p.learning_rate, weight_decay=p.weight_decay)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _cosine(s, p.warmup_steps, p.vision_steps))
        batches = _Batches(len(records), rng)
        bar = progress_bar(range(p.vision_steps), desc="pretrain vision", unit="step", disable=not progress)
        for step in bar:
            idx = batches.take(min(p.vision_batch_size, len(records)))
            pixels = [collate.encode(records[i])["extra"] for i in idx]
            captured.clear()
            early.clear()
            image_features(model, {k: torch.cat([px[k] for px in pixels]) for k in pixels[0]})
            dense, parts = dense_loss(head(captured[0]), dense_of(idx), p.count_class_weight, p.presence_weight)
            if heat_hook is not None:
                from .heatmap import HEAT_SIGMAS, focal_loss, heat_target

                heat = torch.cat([torch.from_numpy(heat_target(records[i].gt, heat_grid, HEAT_SIGMAS[params.model.heat_stride]))[None] for i in idx for _ in records[i].images])
                focal = focal_loss((early[0] if nodes else heat_head(early[0]))[:, 0], heat)
                dense = dense + p.heatmap_weight * focal
                parts["heatmap"] = float(focal.detach())
            opt.zero_grad(set_to_none=True)
            dense.backward()
            torch.nn.utils.clip_grad_norm_(vision_params, 1.0)
            opt.step()
            sched.step()
            vision_done = step + 1
            if step % p.log_every == 0 or step == p.vision_steps - 1:
                log.append({"phase": "vision", "step": step, "dense_loss": float(dense.detach()), **parts, "lr": sched.get_last_lr()[0],
                            "seconds": round(time.time() - t0, 2)})
                bar.set_postfix(dense=f"{float(dense.detach()):.4f}")
            _check_cap(p, t0, "vision", step + 1, p.vision_steps)
    if heat_hook is not None:  # the heatmap trains the tower in the vision phase only
        heat_hook.remove()
    # 4. Everything together: LM cross-entropy + dense loss. With
    #    vision_lr_scale 0 the vision tower stays as phase 3 left it (no backward through it,
    #    which makes a joint step about a quarter cheaper) and the dense loss is not computed.
    frozen = p.vision_lr_scale == 0
    for x in vision_params:
        x.requires_grad_(not frozen)
    if frozen:  # and its batch-norm statistics (fast_vlm's ResNet) too
        for m in vision_modules(model):
            m.eval()
    groups = [{"params": other_params + ([] if frozen else list(head.parameters())), "lr": p.learning_rate}]
    if not frozen:
        groups.append({"params": vision_params, "lr": p.learning_rate * p.vision_lr_scale})
    opt = torch.optim.AdamW(groups, weight_decay=p.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _cosine(s, p.warmup_steps, p.steps))
    batches = _Batches(len(records), rng)
    # The pointer loss reads attention weights, which only the eager attention returns.
    pointing = p.pointer_weight > 0
    language = model.model.language_model
    attn_before = language.config._attn_implementation
    if pointing:
        language.set_attn_implementation("eager")
    image_token_id = tok.convert_tokens_to_ids("<|image_pad|>")
    numbers = number_values(tok) if p.number_sigma > 0 else None
    copying = p.copy_weight > 0 and getattr(model, "node_copy", False)
    retarget = tower_order_targets(model) if ordering else None
    bar = progress_bar(range(p.steps), desc="pretrain", unit="step", disable=not progress)
    step = -1
    for step in bar:
        idx = batches.take(min(p.batch_size, len(records)))
        batch_recs = [records[i] for i in idx]
        batch = collate(batch_recs, retarget)
        labels = batch.pop("labels")
        batch.pop("s2ms_gt")
        if retarget is not None:  # the copy loss reads the numbers of the answers taught
            batch_recs = [dataclasses.replace(r, target=t) for r, t in zip(batch_recs, batch.pop("s2ms_targets"))]
        captured.clear()
        out = model(**batch, output_attentions=pointing)
        lm = _lm_loss(out.logits, labels, p.count_weight, numbers, p.number_sigma)
        loss = lm
        pointer = torch.zeros(())
        if pointing:
            pointer = _pointer_loss(out.attentions, batch["input_ids"], labels, batch_recs, tok, image_token_id, grid, p.pointer_layers,
                                    nodes)
            loss = loss + p.pointer_weight * pointer
        copy = torch.zeros(())
        if copying:
            copy = _copy_loss(model, labels, batch_recs, tok)
            loss = loss + p.copy_weight * copy
        dense, parts = torch.zeros(()), {}
        if captured and not frozen:
            dense, parts = dense_loss(head(captured[0]), dense_of(idx), p.count_class_weight, p.presence_weight)
            loss = loss + dense
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if step % p.log_every == 0 or step == p.steps - 1:
            log.append({"phase": "joint", "step": step, "lm_loss": float(lm.detach()), "dense_loss": float(dense.detach()),
                        "pointer_loss": float(pointer.detach()), "copy_loss": float(copy.detach()), **parts,
                        "lr": sched.get_last_lr()[0], "seconds": round(time.time() - t0, 2)})
            bar.set_postfix(lm=f"{float(lm.detach()):.3f}", dense=f"{float(dense.detach()):.4f}", **({"copy": f"{float(copy.detach()):.3f}"} if copying else {}))
        _check_cap(p, t0, "joint", step + 1, p.steps)
    hook.remove()
    if pointing:
        language.set_attn_implementation(attn_before)
    for x in vision_params:
        x.requires_grad_(True)
    # 5. Save.
    model.eval()
    summary = {
        "vision_steps_done": vision_done, "steps_done": step + 1, "minutes": (time.time() - t0) / 60.0, "records": len(records),
        "params": {"model": asdict(params.model), "pretrain": asdict(p)},
        "n_parameters": sum(x.numel() for x in model.parameters()), "log": log,
    }
    if retarget is not None:
        summary["tower_order"] = {"answers": retarget.answers, "rewritten": retarget.rewritten}
    save_tiny(model, processor, out_dir, {"kind": "tiny", **summary["params"]})
    # The dense head is no part of the model; kept beside it for diagnostics (dense_head_of).
    from safetensors.torch import save_file

    save_file({k: v.detach().contiguous() for k, v in head.state_dict().items()}, str(Path(out_dir) / DENSE_HEAD))
    if heat_head is not None:
        save_file({k: v.detach().contiguous() for k, v in heat_head.state_dict().items()}, str(Path(out_dir) / HEAT_HEAD))
    atomic_write_text(Path(out_dir) / "pretrain.json", json.dumps(summary, indent=2) + "\n")
    return summary
