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

``--reference REF`` runs the generation code of git revision ``REF`` (its
``sketch2minsurf/evaluation/generate.py``, loaded beside today's) on the same model and
records, interleaved with today's, so the two are timed under the same load. Besides wall-clock
seconds every result has the process's CPU seconds: on a machine shared with other work the
CPU time is the steadier measure of what the code costs.

    python benchmarks/bench_eval.py --model data/models/tiny --train data/train/default \
        --dataset data/datasets/v4 [--test-set overlay --images 16 --batch-sizes 1,8,16 --repeats 3]
        [--modes free,constrained --temperature 1.0 --top-p 0.95 --version v4 --reference 111b3b9]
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
    ap.add_argument("--renders", type=Path, default=None, help="renders folder the records' images must lie in")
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
    ap.add_argument("--reference", default=None, help="git revision whose generate.py runs side by side with today's")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    a = ap.parse_args(argv)

    import torch
    from transformers.utils import logging as hf_logging

    from sketch2minsurf.evaluation.generate import generate_texts, load_model, load_training
    codes = {"today": generate_texts}
    ref_grammar = None
    if a.reference:
        codes[a.reference], ref_grammar = _reference_code(a.reference)
    from sketch2minsurf.training.data import load_records

    hf_logging.disable_progress_bar()
    torch.set_num_threads(a.threads)
    sizes = [int(s) for s in a.batch_sizes.split(",")]
    adapter = load_training(a.train).adapter if a.train else None
    model, proc = load_model(a.model, adapter, dtype="float32")
    recs = load_records(a.dataset / f"test_{a.test_set}.jsonl", limit=a.images, images_root=a.renders)
    generate_texts(model, proc, recs[:2], batch_size=2, max_new_tokens=4, progress=False)  # warm-up

    from sketch2minsurf.description import parse
    from sketch2minsurf.evaluation.generate import token_grammar

    modes = a.modes.split(",")
    if not set(modes) <= {"free", "constrained"}:
        raise SystemExit(f"error: --modes {a.modes!r}: use free and/or constrained")
    t = time.perf_counter()
    grammar = token_grammar(proc, a.version) if "constrained" in modes else None
    grammar_s = time.perf_counter() - t
    grammars = {"today": grammar}
    if ref_grammar is not None:
        grammars[a.reference] = (ref_grammar.TokenGrammar.from_tokenizer(proc.tokenizer, a.version)
                                 if "constrained" in modes else None)
    runs = [(c, m, b) for c in codes for m in modes for b in sizes]
    seconds: dict[tuple, list[float]] = {r: [] for r in runs}
    cpu: dict[tuple, list[float]] = {r: [] for r in runs}
    texts: dict[tuple, list] = {}
    for _ in range(a.repeats):
        for c, m, b in runs:
            t, p = time.perf_counter(), time.process_time()
            texts[c, m, b] = codes[c](model, proc, recs, batch_size=b, max_new_tokens=a.max_new_tokens, progress=False,
                                      temperature=a.temperature, top_p=a.top_p, seed=0,
                                      grammar=grammars[c] if m == "constrained" else None)
            seconds[c, m, b].append(time.perf_counter() - t)
            cpu[c, m, b].append(time.process_time() - p)
    rows = []
    for c, m, b in runs:
        tokens = sum(len(proc.tokenizer(t[0], add_special_tokens=False)["input_ids"]) for t in texts[c, m, b])
        med = statistics.median(seconds[c, m, b])
        med_cpu = statistics.median(cpu[c, m, b])
        base = statistics.median(seconds[c, m, sizes[0]])
        rows.append({"code": c, "mode": m, "batch_size": b, "median_s": round(med, 3), "images_per_s": round(len(recs) / med, 3),
                     "median_cpu_s": round(med_cpu, 3), "images_per_cpu_s": round(len(recs) / med_cpu, 3),
                     "new_tokens": tokens, "new_tokens_per_s": round(tokens / med, 1), "speedup": round(base / med, 2),
                     "parse_rate": round(sum(parse(t[0], a.version).ok for t in texts[c, m, b]) / len(recs), 3),
                     "same_texts": texts[c, m, b] == texts[c, m, sizes[0]], "runs_s": [round(s, 3) for s in seconds[c, m, b]],
                     "runs_cpu_s": [round(s, 3) for s in cpu[c, m, b]]})
    by = {(r["mode"], r["batch_size"]): r for r in rows if r["code"] == "today"}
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
          f"median of {a.repeats}; load average before {os.getloadavg()[0]:.1f}")
    for r in rows:
        print(f"  {r['code']:>8} {r['mode']:>11} batch {r['batch_size']:>3}: {r['images_per_s']:7.3f} images/s "
              f"({r['images_per_cpu_s']:7.3f} per CPU second)  {r['new_tokens_per_s']:8.1f} tokens/s  "
              f"x{r['speedup']:<5} parse rate {r['parse_rate']:.2f}  same texts as batch {sizes[0]}: {r['same_texts']}")
    for q in ratios:
        print(f"  constrained / free at batch {q['batch_size']}: {q['time_per_image']:.3f} x the time per image, "
              f"{q['time_per_token']:.3f} x per generated token")
    if grammar is not None:
        print(f"  grammar built over the vocabulary in {grammar_s:.2f} s (once per tokenizer and version)")
    if a.json:
        a.json.write_text(json.dumps(result, indent=2) + "\n")
    return result


def _reference_code(ref: str):
    """``(generate_texts, grammar module)`` of git revision ``ref``: its
    ``evaluation/generate.py`` and ``grammar.py`` imported from ``git show`` beside today's."""
    import importlib.util
    import subprocess
    import tempfile

    root = Path(__file__).resolve().parent.parent
    folder = Path(tempfile.mkdtemp())
    mods = []
    for rel in ("sketch2minsurf/evaluation/generate.py", "sketch2minsurf/grammar.py"):
        try:
            code = subprocess.run(["git", "show", f"{ref}:{rel}"], cwd=root, check=True, capture_output=True, text=True).stdout
        except subprocess.CalledProcessError as e:
            raise SystemExit(f"error: --reference {ref}: git show {rel} failed ({e.stderr.strip()}); name a commit of this repository")
        name = f"s2ms_ref_{Path(rel).stem}"
        path = folder / f"{name}.py"
        # the reference's relative imports resolve against today's package
        path.write_text(code.replace("from .description import", "from sketch2minsurf.description import"))
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        mods.append(mod)
    return mods[0].generate_texts, mods[1]


if __name__ == "__main__":
    main()
