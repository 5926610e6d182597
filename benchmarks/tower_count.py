"""How well the tiny model's vision tower counts nodes, alone, and whether a finer detection target counts better.

The node count is the score's factor (a wrong count scores 0), and the language model writes
about the count that the image tokens carry. This benchmark trains only the vision side, as the
vision phase of ``base_model`` pretraining does (:mod:`sketch2minsurf.training.pretrain`: the
dense loss on the image tokens, ``vision_steps`` steps of ``vision_batch_size`` pictures of the
pooled v1-v4 training sets, the augmentation, seeded), with the ``--model`` / ``--pretrain``
overrides of ``params.yaml``'s ``base_model``, then reads on every v4 test set:

- ``class``: the count class of the image tokens (:func:`~sketch2minsurf.training.pretrain.dense_counts`),
  what the language model can read;
- with ``--heatmap``: the node heatmap of :mod:`sketch2minsurf.training.heatmap` (stride 8,
  the ResNet's second stage, 28 x 28 cells at 224 pixels), trained beside the dense loss with
  weight 1 (``base_model.pretrain.heatmap_weight: 1`` does the same in pretraining); the count is
  the number of its peaks (3 x 3 local maxima) above a threshold chosen on the validation set.
  It measures what a detection target at a finer scale can count, and what it does to the
  image tokens' count.

Per set: accuracy, mean absolute error, the share within one node, and the counts written per
true count (:func:`~sketch2minsurf.evaluation.learning_check.count_table`).

    python -m benchmarks.tower_count --params params.yaml --data data --out tower.json --heatmap
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from sketch2minsurf.training.heatmap import HEAT_SIGMAS, focal_loss, heat_stage, heat_target, make_heat_head, peak_counts

THRESHOLDS = (0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6)
SETS = ("line", "overlay", "sketch", "sketch_overlay", "scan", "freehand")


def _summary(pred, truth) -> dict[str, Any]:
    from sketch2minsurf.evaluation.learning_check import count_table

    p, t = np.asarray(pred), np.asarray(truth)
    return {"acc": float((p == t).mean()), "mae": float(np.abs(p - t).mean()), "within1": float((np.abs(p - t) <= 1).mean()),
            "table": count_table([int(v) for v in p], [int(v) for v in t])}


def run(params_file: str, data: Path, model_over: dict, pretrain_over: dict, heatmap: bool, progress: bool = True) -> dict[str, Any]:
    import torch
    import yaml

    from sketch2minsurf.models.tiny import build_tiny, image_features, processor_for, token_grid, vision_modules, vision_tokens_module
    from sketch2minsurf.models.tokenizer import train_tokenizer
    from sketch2minsurf.progress import progress as progress_bar
    from sketch2minsurf.settings import overlay
    from sketch2minsurf.training.augment import DrawingAugment
    from sketch2minsurf.training.data import S2MSCollator, load_ground_truth, load_records
    from sketch2minsurf.training.pretrain import (DENSE_CHANNELS, BaseModelParams, _Batches, _cosine, _texts, dense_counts, dense_loss,
                                                  dense_targets)

    section = yaml.safe_load(Path(params_file).read_text())["base_model"]
    params = BaseModelParams.from_dict(overlay(section, {"model": model_over, "pretrain": pretrain_over}))
    p, cfg = params.pretrain, params.model
    torch.set_num_threads(p.num_threads)
    torch.manual_seed(p.seed)
    rng = np.random.default_rng(p.seed)
    gt = load_ground_truth(data / "renders")
    records = [r for v in ("v1", "v2", "v3", "v4") for r in load_records(data / f"datasets/{v}/train.jsonl", gt, images_root=data / "renders")]
    if not records:
        raise SystemExit(f"{data}/datasets: no training records; run dvc repro dataset first")
    tok = train_tokenizer(_texts(records), cfg.vocab_size)
    model = build_tiny(cfg, tok, seed=p.seed)
    processor = processor_for(cfg, tok)
    augment = DrawingAugment(p.augment, p.seed + 1) if p.augment > 0 else None
    collate = S2MSCollator(processor, p.max_length, cache=True, image_size=cfg.image_size, augment=augment)
    plain = S2MSCollator(processor, p.max_length, image_size=cfg.image_size)
    grid = token_grid(cfg)
    head = torch.nn.Linear(cfg.hidden_size, DENSE_CHANNELS)
    captured: list = []
    module, rows = vision_tokens_module(model)
    module.register_forward_hook(lambda m, i, o: captured.append(rows(o)))
    extra: list = []
    heat_head = None
    if heatmap:
        stage, channels, heat_grid = heat_stage(model, cfg)
        stage.register_forward_hook(lambda m, i, o: extra.append(o))
        heat_head = make_heat_head(channels)
    trained = [x for m in vision_modules(model) for x in m.parameters()] + list(head.parameters())
    if heat_head is not None:
        trained += list(heat_head.parameters())
    opt = torch.optim.AdamW(trained, lr=p.learning_rate, weight_decay=p.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _cosine(s, p.warmup_steps, p.vision_steps))
    batches = _Batches(len(records), rng)
    model.train()
    t0 = time.time()
    log = []
    for step in progress_bar(range(p.vision_steps), desc="tower", unit="step", disable=not progress):
        idx = batches.take(min(p.vision_batch_size, len(records)))
        pixels = [collate.encode(records[i])["extra"] for i in idx]
        captured.clear()
        extra.clear()
        image_features(model, {k: torch.cat([px[k] for px in pixels]) for k in pixels[0]})
        target = torch.cat([torch.from_numpy(dense_targets(records[i].gt, grid)) for i in idx for _ in records[i].images])
        loss, parts = dense_loss(head(captured[0]), target, p.count_class_weight, p.presence_weight)
        if heat_head is not None:
            heat = torch.cat([torch.from_numpy(heat_target(records[i].gt, heat_grid, HEAT_SIGMAS[cfg.heat_stride]))[None] for i in idx for _ in records[i].images])
            hl = focal_loss(heat_head(extra[0])[:, 0], heat)
            loss = loss + hl
            parts["heatmap"] = float(hl.detach())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trained, 1.0)
        opt.step()
        sched.step()
        if step % p.log_every == 0 or step == p.vision_steps - 1:
            log.append({"step": step, **parts, "seconds": round(time.time() - t0, 1)})
    seconds = time.time() - t0
    model.eval()
    read: dict[str, dict[str, list]] = {}
    with torch.no_grad():
        for name in ("val",) + SETS:
            path = data / "datasets/v4" / ("val.jsonl" if name == "val" else f"test_{name}.jsonl")
            recs = load_records(path, gt, images_root=data / "renders")
            out: dict[str, list] = {"truth": [], "class": []}
            for i in range(0, len(recs), 20):
                chunk = recs[i:i + 20]
                pixels = [plain.encode(r)["extra"] for r in chunk]
                captured.clear()
                extra.clear()
                image_features(model, {k: torch.cat([px[k] for px in pixels]) for k in pixels[0]})
                out["truth"] += [r.gt.n_nodes for r in chunk]
                out["class"] += dense_counts(head(captured[0]), grid * grid)[0].tolist()
                if heat_head is not None:
                    for th, counts in peak_counts(torch.sigmoid(heat_head(extra[0])), THRESHOLDS).items():
                        out.setdefault(f"peaks@{th:g}", []).extend(counts)
            read[name] = out
            if progress:
                print(f"tower_count: read {name} ({len(recs)} pictures)", flush=True)
    result: dict[str, Any] = {"model": model_over, "pretrain": pretrain_over, "heatmap": heatmap, "train_seconds": round(seconds, 1),
                              "log": log[-3:], "sets": {}}
    if heat_head is not None:
        val = read["val"]
        best = max(THRESHOLDS, key=lambda th: (np.asarray(val[f"peaks@{th:g}"]) == np.asarray(val["truth"])).mean())
        result["threshold_chosen_on_val"] = best
    for name in SETS:
        entry = {"class": _summary(read[name]["class"], read[name]["truth"])}
        if heat_head is not None:
            entry["peaks"] = _summary(read[name][f"peaks@{best:g}"], read[name]["truth"])
        result["sets"][name] = entry
    return result


def main(argv: list[str] | None = None) -> int:
    from sketch2minsurf.io import atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", default="params.yaml", help="params file whose base_model section is the starting point")
    ap.add_argument("--data", default="data", help="a default run's data folder (renders, datasets)")
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--model", default="{}", help="JSON overrides of base_model.model, e.g. '{\"conv_widths\": [32, 48, 96, 192]}'")
    ap.add_argument("--pretrain", default="{}", help="JSON overrides of base_model.pretrain, e.g. '{\"vision_batch_size\": 32}'")
    ap.add_argument("--heatmap", action="store_true", help="also train and read the stride-8 node heatmap")
    a = ap.parse_args(argv)
    overrides = {}
    for flag in ("model", "pretrain"):
        try:
            overrides[flag] = json.loads(getattr(a, flag))
        except json.JSONDecodeError as e:
            raise SystemExit(f"--{flag} {getattr(a, flag)!r}: not JSON ({e.msg}); give an object, e.g. '{{\"vision_steps\": 100}}'")
        if not isinstance(overrides[flag], dict):
            raise SystemExit(f"--{flag} {getattr(a, flag)!r}: give a JSON object of base_model.{flag} keys")
    result = run(a.params, Path(a.data), overrides["model"], overrides["pretrain"], a.heatmap)
    atomic_write_text(a.out, json.dumps(result, indent=1) + "\n")
    for name, entry in result["sets"].items():
        line = f"{name:15s} class {entry['class']['acc']:.2f} (within 1: {entry['class']['within1']:.2f})"
        if "peaks" in entry:
            line += f"   peaks {entry['peaks']['acc']:.2f} (within 1: {entry['peaks']['within1']:.2f})"
        print(line)
    print(f"wrote {a.out}; training {result['train_seconds']} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
