"""What a node-token model's tower finds on its own: the count and the positions of its node tokens.

The language model of a model built with ``base_model.model.node_tokens`` writes about the node
count that its node tokens carry, so the tower's own count is the ceiling of the model's. This
script runs the tower alone on the first picture of every test record and reports per test set
how often the number of present node tokens is the true count (and within one node), and the
median |dx|, |dy| between the node tokens' positions and the true nodes (camera frame, the
picture spanning [-1, 1]), Hungarian-matched as in the metrics. It also counts, over all true
nodes, those the tower missed (no found node within 0.1, one to one), the found nodes that match
none, the missed nodes within 0.14 (two heatmap cells) of another true node, and how many true
nodes the copy head would read from the right node token: the k-th node written at the k-th
token within 0.1, with the answer in reading order and in the tower's order
(``train.tower_order``, :func:`sketch2minsurf.training.pretrain.tower_order`).

    python -m benchmarks.node_detection --model data/models/tiny --dataset data/datasets/v4 --renders data/renders
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

#: Two cells of the default stride-8 heatmap (0.071 each): closer nodes compete for one peak.
NEAR = 0.14


def detect_records(model, processor, records, image_size: int) -> list[tuple[int, np.ndarray]]:
    """Per record: the number of present node tokens and their camera (x, y), in token order."""
    import torch

    from sketch2minsurf.training.data import S2MSCollator

    tower = model.model.vision_tower
    collate = S2MSCollator(processor, 1 << 16, image_size=image_size)
    out = []
    for rec in records:
        pixels = collate.encode(rec)["extra"]["pixel_values"][:1]
        with torch.no_grad():
            tower(pixels)  # keeps its heat logits
            x, y, _, present, _ = tower.detect(tower.heat_logits)
        n = int(present.sum())
        out.append((n, np.stack([x[0, :n].numpy(), y[0, :n].numpy()], axis=1)))
    return out


def summarise(found, truths) -> dict[str, float]:
    """Count right, within one node, and the matched median |dx|, |dy|."""
    from scipy.optimize import linear_sum_assignment

    from sketch2minsurf.frames import reading_order
    from sketch2minsurf.training.pretrain import COPY_MATCH, tower_order

    right = within = 0
    dx: list[float] = []
    dy: list[float] = []
    nodes = missed = false = missed_near = reading_place = tower_place = 0
    for (n, xy), true in zip(found, truths):
        right += n == len(true)
        within += abs(n - len(true)) <= 1
        nodes += len(true)
        ok = np.zeros(len(true), bool)
        if n and len(true):
            d = np.linalg.norm(xy[:, None] - true[None], axis=2)
            a, b = linear_sum_assignment(d)
            dx += np.abs(xy[a, 0] - true[b, 0]).tolist()
            dy += np.abs(xy[a, 1] - true[b, 1]).tolist()
            ok[b[d[a, b] <= COPY_MATCH]] = True
        missed += int((~ok).sum())
        false += n - int(ok.sum())
        if len(true) > 1:
            apart = np.linalg.norm(true[:, None] - true[None], axis=2) + np.eye(len(true)) * 9
            missed_near += int((apart.min(1)[~ok] <= NEAR).sum())
        listed = true[reading_order(np.column_stack([true, np.zeros(len(true))]))]

        def at_its_token(order) -> int:
            return sum(1 for k, j in enumerate(order) if k < n and np.linalg.norm(xy[k] - listed[j]) <= COPY_MATCH)

        reading_place += at_its_token(range(len(listed)))
        tower_place += at_its_token(tower_order(listed, xy))
    k = max(len(truths), 1)
    return {"images": len(truths), "count_right": right / k, "within_one": within / k,
            "x_error_median": float(np.median(dx)) if dx else float("nan"), "y_error_median": float(np.median(dy)) if dy else float("nan"),
            "true_nodes": nodes, "missed": missed, "false_found": false, "missed_near_another": missed_near,
            "at_its_token_reading_order": reading_place, "at_its_token_tower_order": tower_place}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, required=True, help="a model folder built with base_model.model.node_tokens")
    ap.add_argument("--dataset", type=Path, required=True, help="dataset folder holding test_*.jsonl")
    ap.add_argument("--renders", type=Path, required=True, help="renders folder holding the ground truth")
    ap.add_argument("--file", action="append", default=None, help="a records file of the dataset folder; repeat for several "
                                                                   "(default: every test_*.jsonl)")
    ap.add_argument("--limit", type=int, default=None, help="first N records of each test set")
    ap.add_argument("--out", type=Path, default=None, help="also write the report here (JSON)")
    a = ap.parse_args(argv)
    import torch

    from sketch2minsurf.io import atomic_write_text
    from sketch2minsurf.models.load import load_model
    from sketch2minsurf.models.node_tokens import node_tokens_of
    from sketch2minsurf.training.data import load_ground_truth, load_records

    torch.set_num_threads(1)
    try:
        model, processor = load_model(a.model, dtype="float32", device="cpu")
    except ValueError as e:
        print(f"node_detection: {e}", file=sys.stderr)
        return 2
    if not node_tokens_of(model.config):
        print(f"node_detection: {a.model} has no node tokens; build one with base_model.model.node_tokens (e.g. 16)", file=sys.stderr)
        return 2
    size = json.loads((a.model / "s2ms_model.json").read_text()).get("model", {}).get("image_size", 224)
    files = [a.dataset / f for f in a.file] if a.file else sorted(a.dataset.glob("test_*.jsonl"))
    missing = [str(f) for f in files if not f.is_file()]
    if not files or missing:
        print(f"node_detection: {', '.join(missing) or f'no test_*.jsonl in {a.dataset}'}: no such records file; "
              "build the datasets (dvc repro dataset) or name one with --file", file=sys.stderr)
        return 2
    gt = load_ground_truth(a.renders)
    report = {}
    for f in files:
        records = load_records(f, gt, limit=a.limit)
        found = detect_records(model, processor, records, size)
        report[f.name] = summarise(found, [np.asarray(r.gt.positions)[:, :2] for r in records])
        print(f"{f.name}: " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in report[f.name].items()), flush=True)
    if a.out:
        atomic_write_text(a.out, json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
