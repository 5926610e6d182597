"""The S2MS loss as a ``transformers.Trainer`` that overrides ``compute_loss`` only.

Per sample i, with ``CE_i`` the summed cross-entropy of its target tokens:

1. ``Accuracy_i`` is the score (docs/metrics.md) of the description decoded from the model's own
   teacher-forced argmax over the target span, parsed in the version's frame and scored with
   :func:`sketch2minsurf.scoring.score_sample` (0 when it does not parse);
2. ``f_i = 1 + beta (1 - Accuracy_i)`` is a plain float: no gradient flows through the reward;
3. the loss is ``sum_i f_i CE_i / N``, N the number of target tokens of the *whole accumulated
   batch* (``num_items_in_batch``) when the Trainer counts it, else of this micro-batch.

With beta = 0 every ``f_i`` is 1 and this is exactly the Trainer's token-mean cross-entropy,
under gradient accumulation too: normalising by the accumulated token count (and telling the
Trainer so through ``loss_is_scaled_for_ga``) is what makes 1 x 8 accumulation equal a batch of 8.
The mean Accuracy, mean factor and plain CE of the steps since the last log are kept in
``self.s2ms_stats`` for the tracking callback.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
import torch.nn.functional as F
from transformers import Trainer

from sketch2minsurf.description import parse
from sketch2minsurf.scoring import score_sample

__all__ = ["S2MSTrainer", "s2ms_factors", "target_accuracy", "per_sample_ce"]

IGNORE = -100


def per_sample_ce(logits: torch.Tensor, labels: torch.Tensor, return_argmax: bool = False):
    """Summed target-token cross-entropy per sample and target-token count per sample.

    logits : (B, T, V); labels : (B, T) with -100 off the target. Position t predicts label t+1.
    Only the target rows of the logits are upcast and scored (the prompt and image positions are
    most of the sequence); with ``return_argmax`` the per-sample argmax ids of those rows come too.
    """
    shift_labels = labels[:, 1:]
    mask = shift_labels.ne(IGNORE)
    b_idx, t_idx = mask.nonzero(as_tuple=True)
    rows = logits[:, :-1, :][b_idx, t_idx].float()  # (n_target, V)
    tok = F.cross_entropy(rows, shift_labels[b_idx, t_idx], reduction="none")
    n_tok = mask.sum(dim=1)
    ce_sum = torch.zeros(labels.size(0), dtype=tok.dtype, device=tok.device).index_add(0, b_idx, tok)
    if not return_argmax:
        return ce_sum, n_tok
    with torch.no_grad():
        pred = rows.argmax(dim=-1).split(n_tok.tolist())
    return ce_sum, n_tok, [p.tolist() for p in pred]


def target_accuracy(pred_ids: Sequence[Sequence[int]], gts: Sequence[Any], tokenizer, version: str) -> list[float]:
    """Score of each decoded argmax description against its ground truth (0 for no ground truth)."""
    texts = tokenizer.batch_decode([list(p) for p in pred_ids], skip_special_tokens=True)
    out = []
    for text, gt in zip(texts, gts, strict=True):
        out.append(0.0 if gt is None else float(score_sample(parse(text, version), gt).metrics["score"]))
    return out


def s2ms_factors(accuracy: Sequence[float], beta: float) -> list[float]:
    """``1 + beta (1 - Accuracy)`` per sample."""
    return [1.0 + beta * (1.0 - a) for a in accuracy]


def freeze_frozen_batch_norms(model) -> int:
    """Put every batch norm whose parameters are all frozen into eval mode; the number of them.

    LoRA leaves a convolutional vision tower (the tiny ``fast_vlm``'s ResNet) frozen, but the
    Trainer's ``model.train()`` would make its batch norms normalise by the statistics of the
    current (small) batch, so training would see other image features than inference. In eval
    mode they use the running statistics of pretraining, as generation does."""
    from torch.nn.modules.batchnorm import _BatchNorm

    n = 0
    for m in model.modules():
        if isinstance(m, _BatchNorm) and m.training and not any(p.requires_grad for p in m.parameters()):
            m.eval()
            n += 1
    return n


class S2MSTrainer(Trainer):
    """Trainer with the S2MS loss; ``args`` is an :class:`~.s2ms_config.S2MSConfig`."""

    def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
        freeze_frozen_batch_norms(model)  # after the Trainer's model.train(); no-op without batch norms
        inputs = dict(inputs)
        labels = inputs.pop("labels")
        gts = inputs.pop("s2ms_gt", None) or [None] * labels.size(0)
        inputs.pop("s2ms_targets", None)  # the answers in the tower's order (train.tower_order): labels already hold them
        outputs = model(**inputs)
        ce_sum, n_tok, pred_ids = per_sample_ce(outputs.logits, labels, return_argmax=True)

        # 1. Accuracy of the teacher-forced argmax, target span only; 2. the detached factor.
        beta = float(getattr(self.args, "beta", 0.0))
        tokenizer = getattr(self.processing_class, "tokenizer", self.processing_class)
        acc = target_accuracy(pred_ids, gts, tokenizer, getattr(self.args, "version", "v4"))
        factor = torch.tensor(s2ms_factors(acc, beta), dtype=ce_sum.dtype, device=ce_sum.device)

        # 3. Token-mean over the accumulated batch when the Trainer counted it.
        weighted = (factor * ce_sum).sum()
        if num_items_in_batch is not None:
            denom = num_items_in_batch.to(weighted.device) if torch.is_tensor(num_items_in_batch) else num_items_in_batch
            loss = weighted / denom
            self.loss_is_scaled_for_ga = True
            if self.args.average_tokens_across_devices and self.accelerator.num_processes > 1:
                # The count was summed over processes; DDP averages gradients, so undo that mean.
                loss = loss * self.accelerator.num_processes
        else:
            loss = weighted / n_tok.sum().clamp_min(1)
            self.loss_is_scaled_for_ga = False

        stats = getattr(self, "s2ms_stats", None)
        if stats is None:
            stats = self.s2ms_stats = {"accuracy": 0.0, "factor": 0.0, "ce": 0.0, "tokens": 0, "samples": 0}
        stats["accuracy"] += sum(acc)
        stats["factor"] += float(factor.sum())
        stats["ce"] += float(ce_sum.detach().sum())
        stats["tokens"] += int(n_tok.sum())
        stats["samples"] += len(acc)
        return (loss, outputs) if return_outputs else loss
