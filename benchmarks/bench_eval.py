"""Evaluation throughput of a row's model: test images per second, batched against one at a time.

Loads a base model (and a training folder's adapter, merged), takes the first ``--images``
records of one test set and times :func:`sketch2minsurf.evaluation.generate.generate_texts`
greedily at each ``--batch-sizes`` value, the sizes interleaved within every repeat so they see
the same machine load; reports the median images per second (and new tokens per second) over
``--repeats``, the speed-up over batch size 1, and whether the batched texts equal the
unbatched ones (they must: left padding changes no position).

``--modes free,constrained`` times generation without and with the description grammar
(:mod:`sketch2minsurf.grammar`) side by side, the modes interleaved like the batch sizes, and
reports the constrained run's time over the free one's per image and per generated token, and
the share of texts that parse in each mode. ``--temperature 1.0 --top-p 0.95`` samples as the
table rows do (seeded, so every repeat writes the same texts).

    python benchmarks/bench_eval.py --model data/models/tiny --train data/train/default \
        --dataset data/datasets/v4 [--test-set overlay --images 16 --batch-sizes 1,8,16 --repeats 3]
        [--modes free,constrained --temperature 1.0 --top-p 0.95 --version v4]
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
    ap.add_argument("--modes", default="free", help="comma-separated: free (no grammar), constrained (description grammar)")
    ap.add_argument("--version", default="v4", help="description version of the grammar")
    ap.add_argument("--temperature", type=float, default=0.0, help="0 is greedy decoding")
    ap.add_argument("--top-p", type=float, default=1.0)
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

    from sketch2minsurf.description import parse
    from sketch2minsurf.evaluation.generate import token_grammar

    modes = a.modes.split(",")
    if not set(modes) <= {"free", "constrained"}:
        raise SystemExit(f"error: --modes {a.modes!r}: use free and/or constrained")
    t = time.perf_counter()
    grammar = token_grammar(proc, a.version) if "constrained" in modes else None
    grammar_s = time.perf_counter() - t
    runs = [(m, b) for m in modes for b in sizes]
    seconds: dict[tuple, list[float]] = {r: [] for r in runs}
    texts: dict[tuple, list] = {}
    for _ in range(a.repeats):
        for m, b in runs:
            t = time.perf_counter()
            texts[m, b] = generate_texts(model, proc, recs, batch_size=b, max_new_tokens=a.max_new_tokens, progress=False,
                                         temperature=a.temperature, top_p=a.top_p, seed=0,
                                         grammar=grammar if m == "constrained" else None)
            seconds[m, b].append(time.perf_counter() - t)
    rows = []
    for m, b in runs:
        tokens = sum(len(proc.tokenizer(t[0], add_special_tokens=False)["input_ids"]) for t in texts[m, b])
        med = statistics.median(seconds[m, b])
        base = statistics.median(seconds[m, sizes[0]])
        rows.append({"mode": m, "batch_size": b, "median_s": round(med, 3), "images_per_s": round(len(recs) / med, 3),
                     "new_tokens": tokens, "new_tokens_per_s": round(tokens / med, 1), "speedup": round(base / med, 2),
                     "parse_rate": round(sum(parse(t[0], a.version).ok for t in texts[m, b]) / len(recs), 3),
                     "same_texts": texts[m, b] == texts[m, sizes[0]], "runs_s": [round(s, 3) for s in seconds[m, b]]})
    by = {(r["mode"], r["batch_size"]): r for r in rows}
    ratios = [{"batch_size": b,
               "time_per_image": round(by["constrained", b]["median_s"] / by["free", b]["median_s"], 3),
               "time_per_token": round((by["constrained", b]["median_s"] / max(by["constrained", b]["new_tokens"], 1))
                                       / (by["free", b]["median_s"] / max(by["free", b]["new_tokens"], 1)), 3)}
              for b in sizes if ("free", b) in by and ("constrained", b) in by]
    result = {"command": "python " + " ".join(shlex.quote(x) for x in [sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
              "images": len(recs), "test_set": a.test_set, "max_new_tokens": a.max_new_tokens, "threads": a.threads,
              "temperature": a.temperature, "top_p": a.top_p, "repeats": a.repeats, "grammar_build_s": round(grammar_s, 3),
              "model_type": model.config.model_type, "results": rows, "constrained_over_free": ratios}
    print(result["command"])
    # The texts are counted by tokenizing them again: close to the generated count, not equal
    # (a byte-level BPE does not round-trip arbitrary model output to the same ids).
    print(f"{len(recs)} images of test_{a.test_set}, temperature {a.temperature}, top-p {a.top_p}, {a.threads} threads, "
          f"median of {a.repeats}")
    for r in rows:
        print(f"  {r['mode']:>11} batch {r['batch_size']:>3}: {r['images_per_s']:7.3f} images/s  {r['new_tokens_per_s']:8.1f} tokens/s  "
              f"x{r['speedup']:<5} parse rate {r['parse_rate']:.2f}  same texts as batch {sizes[0]}: {r['same_texts']}")
    for q in ratios:
        print(f"  constrained / free at batch {q['batch_size']}: {q['time_per_image']:.3f} x the time per image, "
              f"{q['time_per_token']:.3f} x per generated token")
    if grammar is not None:
        print(f"  grammar built over the vocabulary in {grammar_s:.2f} s (once per tokenizer and version)")
    if a.json:
        a.json.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
