"""The learning check: does a trained model read the sketch, or only the output format?

:func:`learning_check` measures three things on a test file of a dataset version:

1. **parse rate**: the share of generated descriptions (greedy by default) that parse into a
   valid skeleton;
2. **score against the best blind answer**: the model's mean score, and the mean score of the
   one training skeleton that scores best when given for every image (and, for both, the share
   of right node counts, the score's factor)
   (:func:`sketch2minsurf.baselines.best_blind_skeleton`, chosen on the training set, in the
   version's frame); a model that ignores its input cannot beat it;
3. **true against shuffled images**: the teacher-forced target loss with each record's own
   image(s), and with the images of another record (a fixed derangement). If the model uses the
   picture, the first is clearly lower.

"Clearly" is explicit: the score must beat the blind answer's by ``score_margin`` (absolute),
and the shuffled-image loss must exceed the true-image loss by ``loss_margin`` (relative), so a
difference in the fifth decimal of an untrained model does not count as reading the sketch.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["learning_check", "judge", "pass_rule", "teacher_forced_loss", "generate_descriptions"]


def teacher_forced_loss(model, proc, records, image_override=None, batch_size: int = 4, max_length: int = 4096) -> float:
    """Token-mean target cross-entropy over ``records`` (optionally with other records' images)."""
    import torch

    from sketch2minsurf.training.data import S2MSCollator
    from sketch2minsurf.training.s2ms_trainer import per_sample_ce

    collate = S2MSCollator(proc, max_length, image_override=image_override)
    tot, n = 0.0, 0
    with torch.no_grad():
        for i in range(0, len(records), batch_size):
            b = collate(records[i:i + batch_size])
            labels = b.pop("labels")
            b.pop("s2ms_gt")
            b = {k: v.to(model.device) for k, v in b.items()}
            s, c = per_sample_ce(model(**b).logits, labels.to(model.device))
            tot, n = tot + float(s.sum()), n + int(c.sum())
    return tot / max(1, n)


def generate_descriptions(model, proc, records, max_new_tokens: int = 1024, sample: bool = False,
                          temperature: float = 1.0, top_p: float = 0.95, progress: bool = True,
                          batch_size: int = 16, grammar=None) -> list[str]:
    """One generated description per record, in left-padded batches (greedy unless ``sample``;
    under the description ``grammar`` when one is given).

    The evaluation stage's generator (:func:`sketch2minsurf.evaluation.generate.generate_texts`);
    greedy batched output equals one-at-a-time output (tested there).
    """
    from .generate import generate_texts

    texts = generate_texts(model, proc, records, batch_size=batch_size, max_new_tokens=max_new_tokens,
                           temperature=temperature if sample else 0.0, top_p=top_p, seed=None, progress=progress,
                           grammar=grammar)
    return [t[0] for t in texts]


def pass_rule(parse_rate: float, mean_score: float, blind_score: float, loss_true: float, loss_shuffled: float,
              score_margin: float = 0.02, loss_margin: float = 0.02) -> dict[str, bool]:
    """The check's three conditions (the module docstring): which hold."""
    return {
        "parse_rate>=0.9": parse_rate >= 0.9,
        "beats_blind": mean_score > blind_score + score_margin,
        "true_below_shuffled": loss_shuffled > loss_true * (1.0 + loss_margin),
    }


def judge(texts, test, train, version: str, *, loss_true: float, loss_shuffled: float, seed: int = 0,
          score_margin: float = 0.02, loss_margin: float = 0.02) -> dict[str, Any]:
    """Measurements 1 and 2 of generated ``texts`` (one per ``test`` record, whose ``gt`` is the
    truth) against the best blind answer chosen on ``train``, and :func:`pass_rule` on them and the
    two losses of measurement 3."""
    from sketch2minsurf.baselines import best_blind_skeleton
    from sketch2minsurf.description import ParseResult, get_version, parse
    from sketch2minsurf.frames import to_frame
    from sketch2minsurf.scoring import score_sample

    spec = get_version(version)
    results = [parse(t, version) for t in texts]
    metrics = [score_sample(pr, r.gt).metrics for pr, r in zip(results, test)]
    scores = [m["score"] for m in metrics]
    parse_ok = float(np.mean([pr.ok for pr in results]))
    # The best blind answer, chosen on the training skeletons in the version's frame.
    blind, blind_train = best_blind_skeleton([to_frame(r.gt, spec.frame) for r in train], seed=seed)
    blind_pr = ParseResult("ok", blind, None, spec.frame)
    blind_metrics = [score_sample(blind_pr, r.gt).metrics for r in test]
    blind_test = float(np.mean([m["score"] for m in blind_metrics]))
    mean_score = float(np.mean(scores))
    return {
        "parse_rate": parse_ok, "mean_score": mean_score,
        "blind_score_test": blind_test, "blind_score_train": float(blind_train),
        # The score's factor: a wrong node count scores 0, so this is what the model must read.
        "node_num_acc": float(np.mean([m["node_num_acc"] for m in metrics])),
        "blind_node_num_acc": float(np.mean([m["node_num_acc"] for m in blind_metrics])),
        "loss_true_images": loss_true, "loss_shuffled_images": loss_shuffled,
        "distinct_outputs": len(set(texts)),
        "margins": {"score": score_margin, "loss_relative": loss_margin},
        "passed": pass_rule(parse_ok, mean_score, blind_test, loss_true, loss_shuffled, score_margin, loss_margin),
        "scores": scores,
    }


def learning_check(base_model: str | Path, dataset_dir: str | Path, renders_dir: str | Path, *, adapter: str | Path | None = None,
                   version: str = "v4", test_file: str = "test_overlay.jsonl", limit: int | None = None,
                   max_new_tokens: int = 1024, seed: int = 0, num_threads: int = 2, progress: bool = True,
                   score_margin: float = 0.02, loss_margin: float = 0.02, constrained: bool = False) -> dict[str, Any]:
    """The three measurements of the module docstring, as a dict (also what the CLI prints).

    ``constrained`` generates under the description grammar; off by default, since the parse
    rate is then 1 by construction and no longer says whether the model learnt the format.
    """
    import torch

    from sketch2minsurf.models.load import load_model
    from sketch2minsurf.training.data import load_ground_truth, load_records

    torch.set_num_threads(num_threads)
    torch.manual_seed(seed)
    t0 = time.time()
    gt = load_ground_truth(renders_dir)
    test = load_records(Path(dataset_dir) / test_file, gt, limit=limit)
    train = load_records(Path(dataset_dir) / "train.jsonl", gt)
    model, proc = load_model(base_model, adapter)

    # 3. Teacher-forced loss, own images against a derangement (shift by one).
    shuffled = {r.id: test[(i + 1) % len(test)].images for i, r in enumerate(test)}
    loss_true = teacher_forced_loss(model, proc, test)
    loss_shuf = teacher_forced_loss(model, proc, test, image_override=shuffled)

    # 1. Parse rate and 2. score of generated descriptions, against the best blind answer.
    from .generate import token_grammar

    grammar = token_grammar(proc, version) if constrained else None
    texts = generate_descriptions(model, proc, test, max_new_tokens=max_new_tokens, progress=progress, grammar=grammar)
    verdict = judge(texts, test, train, version, loss_true=loss_true, loss_shuffled=loss_shuf, seed=seed,
                    score_margin=score_margin, loss_margin=loss_margin)
    scores = verdict.pop("scores")
    return {
        "version": version, "test_file": test_file, "n_test": len(test), "adapter": str(adapter or ""),
        "constrained": constrained,
        **verdict, "seconds": time.time() - t0,
        "examples": [{"id": r.id, "text": t[:300], "score": s} for r, t, s in list(zip(test, texts, scores))[:3]],
    }


def main_print(report: dict[str, Any]) -> str:
    return json.dumps(report, indent=2)
