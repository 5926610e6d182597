"""Score against LoRA steps on one dataset version: what a row's CPU step count buys.

For each recipe (a ``train_rows`` key: its ``train`` + ``train_rows.<key>`` settings, e.g. v4_2,
two-stage with betas 0.5 then 1.6, and v3_2, single-stage plain cross-entropy) and each total
step count, one LoRA training from the base model (:func:`sketch2minsurf.training.run.run_training`;
a two-stage recipe splits the steps half and half), then generation and scoring of the test sets
and the held-out ones as the rows do (:mod:`sketch2minsurf.evaluation`: constrained by the
description grammar, the row's temperature and top-p, ``evaluate`` settings of the params file).
Step 0 is the base model without an adapter; every point is compared with it image by image.

Per point the JSON holds the mean score over the test sets with the project's bootstrap interval
over images (:func:`sketch2minsurf.intervals.mean_interval`), node-count accuracy, parse rate,
the held-out sets' score and count accuracy, the share of predictions (test set x image) whose
text, and whose node count, differs from the base model's, the paired difference of score against step 0 with its
interval, the training's final loss and its wall and CPU seconds (whole training, and per step).
Everything runs in one process (imports and model loads once); the JSON is rewritten
atomically after every point and a rerun with the same ``--out`` skips the points it holds.

    python -m benchmarks.lora_curve --params params.yaml --base-model data/models/tiny \
        --dataset data/datasets/v4 --renders data/renders --out benchmarks/lora_curve.json \
        --recipes v4_2 v3_2 --steps 6 12 24 48 --images 100 --repeat-seed 1 --repeat-steps 6 48

MLflow tracking goes to a sqlite store in ``--work`` (a temporary folder by default), never to
the project's ``mlruns/``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping, Sequence

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")

BASE = "base"  # the recipe name of step 0 (the base model, no adapter)


def _say(msg: str) -> None:
    print(f"lora_curve: {msg}", flush=True)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", type=Path, default=Path("params.yaml"), help="params file (train, train_rows, rows, evaluate)")
    ap.add_argument("--base-model", type=Path, required=True, help="base model folder (data/models/tiny)")
    ap.add_argument("--dataset", type=Path, required=True, help="dataset folder of the recipes' version (data/datasets/v4)")
    ap.add_argument("--renders", type=Path, required=True, help="renders folder (ground truth, images)")
    ap.add_argument("--out", type=Path, required=True, help="result JSON (rewritten after every point; reused on a rerun)")
    ap.add_argument("--recipes", nargs="+", default=["v4_2", "v3_2"], help="train_rows keys whose recipe is trained")
    ap.add_argument("--steps", nargs="+", type=int, default=[6, 12, 24, 48], help="total LoRA steps per training (step 0 always runs)")
    ap.add_argument("--images", type=int, default=None, help="first N images of every test set (default: evaluate.max_images; 0: all)")
    ap.add_argument("--seed", type=int, default=None, help="training seed of the curve (default: the train section's)")
    ap.add_argument("--repeat-seed", type=int, default=None, help="a second training seed, trained at --repeat-steps")
    ap.add_argument("--repeat-steps", nargs="*", type=int, default=[], help="step counts of the second seed's trainings")
    ap.add_argument("--learning-rate", type=float, default=None,
                    help="replace train.learning_rate (default: the row's); a probe of what the steps would need")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads, training and generation")
    ap.add_argument("--work", type=Path, default=None, help="folder for adapters and the MLflow store (default: a temporary one, removed)")
    a = ap.parse_args(argv)
    return a


def check_args(a: argparse.Namespace, train_rows: Mapping[str, Any], evaluate: Mapping[str, Any]) -> None:
    """One-line ``ValueError`` for settings that cannot make a curve; runs before any model loads."""
    from sketch2minsurf.training.params import stage_names

    if a.threads < 1:
        raise ValueError(f"--threads {a.threads}: give 1 or more")
    if a.learning_rate is not None and not a.learning_rate > 0:
        raise ValueError(f"--learning-rate {a.learning_rate}: give a positive rate, e.g. 5e-4")
    if a.images is not None and a.images < 0:
        raise ValueError(f"--images {a.images}: give 0 (all) or a positive count")
    bad = [s for s in [*a.steps, *a.repeat_steps] if s < 1]
    if bad:
        raise ValueError(f"--steps/--repeat-steps {bad}: step counts must be >= 1 (step 0, the base model, always runs)")
    if len(set(a.steps)) != len(a.steps):
        raise ValueError(f"--steps {a.steps}: a step count is given twice")
    if a.repeat_steps and a.repeat_seed is None:
        raise ValueError("--repeat-steps needs --repeat-seed (the second training seed)")
    missing = [r for r in a.recipes if r not in (train_rows or {})]
    if missing:
        raise ValueError(f"--recipes {', '.join(missing)}: not in train_rows of {a.params}; known: {', '.join(sorted(train_rows or {}))}")
    if len(set(a.recipes)) != len(a.recipes) or BASE in a.recipes:
        raise ValueError(f"--recipes {a.recipes}: name each train_rows key once")
    versions = {r: train_rows[r].get("version") for r in a.recipes}
    if len(set(versions.values())) != 1:
        raise ValueError(f"--recipes {versions}: all must train on one dataset version, the base model's comparison")
    for r in a.recipes:
        stages = stage_names(train_rows[r].get("recipe", "two_stage"))
        if len(stages) > 1:
            odd = [s for s in [*a.steps, *a.repeat_steps] if s % len(stages)]
            if odd:
                raise ValueError(f"--steps {odd}: recipe {r} has {len(stages)} stages and splits the steps evenly; "
                                 f"give multiples of {len(stages)}")
    if not (evaluate or {}).get("test_sets", True):
        raise ValueError(f"{a.params}: evaluate.test_sets is empty")


def recipe_params(data: Mapping[str, Any], recipe: str, steps: int, seed: int, threads: int, work: Path,
                  learning_rate: float | None = None):
    """The row's TrainParams with its stages' steps set to ``steps`` in all (split evenly), one
    seed, and tracking in the work folder's own store."""
    from sketch2minsurf.training.params import StageParams, TrackingParams
    from tasks.train import row_params

    p = row_params(data["train"], data["train_rows"], recipe)
    stages = p.stages()
    each = steps // len(stages)
    p = replace(p, **{name: StageParams(st.beta, each) for name, st in stages})
    if learning_rate is not None:
        p = replace(p, learning_rate=learning_rate)
    return replace(p, seed=seed, seeds=None, num_threads=threads,
                   tracking=TrackingParams(uri=f"sqlite:///{(work / 'mlflow.db').resolve()}",
                                           artifacts=str((work / "mlartifacts").resolve()), experiment="lora-curve"))


def sampling(data: Mapping[str, Any], recipe: str) -> tuple[float, float]:
    """(temperature, top_p) of the table row that evaluates the training ``recipe``."""
    from sketch2minsurf.evaluation.params import load_row

    rows = data.get("rows") or {}
    for key, r in rows.items():
        if isinstance(r, Mapping) and r.get("training") == recipe:
            row = load_row(rows, key)
            return float(row.temperature), float(row.top_p)
    raise ValueError(f"no rows entry evaluates training {recipe}; its sampling (temperature, top-p) is unknown")


class Evaluator:
    """The rows' generation and scoring on fixed test records, one model at a time."""

    def __init__(self, data: Mapping[str, Any], dataset: Path, renders: Path, images: int | None, version: str, threads: int):
        import torch

        from sketch2minsurf.evaluation.evaluate import test_records
        from sketch2minsurf.evaluation.params import EvaluateParams
        from sketch2minsurf.training.data import load_ground_truth

        self.params = EvaluateParams.from_dict(data["evaluate"])
        self.version = version
        limit = self.params.max_images if images is None else (images or None)
        self.sets = test_records(dataset, load_ground_truth(renders), (*self.params.test_sets, *self.params.held_out),
                                 limit, renders)
        counts = {k: len(v) for k, v in self.sets.items()}
        if len(set(counts.values())) != 1 or (limit and min(counts.values()) < limit):
            raise ValueError(f"{dataset}: test sets hold {counts} records; --images {limit} needs that many in each")
        self.n = next(iter(counts.values()))
        torch.set_num_threads(threads)
        self.grammar = None

    def run(self, net, proc, temperature: float, top_p: float, label: str) -> list[dict[str, Any]]:
        from sketch2minsurf.description import parse
        from sketch2minsurf.evaluation.evaluate import score_predictions
        from sketch2minsurf.evaluation.generate import generate_texts, token_grammar

        p = self.params
        if p.constrained and self.grammar is None:
            self.grammar = token_grammar(proc, self.version, p.grammar)
        lines: list[dict[str, Any]] = []
        for k, (name, recs) in enumerate(self.sets.items()):
            texts = generate_texts(net, proc, recs, batch_size=p.batch_size, max_new_tokens=p.max_new_tokens,
                                   temperature=temperature, top_p=top_p, samples=p.samples, seed=p.seed + k,
                                   progress=False, desc=f"{label} {name}", grammar=self.grammar)
            lines += score_predictions(label, name, recs, [[(t, parse(t, self.version)) for t in ts] for ts in texts])
        return lines


def summary(lines: Sequence[Mapping[str, Any]], params, base: Mapping[str, Any] | None) -> dict[str, Any]:
    """One point's numbers (module docstring); ``base`` is step 0's point (None for step 0)."""
    from sketch2minsurf.evaluation.evaluate import per_image, summarise
    from sketch2minsurf.intervals import mean_interval, paired_interval

    m = summarise(lines, params.test_sets, params.samples, params.held_out)
    o = m["overall"]
    by_image = per_image(lines, params.test_sets)
    ci = mean_interval(list(by_image.values()), params.bootstrap)
    key = lambda ln: f"{ln['test_set']}/{ln['id']}/{ln['sample']}"  # noqa: E731
    texts = {key(ln): hashlib.sha1((ln["text"] or "").encode()).hexdigest()[:12] for ln in lines}
    # Sampled texts change at the first token whose distribution moved at all; the node count
    # changes only where the adapter moved the answer's structure.
    counts = {key(ln): len(ln["skeleton"]["nodes"]) if ln["skeleton"] else None for ln in lines}
    out = {
        "score": o["score"], "score_ci": [ci.low, ci.high], "node_num_acc": o["node_num_acc"],
        "topology_similarity": o["topology_similarity"], "parse_rate": 1.0 - o["parse_failure_rate"],
        "test_sets": {k: {"score": v["score"], "node_num_acc": v["node_num_acc"]} for k, v in m["test_sets"].items()},
        "held_out": {k: {"score": m["test_sets"][k]["score"], "node_num_acc": m["test_sets"][k]["node_num_acc"]}
                     for k in params.held_out},
        "image_scores": by_image, "text_hashes": texts, "node_counts": counts,
    }
    if base is not None:
        mine = [k for k, v in texts.items() if k.split("/")[0] in params.test_sets]
        out["changed_share"] = sum(texts[k] != base["text_hashes"].get(k) for k in mine) / len(mine)
        out["count_changed_share"] = sum(counts[k] != base["node_counts"].get(k) for k in mine) / len(mine)
        held = [k for k in texts if k.split("/")[0] in params.held_out]
        out["changed_share_held_out"] = (sum(texts[k] != base["text_hashes"].get(k) for k in held) / len(held)) if held else None
        ids = [i for i in by_image if i in base["image_scores"]]
        d = paired_interval([by_image[i] for i in ids], [base["image_scores"][i] for i in ids], params.bootstrap)
        out["diff_vs_base"] = {"mean": d.mean, "low": d.low, "high": d.high, "n": d.n}
    return out


def _write(path: Path, doc: Mapping[str, Any]) -> None:
    from sketch2minsurf.io import atomic_write_text

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")


def table(doc: Mapping[str, Any]) -> str:
    """The points as a Markdown table, in recipe then step order."""
    head = ("| recipe | steps | seed | score [95 % CI] | vs step 0 [95 % CI] | text changed | count changed | count acc | parse | held-out score |"
            " train s (wall / CPU) | CPU s / step | eval CPU s |")
    rows = [head, "|" + "---|" * 13]
    order = {r: i for i, r in enumerate([BASE, *doc["settings"]["recipes"]])}
    for p in sorted(doc["points"], key=lambda p: (order.get(p["recipe"], 99), p["steps"], p["seed"] or 0)):
        d, tr = p.get("diff_vs_base"), p.get("train")
        held = ", ".join(f"{v['score']:.3f}" for v in p["held_out"].values()) or "-"
        vs = "-" if d is None else f"{d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]"
        changed = "- | -" if d is None else f"{p['changed_share']:.0%} | {p['count_changed_share']:.0%}"
        cost = "-" if tr is None else f"{tr['wall_s']:.0f} / {tr['cpu_s']:.0f}"
        per_step = "-" if tr is None else f"{tr['cpu_s_per_step']:.2f}"
        seed = "-" if p["seed"] is None else p["seed"]
        rows.append(f"| {p['recipe']} | {p['steps']} | {seed} | {p['score']:.3f} [{p['score_ci'][0]:.3f}, {p['score_ci'][1]:.3f}] "
                    f"| {vs} | {changed} | {p['node_num_acc']:.3f} | {p['parse_rate']:.2f} | {held} | {cost} | {per_step} "
                    f"| {p['eval']['cpu_s']:.0f} |")
    return "\n".join(rows)


def cost_fit(doc: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """Per recipe, least squares of a training's wall and CPU seconds against its steps:
    ``{recipe: {"cpu_s_fixed", "cpu_s_per_step", "wall_s_fixed", "wall_s_per_step", "points"}}``.
    The slope is what one more step costs, the intercept what every training costs once
    (records, model and adapter loads, the MLflow runs), which a per-step mean of a short
    training mixes in."""
    import numpy as np

    out = {}
    for recipe in doc["settings"]["recipes"]:
        pts = [p for p in doc["points"] if p["recipe"] == recipe and p.get("train")]
        if len({p["steps"] for p in pts}) < 2:
            continue
        x = np.array([p["steps"] for p in pts], dtype=float)
        fit = {"points": len(pts)}
        for k in ("cpu_s", "wall_s"):
            slope, icept = np.polyfit(x, np.array([p["train"][k] for p in pts]), 1)
            fit.update({f"{k}_fixed": float(icept), f"{k}_per_step": float(slope)})
        out[recipe] = fit
    return out


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(argv)
    try:
        from sketch2minsurf.settings import read_params

        data = read_params(a.params, "train", "train_rows", "rows", "evaluate")
        check_args(a, data["train_rows"], data["evaluate"])
        for p, what in ((a.base_model, "base model"), (a.dataset, "dataset"), (a.renders, "renders")):
            if not p.is_dir():
                raise ValueError(f"{p}: no such folder (the {what})")
        if not (a.dataset / "train.jsonl").is_file():
            raise ValueError(f"{a.dataset}: no train.jsonl; give a dataset folder (data/datasets/v4)")
        return run(a, data)
    except ValueError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2


def run(a: argparse.Namespace, data: Mapping[str, Any]) -> int:
    t_start, c_start = time.time(), time.process_time()
    version = data["train_rows"][a.recipes[0]]["version"]
    seed = a.seed if a.seed is not None else int(data["train"].get("seed", 0))
    settings = {"params": str(a.params), "base_model": str(a.base_model), "dataset": str(a.dataset),
                "renders": str(a.renders), "recipes": list(a.recipes), "version": version, "threads": a.threads,
                "images_arg": a.images, "learning_rate_arg": a.learning_rate}
    doc: dict[str, Any] = {"settings": settings, "points": []}
    if a.out.is_file():
        old = json.loads(a.out.read_text())
        keep = {k: old.get("settings", {}).get(k) for k in ("base_model", "dataset", "renders", "version", "images_arg", "learning_rate_arg")}
        if keep != {k: settings[k] for k in keep}:
            raise ValueError(f"{a.out}: holds a curve of other settings ({keep}); give another --out or remove it")
        doc["points"] = old.get("points", [])
        doc["settings"]["recipes"] = list(dict.fromkeys([*old["settings"].get("recipes", []), *a.recipes]))
    done = {(p["recipe"], p["steps"], p["seed"]) for p in doc["points"]}
    work = a.work or Path(tempfile.mkdtemp(prefix="lora_curve_"))
    work.mkdir(parents=True, exist_ok=True)

    _say(f"loading the test sets of {a.dataset} (version {version})")
    import torch

    from sketch2minsurf.models.load import load_model
    from sketch2minsurf.training.run import run_training

    ev = Evaluator(data, a.dataset, a.renders, a.images, version, a.threads)
    settings.update(images=ev.n, test_sets=list(ev.params.test_sets), held_out=list(ev.params.held_out),
                    samples=ev.params.samples, constrained=ev.params.constrained, bootstrap=ev.params.bootstrap.__dict__,
                    train_seed=seed, repeat_seed=a.repeat_seed)
    samp = {r: sampling(data, r) for r in a.recipes}
    if len(set(samp.values())) != 1:
        raise ValueError(f"the recipes' rows sample differently {samp}; step 0 needs one temperature and top-p")
    temperature, top_p = next(iter(samp.values()))
    settings.update(temperature=temperature, top_p=top_p)

    def evaluate(net, proc, label: str) -> tuple[list, dict[str, float]]:
        t, c = time.time(), time.process_time()
        lines = ev.run(net, proc, temperature, top_p, label)
        return lines, {"wall_s": time.time() - t, "cpu_s": time.process_time() - c}

    def record(point: dict[str, Any]) -> None:
        doc["points"] = [p for p in doc["points"] if (p["recipe"], p["steps"], p["seed"]) != (point["recipe"], point["steps"], point["seed"])]
        doc["points"].append(point)
        _write(a.out, doc)

    base = next((p for p in doc["points"] if p["recipe"] == BASE), None)
    if base is None:
        _say(f"step 0: the base model on {len(ev.sets)} test sets x {ev.n} images")
        net, proc = load_model(a.base_model)
        lines, cost = evaluate(net, proc, "base")
        del net
        base = {"recipe": BASE, "steps": 0, "seed": None, "eval": cost, **summary(lines, ev.params, None)}
        record(base)
        _say(f"step 0: score {base['score']:.3f}, count acc {base['node_num_acc']:.3f} ({cost['cpu_s']:.0f} CPU s)")

    # By step count, the second seed beside the first: a run stopped early keeps the short points.
    plan = sorted([(r, s, seed) for s in a.steps for r in a.recipes]
                  + [(r, s, a.repeat_seed) for s in a.repeat_steps for r in a.recipes],
                  key=lambda t: (t[1], t[2] != seed, a.recipes.index(t[0])))
    todo = [t for t in plan if t not in done]
    _say(f"{len(plan) - len(todo)} of {len(plan)} trained points already in {a.out}; {len(todo)} to run, work folder {work}")
    for i, (recipe, steps, s) in enumerate(todo, 1):
        params = recipe_params(data, recipe, steps, s, a.threads, work, a.learning_rate)
        folder = work / recipe / f"steps{steps}" / f"seed{s}"
        if folder.exists():  # a half-done training would resume and misstate its time
            shutil.rmtree(folder)
        _say(f"[{i}/{len(todo)}] training {recipe} ({params.recipe}, "
             + ", ".join(f"{n} beta {st.beta} x {st.steps}" for n, st in params.stages()) + f", lr {params.learning_rate:g}, seed {s})")
        t, c = time.time(), time.process_time()
        info = run_training(params, base_model=a.base_model, dataset_dir=a.dataset, renders_dir=a.renders,
                            out_dir=folder, lock_path=None, row=recipe, title=f"{recipe} {steps} steps seed {s}")
        train = {"wall_s": time.time() - t, "cpu_s": time.process_time() - c}
        train.update(wall_s_per_step=train["wall_s"] / steps, cpu_s_per_step=train["cpu_s"] / steps,
                     final_loss={n: st["train_loss"] for n, st in info["stages"].items()},
                     stages={n: {"beta": st["beta"], "steps": st["global_step"]} for n, st in info["stages"].items()})
        torch.set_num_threads(a.threads)  # the training set its own count
        _say(f"[{i}/{len(todo)}] evaluating {recipe} {steps} steps seed {s} (trained in {train['wall_s']:.0f} s wall, "
             f"{train['cpu_s']:.0f} s CPU)")
        net, proc = load_model(a.base_model, folder / info["adapter"])
        lines, cost = evaluate(net, proc, f"{recipe}@{steps}")
        del net
        point = {"recipe": recipe, "steps": steps, "seed": s, "train": train, "eval": cost, **summary(lines, ev.params, base)}
        record(point)
        d = point["diff_vs_base"]
        _say(f"[{i}/{len(todo)}] {recipe} {steps} steps seed {s}: score {point['score']:.3f} "
             f"(vs step 0 {d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]), {point['changed_share']:.0%} of texts and "
             f"{point['count_changed_share']:.0%} of node counts changed, "
             f"count acc {point['node_num_acc']:.3f}")
    doc["cost_fit"] = cost_fit(doc)
    doc["settings"]["total_wall_s_this_run"] = time.time() - t_start
    doc["settings"]["total_cpu_s_this_run"] = time.process_time() - c_start
    _write(a.out, doc)
    if a.work is None:
        shutil.rmtree(work, ignore_errors=True)
    print(table(doc), flush=True)
    for recipe, f in doc["cost_fit"].items():
        print(f"training cost of {recipe} ({f['points']} trainings): {f['cpu_s_fixed']:.1f} + {f['cpu_s_per_step']:.3f} x steps "
              f"CPU s, {f['wall_s_fixed']:.1f} + {f['wall_s_per_step']:.3f} x steps wall s", flush=True)
    _say(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
