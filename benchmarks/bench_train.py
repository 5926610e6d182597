"""Training throughput of the tiny default VLM on this machine, S2MS step against plain CE step.

Builds the tiny model of ``params.yaml`` (``base_model.model``), attaches the LoRA adapter of
``train.lora``, and times optimiser micro-steps (forward, loss, backward, AdamW) on the same
batches, alternating an S2MS step (``S2MSTrainer.compute_loss`` with beta 1.6: teacher-forced
argmax, decode, parse, score) and a plain cross-entropy step (the model's own loss), so both
see the same machine load. Reports target and total tokens per second, the S2MS overhead, and
the peak resident memory of the process.

    python -m benchmarks.bench_train [--dataset data/datasets/v4 --renders data/renders] [--steps 10]

Without a dataset it draws synthetic skeletons (the training tests' generator) at 224 pixels.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

# Run from the repository root as a module (python -m benchmarks.bench_train), so that the
# tests' synthetic data (tests.training.tiny_fixtures) imports by name.
ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")


def main() -> None:
    import torch
    import yaml

    from sketch2minsurf.models.tiny import TinyModelConfig, build_tiny, processor_for
    from sketch2minsurf.models.tokenizer import train_tokenizer
    from sketch2minsurf.training.data import S2MSCollator, load_ground_truth, load_records
    from sketch2minsurf.training.params import TrainParams
    from sketch2minsurf.training.run import attach_lora
    from sketch2minsurf.training.s2ms_config import S2MSConfig
    from sketch2minsurf.training.s2ms_trainer import S2MSTrainer

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", type=Path)
    ap.add_argument("--renders", type=Path)
    ap.add_argument("--steps", type=int, default=10, help="timed steps of each kind")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    cfg = TinyModelConfig.from_dict(params["base_model"]["model"])
    tp = TrainParams.from_dict(params["train"])
    tmp = Path(tempfile.mkdtemp(prefix="bench_train_"))
    if a.dataset:
        recs = load_records(a.dataset / "train.jsonl", load_ground_truth(a.renders), limit=64)
    else:
        from tests.training.tiny_fixtures import make_tiny_dataset

        ds, renders = make_tiny_dataset(tmp, n=32)
        recs = load_records(ds / "train.jsonl", load_ground_truth(renders))
    tok = train_tokenizer([r.target for r in recs] + [recs[0].prompt], cfg.vocab_size)
    proc = processor_for(cfg, tok)
    model = attach_lora(build_tiny(cfg, tok), tp)
    model.train()
    args = S2MSConfig(output_dir=str(tmp / "out"), beta=1.6, version=tp.version, report_to="none", use_cpu=True,
                      remove_unused_columns=False)
    trainer = S2MSTrainer(model=model, args=args, processing_class=proc)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    collate = S2MSCollator(proc, tp.max_length)
    batches = [collate(recs[(i * a.batch) % len(recs):][: a.batch]) for i in range(a.steps + 1)]

    def s2ms(b):
        return trainer.compute_loss(model, dict(b))

    def plain(b):
        return model(**{k: v for k, v in b.items() if k != "s2ms_gt"}).loss

    import statistics

    per_step: dict[str, list[float]] = {"s2ms": [], "plain": []}
    for i, b in enumerate(batches):
        for kind, fn in (("s2ms", s2ms), ("plain", plain)) if i % 2 else (("plain", plain), ("s2ms", s2ms)):
            t = time.perf_counter()
            loss = fn(b)
            loss.backward()
            opt.step()
            opt.zero_grad(set_to_none=True)
            if i:  # the first batch warms up
                per_step[kind].append(time.perf_counter() - t)
    # Medians per step, scaled to all steps: the machine is shared, and a median ignores the
    # steps another process stole.
    times = {k: statistics.median(v) * len(v) for k, v in per_step.items()}
    tgt = sum(int(b["labels"][:, 1:].ne(-100).sum()) for b in batches[1:])
    tot = sum(int(b["attention_mask"].sum()) for b in batches[1:])
    out = {
        "records": len(recs), "batch": a.batch, "steps": a.steps, "threads": a.threads,
        "image_size": cfg.image_size, "n_parameters": sum(p.numel() for p in model.parameters()),
        "trainable": sum(p.numel() for p in model.parameters() if p.requires_grad),
        "target_tokens_per_s_plain": tgt / times["plain"], "target_tokens_per_s_s2ms": tgt / times["s2ms"],
        "tokens_per_s_plain": tot / times["plain"], "tokens_per_s_s2ms": tot / times["s2ms"],
        "s2ms_overhead": times["s2ms"] / times["plain"] - 1.0,
        "step_s_median": {k: statistics.median(v) for k, v in per_step.items()},
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
