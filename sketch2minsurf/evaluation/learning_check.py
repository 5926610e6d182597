"""The learning check: does a trained model read the sketch, or only the output format?

:func:`learning_check` measures three things on a test file of a dataset version:

1. **parse rate**: the share of generated descriptions (greedy by default) that parse into a
   valid skeleton;
2. **score against the best blind answer**: the model's mean score, and the mean score of the
   one training skeleton that scores best when given for every image (and, for both, the share
   of right node counts, the score's factor, and for the model, per true count, the counts it
   wrote: ``node_count_table``)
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

__all__ = ["learning_check", "judge", "count_table", "pass_rule", "teacher_forced_loss", "generate_descriptions", "test_files_of"]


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


def _position_medians(pairs: list[np.ndarray]) -> dict[str, float | None]:
    """Median |dx| and |dy| over every matched node pair of a test set (None without any)."""
    if not pairs or not sum(len(p) for p in pairs):
        return {"x": None, "y": None}
    d = np.concatenate([p for p in pairs if len(p)])
    return {"x": float(np.median(d[:, 0])), "y": float(np.median(d[:, 1]))}


def _matched(results, test) -> list[np.ndarray]:
    from sketch2minsurf.frames import to_frame
    from sketch2minsurf.metrics import matched_position_errors

    return [matched_position_errors(pr.skeleton, to_frame(r.gt, pr.frame)) for pr, r in zip(results, test) if pr.ok]


def count_table(predicted: list[int | None], truth: list[int]) -> dict[str, dict[str, Any]]:
    """Per true node count: how many images, the share read right, and the counts written for
    them (``"none"`` where a description did not parse). A model that recognises a shape family
    rather than counting writes only that family's usual counts, which the overall accuracy hides."""
    table: dict[str, dict[str, Any]] = {}
    for n in sorted(set(truth)):
        got = [p for p, t in zip(predicted, truth) if t == n]
        hist: dict[str, int] = {}
        for p in sorted(got, key=lambda v: (v is None, v or 0)):
            key = "none" if p is None else str(p)
            hist[key] = hist.get(key, 0) + 1
        table[str(n)] = {"images": len(got), "right": float(np.mean([p == n for p in got])), "predicted": hist}
    return table


def judge(texts, test, train, version: str, *, loss_true: float, loss_shuffled: float, seed: int = 0,
          score_margin: float = 0.02, loss_margin: float = 0.02, blind=None) -> dict[str, Any]:
    """Measurements 1 and 2 of generated ``texts`` (one per ``test`` record, whose ``gt`` is the
    truth) against the best blind answer chosen on ``train`` (or ``blind``, a ``(skeleton,
    train score)`` chosen before), and :func:`pass_rule` on them and the two losses of
    measurement 3. Also the node-count accuracy and the matched-node position error (median
    |dx|, |dy| of the Hungarian-matched nodes) of both."""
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
    if blind is None:
        blind = best_blind_skeleton([to_frame(r.gt, spec.frame) for r in train], seed=seed)
    blind_skeleton, blind_train = blind
    blind_pr = ParseResult("ok", blind_skeleton, None, spec.frame)
    blind_metrics = [score_sample(blind_pr, r.gt).metrics for r in test]
    blind_test = float(np.mean([m["score"] for m in blind_metrics]))
    mean_score = float(np.mean(scores))
    return {
        "n_test": len(test), "parse_rate": parse_ok, "mean_score": mean_score,
        "blind_score_test": blind_test, "blind_score_train": float(blind_train),
        # The score's factor: a wrong node count scores 0, so this is what the model must read.
        "node_num_acc": float(np.mean([m["node_num_acc"] for m in metrics])),
        "blind_node_num_acc": float(np.mean([m["node_num_acc"] for m in blind_metrics])),
        "node_count_table": count_table([pr.skeleton.n_nodes if pr.ok else None for pr in results], [r.gt.n_nodes for r in test]),
        "position_error_median": _position_medians(_matched(results, test)),
        "blind_position_error_median": _position_medians(_matched([blind_pr] * len(test), test)),
        "loss_true_images": loss_true, "loss_shuffled_images": loss_shuffled,
        "distinct_outputs": len(set(texts)),
        "margins": {"score": score_margin, "loss_relative": loss_margin},
        "passed": pass_rule(parse_ok, mean_score, blind_test, loss_true, loss_shuffled, score_margin, loss_margin),
        "scores": scores, "statuses": [pr.status for pr in results],
        "node_right": [m["node_num_acc"] == 1.0 for m in metrics],
    }


def test_files_of(dataset_dir: str | Path, first: str = "test_overlay.jsonl") -> list[str]:
    """Every ``test_*.jsonl`` of a dataset folder, ``first`` (the pass rule's set) leading when present."""
    names = sorted(p.name for p in Path(dataset_dir).glob("test_*.jsonl"))
    if not names:
        raise ValueError(f"{dataset_dir}: no test_*.jsonl; build the dataset first (dvc repro dataset@vN)")
    return sorted(names, key=lambda n: n != first)


def learning_check(base_model: str | Path, dataset_dir: str | Path, renders_dir: str | Path, *, adapter: str | Path | None = None,
                   version: str = "v4", test_files: list[str] | str | None = None, limit: int | None = None,
                   max_new_tokens: int = 1024, seed: int = 0, num_threads: int = 2, progress: bool = True,
                   score_margin: float = 0.02, loss_margin: float = 0.02, constrained: bool = False,
                   predictions: str | Path | None = None) -> dict[str, Any]:
    """The three measurements of the module docstring on each of ``test_files`` (default: every
    test set of the dataset folder, ``test_overlay.jsonl`` first), as a dict (also what the CLI
    prints). The pass rule is the first set's (``passed``); every set reports its own beside it.

    ``constrained`` generates under the description grammar; off by default, since the parse
    rate is then 1 by construction and no longer says whether the model learnt the format.
    ``predictions``: a JSONL file that receives one line per generated description.
    """
    import torch

    from sketch2minsurf.baselines import best_blind_skeleton
    from sketch2minsurf.description import get_version
    from sketch2minsurf.frames import to_frame
    from sketch2minsurf.models.load import load_model
    from sketch2minsurf.training.data import load_ground_truth, load_records

    from .generate import token_grammar

    torch.set_num_threads(num_threads)
    torch.manual_seed(seed)
    t0 = time.time()
    files = [test_files] if isinstance(test_files, str) else list(test_files or test_files_of(dataset_dir))
    gt = load_ground_truth(renders_dir)
    tests = {f: load_records(Path(dataset_dir) / f, gt, limit=limit) for f in files}
    train = load_records(Path(dataset_dir) / "train.jsonl", gt)
    blind = best_blind_skeleton([to_frame(r.gt, get_version(version).frame) for r in train], seed=seed)
    model, proc = load_model(base_model, adapter)
    grammar = token_grammar(proc, version) if constrained else None
    sets: dict[str, Any] = {}
    lines: list[str] = []
    for f, test in tests.items():
        # 3. Teacher-forced loss, own images against a derangement (shift by one).
        shuffled = {r.id: test[(i + 1) % len(test)].images for i, r in enumerate(test)}
        loss_true = teacher_forced_loss(model, proc, test)
        loss_shuf = teacher_forced_loss(model, proc, test, image_override=shuffled)
        # 1. Parse rate and 2. score of generated descriptions, against the best blind answer.
        texts = generate_descriptions(model, proc, test, max_new_tokens=max_new_tokens, progress=progress, grammar=grammar)
        verdict = judge(texts, test, train, version, loss_true=loss_true, loss_shuffled=loss_shuf, seed=seed,
                        score_margin=score_margin, loss_margin=loss_margin, blind=blind)
        scores, statuses, right = verdict.pop("scores"), verdict.pop("statuses"), verdict.pop("node_right")
        lines += [json.dumps({"test_file": f, "id": r.id, "text": t, "status": st, "score": sc, "node_count_right": ok})
                  for r, t, st, sc, ok in zip(test, texts, statuses, scores, right)]
        verdict["examples"] = [{"id": r.id, "text": t[:300], "score": sc} for r, t, sc in list(zip(test, texts, scores))[:3]]
        sets[f] = verdict
    if predictions is not None:
        from sketch2minsurf.io import atomic_write_text

        atomic_write_text(predictions, "".join(line + "\n" for line in lines))
    first = sets[files[0]]
    return {
        "version": version, "test_file": files[0], "adapter": str(adapter or ""), "constrained": constrained,
        # The first set's verdict at the top level, where the pass rule reads it.
        **{k: v for k, v in first.items() if k != "examples"},
        "test_sets": sets, "seconds": time.time() - t0,
    }


def main_print(report: dict[str, Any]) -> str:
    return json.dumps(report, indent=2)
