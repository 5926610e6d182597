"""Evaluation throughput of a row's model: test images per second, batched against one at a time.

Loads a base model (and a training folder's adapter, merged), takes the first ``--images``
records of one test set and times :func:`sketch2minsurf.evaluation.generate.generate_texts`
greedily at each ``--batch-sizes`` value, the sizes interleaved within every repeat so they see
the same machine load; reports the median images per second (and new tokens per second) over
``--repeats``, the speed-up over batch size 1, and whether the batched texts equal the
unbatched ones (they must: left padding changes no position).

    python benchmarks/bench_eval.py --model data/models/tiny --train data/train/default \
        --dataset data/datasets/v4 [--test-set overlay --images 16 --batch-sizes 1,8,16 --repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, required=True, help="base model folder")
    ap.add_argument("--train", type=Path, default=None, help="training folder (train.json names the adapter)")
    ap.add_argument("--dataset", type=Path, required=True, help="dataset folder with test_<set>.jsonl")
    ap.add_argument("--test-set", default="overlay")
    ap.add_argument("--images", type=int, default=16)
    ap.add_argument("--batch-sizes", default="1,8,16")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-new-tokens", type=int, default=128)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    a = ap.parse_args(argv)

    import torch
    from transformers.utils import logging as hf_logging

    from sketch2minsurf.evaluation.generate import generate_texts, load_model, load_training
    from sketch2minsurf.training.data import load_records

    hf_logging.disable_progress_bar()
    torch.set_num_threads(a.threads)
    sizes = [int(s) for s in a.batch_sizes.split(",")]
    adapter = load_training(a.train).adapter if a.train else None
    model, proc = load_model(a.model, adapter, dtype="float32")
    recs = load_records(a.dataset / f"test_{a.test_set}.jsonl", limit=a.images)
    generate_texts(model, proc, recs[:2], batch_size=2, max_new_tokens=4, progress=False)  # warm-up

    seconds: dict[int, list[float]] = {b: [] for b in sizes}
    texts: dict[int, list] = {}
    for _ in range(a.repeats):
        for b in sizes:
            t = time.perf_counter()
            texts[b] = generate_texts(model, proc, recs, batch_size=b, max_new_tokens=a.max_new_tokens, progress=False)
            seconds[b].append(time.perf_counter() - t)
    tokens = sum(len(proc.tokenizer(t[0], add_special_tokens=False)["input_ids"]) for t in texts[sizes[0]])
    base = statistics.median(seconds[sizes[0]])
    rows = []
    for b in sizes:
        med = statistics.median(seconds[b])
        rows.append({"batch_size": b, "median_s": round(med, 3), "images_per_s": round(len(recs) / med, 3),
                     "new_tokens_per_s": round(tokens / med, 1), "speedup": round(base / med, 2),
                     "same_texts": texts[b] == texts[sizes[0]], "runs_s": [round(s, 3) for s in seconds[b]]})
    result = {"command": "python " + " ".join(shlex.quote(x) for x in [sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
              "images": len(recs), "test_set": a.test_set, "max_new_tokens": a.max_new_tokens, "threads": a.threads,
              "new_tokens_per_image_retokenized": round(tokens / len(recs), 1), "repeats": a.repeats,
              "model_type": model.config.model_type, "results": rows}
    print(result["command"])
    # The texts are counted by tokenizing them again: close to the generated count, not equal
    # (a byte-level BPE does not round-trip arbitrary model output to the same ids).
    print(f"{len(recs)} images of test_{a.test_set}, about {result['new_tokens_per_image_retokenized']} new tokens per image (greedy), "
          f"{a.threads} threads, median of {a.repeats}")
    for r in rows:
        print(f"  batch {r['batch_size']:>3}: {r['images_per_s']:7.3f} images/s  {r['new_tokens_per_s']:8.1f} tokens/s  "
              f"x{r['speedup']:<5} same texts as batch {sizes[0]}: {r['same_texts']}")
    if a.json:
        a.json.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
