"""Scoring a table row, or a baseline, on the five test sets of its dataset version.

:func:`evaluate_row` is the ``evaluate@<row>`` stage: the row's trained model (base model plus
merged LoRA adapter, from the training folder's ``train.json``) generates ``samples``
descriptions per test image with the row's temperature and top-p; :func:`evaluate_baseline` is
``baseline@<key>``: a method that learns nothing predicts a skeleton per image. Both then go the
same way (docs/evaluation-contract.md):

1. every prediction is parsed in the version's frame (:func:`sketch2minsurf.description.parse`)
   and scored against the camera-frame ground truth of the renders index
   (:func:`sketch2minsurf.scoring.score_sample` moves the truth into the prediction's frame);
2. ``predictions.jsonl`` gets one line per (test set, image, sample); ``metrics.json`` the mean
   of every metric per test set and overall (the mean of the set means; held-out sets,
   ``evaluate.held_out``, are scored per set but left out of the overall), the parse-failure rate
   (share of predictions with no valid skeleton), ``score_std`` (spread of the set means) and,
   with several samples, ``score_sample_std`` (mean over images of the spread over samples);
3. one MLflow run per row with the contract's tags, params and metrics replaces the row's
   earlier runs (:mod:`.tracking`), and ``run.json`` records its id.

A row whose training ran several seeds (``train.seeds``; :func:`sketch2minsurf.training.run.run_seeds`)
is evaluated with every seed's adapter on the same images and sampling seeds.
``predictions.jsonl`` and the per-test-set numbers stay the first seed's (what the surfaces,
the studio and the learning check read); ``seed_predictions.jsonl`` holds the other seeds' lines (each with its ``seed``), ``metrics.json`` the overall numbers of each seed
(``seeds``) and their mean and spread (``score_seed_mean``, ``_min``, ``_max``, ``_std``).
Every row, baselines too, gets the ``evaluate.bootstrap`` interval of its score over the images
(``score_ci_low``, ``score_ci_high``; for several seeds also that of the seed mean,
``score_seed_ci_low``, ``_high``) and ``image_scores.json``: each image's metrics per seed and
test set, what the paired comparisons of the claims resample (:mod:`sketch2minsurf.report.claims`).

The work is split into parts, one seed's model on one test set (the classical baseline: 25
drawings of a test set), computed by ``evaluate.workers`` worker processes of
``evaluate.num_threads`` threads each (:func:`run_in_workers`); the files are byte-identical
to those of one process (``workers: 1``, which generates here). This process meanwhile opens
the MLflow store, and logs the run once the parts are back.

Files are written atomically; a stage killed half-way leaves the previous outputs whole.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from sketch2minsurf.description import ParseResult, get_version, parse
from sketch2minsurf.io import atomic_write_text
from sketch2minsurf.metrics import METRIC_KEYS
from sketch2minsurf.scoring import score_sample

from sketch2minsurf.workers import run_in_workers

from .params import BaselineParams, EvaluateParams, RowParams

#: What the workers' fork server imports once for generation.
TORCH_MODULES = ("torch", "transformers", "peft")

__all__ = ["evaluate_row", "evaluate_baseline", "test_records", "score_predictions", "summarise", "write_results",
           "classical_predictor", "prior_predictor"]

PREDICTIONS, METRICS, RUN = "predictions.jsonl", "metrics.json", "run.json"
IMAGE_SCORES, SEED_PREDICTIONS = "image_scores.json", "seed_predictions.jsonl"
#: The overall numbers metrics.json keeps per seed (``seeds.<seed>``), logged as ``seed<seed>.<name>``.
SEED_KEYS = ("score", "node_num_acc", "topology_similarity", "parse_failure_rate")


# ------------------------------------------------------------------------------ inputs
def test_records(dataset_dir: str | Path, gt: Mapping[str, Any], test_sets: Sequence[str],
                 max_images: int | None, images_root: str | Path | None = None) -> dict[str, list]:
    """``{test set: records}``: the first ``max_images`` records of each ``test_<set>.jsonl``
    (images inside ``images_root``, the renders folder, when given)."""
    from sketch2minsurf.training.data import load_records

    ds = Path(dataset_dir)
    out = {}
    for name in test_sets:
        path = ds / f"test_{name}.jsonl"
        if not path.is_file():
            have = sorted(p.stem[5:] for p in ds.glob("test_*.jsonl"))
            raise ValueError(f"{path}: missing; evaluate.test_sets names {name!r} but {ds} has test sets "
                             f"{', '.join(have) or '(none)'} (build it with dvc repro dataset@vN)")
        out[name] = load_records(path, dict(gt), limit=max_images, images_root=images_root)
        if not out[name]:
            raise ValueError(f"{path}: no records; rebuild the dataset")
    return out


def _check_dataset(dataset_dir: str | Path, version: str) -> dict[str, Any]:
    """The dataset's card (when there is one), refusing a dataset of another version."""
    card_path = Path(dataset_dir) / "card.json"
    if not card_path.is_file():
        return {}
    card = json.loads(card_path.read_text(encoding="utf-8"))
    if card.get("version", version) != version:
        raise ValueError(f"{dataset_dir} is dataset version {card['version']} but the row is {version}; "
                         f"pass --dataset data/datasets/{version}")
    return card


# ----------------------------------------------------------------------------- scoring
def score_predictions(row: str, test_set: str, records: Sequence, results: Sequence[Sequence[tuple[str | None, ParseResult]]]
                      ) -> list[dict[str, Any]]:
    """Prediction lines of one test set: ``results[i]`` holds ``(text, parsed)`` per sample of ``records[i]``."""
    lines = []
    for rec, per_sample in zip(records, results, strict=True):
        for k, (text, pr) in enumerate(per_sample):
            metrics = score_sample(pr, rec.gt).metrics
            lines.append({
                "row": row, "test_set": test_set, "id": rec.id, "sample": k, "text": text,
                "status": pr.status, "reason": pr.reason, "frame": pr.frame,
                "skeleton": pr.skeleton.to_dict() if pr.ok and pr.skeleton is not None else None,
                "metrics": {m: float(metrics[m]) for m in METRIC_KEYS},
            })
    return lines


def summarise(lines: Sequence[Mapping[str, Any]], test_sets: Sequence[str], samples: int,
              held_out: Sequence[str] = ()) -> dict[str, Any]:
    """``metrics.json``: per test set means and counts, overall means of the set means, the spreads.
    The ``held_out`` sets get their means and counts too but stay out of the overall ones."""
    per_set: dict[str, Any] = {}
    for name in (*test_sets, *held_out):
        mine = [ln for ln in lines if ln["test_set"] == name]
        if not mine:
            raise ValueError(f"no predictions for test set {name!r}")
        entry = {m: float(np.mean([ln["metrics"][m] for ln in mine])) for m in METRIC_KEYS}
        entry["parse_failure_rate"] = float(np.mean([ln["status"] != "ok" for ln in mine]))
        entry["count"] = len({ln["id"] for ln in mine})
        per_set[name] = entry
    keys = (*METRIC_KEYS, "parse_failure_rate")
    overall = {k: float(np.mean([per_set[s][k] for s in test_sets])) for k in keys}
    overall["score_std"] = float(np.std([per_set[s]["score"] for s in test_sets]))
    if samples > 1:
        by_image: dict[tuple[str, str], list[float]] = {}
        for ln in lines:
            if ln["test_set"] in test_sets:
                by_image.setdefault((ln["test_set"], ln["id"]), []).append(ln["metrics"]["score"])
        overall["score_sample_std"] = float(np.mean([np.std(v) for v in by_image.values()]))
    return {"overall": overall, "test_sets": per_set}


def per_image(lines: Sequence[Mapping[str, Any]], test_sets: Sequence[str], metric: str = "score") -> dict[str, float]:
    """``{image id: mean of metric}`` over the image's lines in ``test_sets`` (its test sets and
    samples), ids in order of appearance: the unit the intervals resample."""
    acc: dict[str, list[float]] = {}
    wanted = set(test_sets)
    for ln in lines:
        if ln["test_set"] in wanted:
            acc.setdefault(str(ln["id"]), []).append(float(ln["metrics"][metric]))
    return {k: float(np.mean(v)) for k, v in acc.items()}


def image_scores(key: str, runs: Sequence[tuple[int | None, Sequence[Mapping[str, Any]]]], test_sets: Sequence[str],
                 held_out: Sequence[str] = ()) -> dict[str, Any]:
    """``image_scores.json``: per run (a training seed; ``None`` for a baseline) and test set the
    image ids and each metric per image (mean over samples), rounded to 6 decimals."""
    out_runs = []
    for seed, lines in runs:
        sets: dict[str, Any] = {}
        for name in (*test_sets, *held_out):
            mine = [ln for ln in lines if ln["test_set"] == name]
            ids = list(dict.fromkeys(str(ln["id"]) for ln in mine))
            entry: dict[str, Any] = {"ids": ids}
            for m in METRIC_KEYS:
                by_id = per_image(mine, [name], m)
                entry[m] = [round(by_id[i], 6) for i in ids]
            sets[name] = entry
        out_runs.append({"seed": seed, "test_sets": sets})
    return {"row": key, "metrics": list(METRIC_KEYS), "test_sets": list(test_sets), "held_out": list(held_out),
            "runs": out_runs}


def add_intervals(metrics: dict[str, Any], runs: Sequence[tuple[int | None, Sequence[Mapping[str, Any]]]] | None,
                  lines: Sequence[Mapping[str, Any]], params: EvaluateParams) -> dict[str, Any]:
    """``metrics`` (of the first seed's ``lines``) with the score's interval over images and, for
    a trained row, the seeds' numbers (module docstring)."""
    from sketch2minsurf.intervals import mean_interval

    overall = metrics["overall"]
    ci = mean_interval(list(per_image(lines, params.test_sets).values()), params.bootstrap)
    overall["score_ci_low"], overall["score_ci_high"] = ci.low, ci.high
    if runs is None:
        return metrics
    overall["seeds"] = len(runs)
    if len(runs) < 2:
        return metrics
    per_seed = {}
    for seed, seed_lines in runs:
        o = summarise(seed_lines, params.test_sets, params.samples, params.held_out)["overall"]
        per_seed[str(seed)] = {k: o[k] for k in SEED_KEYS}
    scores = np.array([v["score"] for v in per_seed.values()])
    overall.update(score_seed_mean=float(scores.mean()), score_seed_min=float(scores.min()),
                   score_seed_max=float(scores.max()), score_seed_std=float(scores.std(ddof=1)))
    by_seed = [per_image(seed_lines, params.test_sets) for _, seed_lines in runs]
    ids = [i for i in by_seed[0] if all(i in b for b in by_seed)]
    ci = mean_interval([float(np.mean([b[i] for b in by_seed])) for i in ids], params.bootstrap)
    overall["score_seed_ci_low"], overall["score_seed_ci_high"] = ci.low, ci.high
    metrics["seeds"] = per_seed
    return metrics


def mlflow_metrics(metrics: Mapping[str, Any]) -> dict[str, float]:
    """The run's metrics: the overall ones by name, each test set's as ``<metric>.<test set>``,
    each seed's as ``seed<seed>.<metric>``."""
    out = {k: float(v) for k, v in metrics["overall"].items()}
    for name, entry in metrics["test_sets"].items():
        out.update({f"{k}.{name}": float(v) for k, v in entry.items() if k != "count"})
    for seed, entry in (metrics.get("seeds") or {}).items():
        out.update({f"seed{seed}.{k}": float(v) for k, v in entry.items()})
    return out


def write_results(out_dir: str | Path, lines: Sequence[Mapping[str, Any]], metrics: Mapping[str, Any]) -> tuple[Path, Path]:
    """``predictions.jsonl`` and ``metrics.json`` in ``out_dir``, each through a temporary file."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pred = atomic_write_text(out / PREDICTIONS, "".join(json.dumps(ln, separators=(",", ":")) + "\n" for ln in lines))
    met = atomic_write_text(out / METRICS, json.dumps(metrics, indent=2) + "\n")
    return pred, met


def _finish(key: str, name: str, params: EvaluateParams, out_dir: Path, lines, tags: Mapping[str, str],
            run_params: Mapping[str, Any], images_per_set: int, samples: int, t0: float,
            seed_runs: Sequence[tuple[int, Sequence[Mapping[str, Any]]]] | None = None,
            seed_seconds: Mapping[str, float] | None = None, workers: int = 1) -> dict[str, Any]:
    """Steps 2-3 of the module docstring: files, the MLflow run, ``run.json``.

    ``seed_runs`` (a trained row): ``(seed, lines)`` per training seed, the first seed's lines
    being ``lines``; None for a baseline."""
    from .tracking import log_row_run, run_title

    from .provenance import rooted_tracking

    metrics = add_intervals(summarise(lines, params.test_sets, samples, params.held_out), seed_runs, lines, params)
    pred, met = write_results(out_dir, lines, metrics)
    runs = list(seed_runs) if seed_runs is not None else [(None, lines)]
    scores = atomic_write_text(out_dir / IMAGE_SCORES, json.dumps(image_scores(key, runs, params.test_sets, params.held_out),
                                                                  separators=(",", ":")) + "\n")
    artifacts = [pred, met, scores]
    if seed_runs is not None:
        extra = [{**ln, "seed": seed} for seed, seed_lines in list(seed_runs)[1:] for ln in seed_lines]
        artifacts.append(atomic_write_text(out_dir / SEED_PREDICTIONS,
                                           "".join(json.dumps(ln, separators=(",", ":")) + "\n" for ln in extra)))
    stage = "baseline" if tags.get("s2ms.method", "model") != "model" else "evaluate"
    logged = log_row_run(rooted_tracking(params.tracking), key, run_title(name, stage), tags, run_params, mlflow_metrics(metrics),
                         artifacts, started=t0)
    run = {"row": key, "name": name, "mlflow_run_id": logged["run_id"], "experiment": logged["experiment"],
           "tracking_uri": logged["tracking_uri"], "seconds": round(time.time() - t0, 3),
           "images_per_set": images_per_set, "samples": samples, "workers": workers}
    if seed_runs is not None:
        run["seeds"] = [seed for seed, _ in seed_runs]
    if seed_seconds:
        run["seconds_per_seed"] = {k: round(v, 3) for k, v in seed_seconds.items()}
    atomic_write_text(out_dir / RUN, json.dumps(run, indent=2) + "\n")
    return {"metrics": metrics, "run": run}


def _images_per_set(sets: Mapping[str, list]) -> int:
    counts = {name: len(recs) for name, recs in sets.items()}
    if len(set(counts.values())) != 1:
        raise ValueError(f"the test sets have different sizes {counts}; they must hold the same subjects (rebuild the dataset)")
    return next(iter(counts.values()))


# ------------------------------------------------------------------------------ parts and workers
@dataclass(frozen=True)
class _Part:
    """One training seed's model on one test set: the unit of work an evaluation is split into."""

    row: str
    version: str
    seed: int
    seed_index: int
    base_model: Path
    adapter: Path | None
    set_index: int  # the test set's place in the evaluation: its sampling seed is evaluate.seed + set_index
    test_set: str
    records: Sequence
    label: str


@dataclass(frozen=True)
class _PartSettings:
    temperature: float
    top_p: float
    constrained: bool
    grammar: Any
    batch_size: int
    max_new_tokens: int
    samples: int
    seed: int
    progress: bool


# The model (and grammar) of the process's current seed, kept from one part to the next: the
# parts of a seed come in a row, so each process loads each seed's model once.
_LOADED: dict[str, Any] = {}


def _evaluate_part(part: _Part, how: _PartSettings, preloaded=None) -> tuple[list[dict[str, Any]], float]:
    """The prediction lines of one part and the seconds it took (a model load included)."""
    from .generate import generate_texts, load_model, token_grammar

    t = time.time()
    which = (str(part.base_model), str(part.adapter), part.seed_index)
    if _LOADED.get("which") != which:
        _LOADED.pop("pair", None)  # the previous seed's model goes before the next one loads
        _LOADED["pair"] = preloaded if (preloaded is not None and part.seed_index == 0) else load_model(part.base_model,
                                                                                                        part.adapter)
        _LOADED["which"] = which
    net, proc = _LOADED["pair"]
    grammar = None
    if how.constrained:
        # One tokenizer for every seed, the first model's (the seeds share their base model).
        if "grammar" not in _LOADED:
            _LOADED["grammar"] = token_grammar(proc, part.version, how.grammar)
        grammar = _LOADED["grammar"]
    texts = generate_texts(net, proc, part.records, batch_size=how.batch_size, max_new_tokens=how.max_new_tokens,
                           temperature=how.temperature, top_p=how.top_p, samples=how.samples,
                           seed=how.seed + part.set_index, progress=how.progress, desc=part.label, grammar=grammar)
    lines = score_predictions(part.row, part.test_set, part.records, [[(x, parse(x, part.version)) for x in ts] for ts in texts])
    return lines, time.time() - t


def _forget_model() -> None:
    _LOADED.clear()


def _warm_tracking(params: EvaluateParams) -> None:
    """Import MLflow and open the store while the workers generate, so that logging the run at
    the end does not wait for them (seconds of a stage's time)."""
    from .provenance import rooted_tracking

    from sketch2minsurf.training.tracking import ensure_experiment

    t = rooted_tracking(params.tracking)
    ensure_experiment(t.uri, t.experiment, t.artifacts)


# ------------------------------------------------------------------------------ a model row
def _arch(base_model: Path) -> str:
    cfg = base_model / "config.json"
    return str(json.loads(cfg.read_text()).get("model_type", "unknown")) if cfg.is_file() else "unknown"


def evaluate_row(key: str, row: RowParams, params: EvaluateParams, train_dir: str | Path, dataset_dir: str | Path,
                 renders_dir: str | Path, out_dir: str | Path, *, order: str = "000", progress: bool = True,
                 model=None, provenance: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``evaluate@<key>`` stage: generate, parse, score, write, log (module docstring).

    ``model`` may be a loaded ``(model, processor)`` pair (tests, benchmarks); by default the
    training folder's base model and adapter are loaded. ``provenance`` (tags of
    :func:`~sketch2minsurf.evaluation.provenance.provenance_tags`) is added to the run's tags.
    """
    from sketch2minsurf.training.data import load_ground_truth, select_records

    from .generate import load_training

    t0 = time.time()
    info = load_training(train_dir)
    if info.version != row.version:
        raise ValueError(f"rows.{key}: version {row.version} but its training {train_dir} was trained on {info.version}; "
                         f"set rows.{key}.version to {info.version} or point training at a {row.version} training")
    trainings = seed_trainings(train_dir, info)
    card = _check_dataset(dataset_dir, row.version)
    spec = get_version(row.version)
    sets = test_records(dataset_dir, load_ground_truth(renders_dir), (*params.test_sets, *params.held_out), params.max_images,
                        renders_dir)
    n = _images_per_set(sets)
    sets = {name: select_records(recs, prompt=info.prompt) for name, recs in sets.items()}
    constrained = params.constrained if row.constrained is None else row.constrained
    parts = [_Part(key, row.version, seed, i, training.base_model, training.adapter, k, name, recs,
                   f"{key} {name}" if len(trainings) == 1 else f"{key} seed {seed} {name}")
             for i, (seed, training) in enumerate(trainings) for k, (name, recs) in enumerate(sets.items())]
    how = _PartSettings(row.temperature, row.top_p, constrained, params.grammar, params.batch_size, params.max_new_tokens,
                        params.samples, params.seed, progress)
    workers = 1 if model is not None else min(params.workers, len(parts))
    if workers > 1:
        done = run_in_workers(_evaluate_part, [(p, how) for p in parts], workers, params.num_threads,
                              names=[p.label for p in parts], stage=f"evaluate {key}",
                              meanwhile=lambda: _warm_tracking(params), preload=TORCH_MODULES,
                              setting="evaluate.workers")
    else:
        import torch

        torch.set_num_threads(params.num_threads)
        try:
            done = [_evaluate_part(p, how, preloaded=model) for p in parts]
        finally:
            _forget_model()

    seed_runs: list[tuple[int, list[dict[str, Any]]]] = []
    seconds: dict[str, float] = {}
    for i, (seed, _) in enumerate(trainings):
        mine = [(lines, secs) for p, (lines, secs) in zip(parts, done) if p.seed_index == i]
        seed_runs.append((seed, [ln for lines, _ in mine for ln in lines]))
        seconds[str(seed)] = sum(secs for _, secs in mine)
    lines = seed_runs[0][1]

    tags = {"s2ms.name": row.name, "s2ms.label": row.label, "s2ms.method": "model", "s2ms.tables": ",".join(row.tables),
            "s2ms.order": order, "s2ms.arch": row.arch or _arch(info.base_model), "s2ms.recipe": info.recipe,
            "s2ms.training_runs": ",".join(info.runs.values()), **dict(provenance or {})}
    run_params = {
        "version": row.version, "training": row.training, "recipe": info.recipe, "steps": info.steps,
        "beta_stage1": info.beta("stage1"), "beta_stage2": info.beta("stage2"), "temperature": row.temperature,
        "top_p": row.top_p, "samples": params.samples, "images_per_set": n, "constrained": constrained,
        "data_fraction": info.params.get("data_fraction", 1.0),
        "prompt": info.prompt or card.get("prompt", spec.prompt),
        "base_model": info.params.get("base_model") or info.base_model.name,
        "training_seeds": ",".join(str(seed) for seed, _ in seed_runs),
    }
    return _finish(key, row.name, params, Path(out_dir), lines, tags, run_params, n, params.samples, t0,
                   seed_runs=seed_runs, seed_seconds=seconds, workers=workers)


def seed_trainings(train_dir: str | Path, info=None) -> list[tuple[int, Any]]:
    """``(seed, TrainingInfo)`` per training seed of the folder: the folder's own first, then
    those its ``train.json`` lists under ``seed_trainings``; each must be a training of the same
    version, recipe and base model."""
    from .generate import load_training

    folder = Path(train_dir)
    info = info or load_training(folder)
    d = json.loads((folder / "train.json").read_text(encoding="utf-8"))
    first = int((d.get("params") or {}).get("seed", 0))
    out = [(first, info)]
    for seed, rel in (d.get("seed_trainings") or {}).items():
        other = load_training(folder / rel)
        same = (other.version, other.recipe, other.base_model) == (info.version, info.recipe, info.base_model)
        if not same:
            raise ValueError(f"{folder / rel}: seed {seed}'s training differs from {folder}'s in version, recipe or "
                             "base model; retrain the row (dvc repro --force train@<training>)")
        out.append((int(seed), other))
    return out


# ------------------------------------------------------------------------------ baselines
def classical_predictor(version: str) -> Callable[[Any], ParseResult]:
    """Record -> prediction of the classical baseline, on the record's first image (its test treatment).

    :func:`~sketch2minsurf.baselines.classical_skeleton` reads the grayscale drawing and returns
    a camera-frame skeleton (positions through :func:`~sketch2minsurf.frames.pixel_to_camera`,
    z = 0); it is expressed in the version's frame, as a model of that version would write it.
    """
    from PIL import Image

    from sketch2minsurf.baselines import classical_skeleton
    from sketch2minsurf.frames import to_frame
    from sketch2minsurf.skeleton import SkeletonError

    frame = get_version(version).frame

    def predict(rec) -> ParseResult:
        gray = np.asarray(Image.open(rec.images[0]).convert("L"))
        try:
            sk = classical_skeleton(gray)
        except SkeletonError as e:
            return ParseResult("invalid", None, f"classical: {e}", frame)
        if sk is None:
            return ParseResult("parse_failed", None, "classical: nothing readable in the drawing", frame)
        return ParseResult("ok", to_frame(sk, frame), None, frame)

    return predict


#: Images of a test set per job of the classical baseline's worker processes.
BASELINE_CHUNK = 25


def _classical_part(key: str, version: str, name: str, records: Sequence) -> list[dict[str, Any]]:
    """The classical baseline's prediction lines of ``records`` of test set ``name``."""
    predict = classical_predictor(version)
    return score_predictions(key, name, records, [[(None, predict(r))] for r in records])


def prior_predictor(version: str, train_skeletons: Sequence) -> Callable[[Any], ParseResult]:
    """Record -> the most common training skeleton (camera-frame skeletons in, version's frame out)."""
    from sketch2minsurf.baselines import most_common_skeleton
    from sketch2minsurf.frames import to_frame

    frame = get_version(version).frame
    answer = ParseResult("ok", most_common_skeleton([to_frame(s, frame) for s in train_skeletons]), None, frame)
    return lambda rec: answer


def evaluate_baseline(key: str, baseline: BaselineParams, params: EvaluateParams, dataset_dir: str | Path,
                      renders_dir: str | Path, out_dir: str | Path, *, order: str = "900", progress: bool = True,
                      provenance: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``baseline@<key>`` stage's evaluation: the same files and run as :func:`evaluate_row`.

    A baseline predicts a skeleton directly (``text`` is null) and once per image (``samples`` 1).
    """
    from sketch2minsurf.progress import log_line, progress as progress_bar

    from sketch2minsurf.training.data import load_ground_truth, load_records

    t0 = time.time()
    _check_dataset(dataset_dir, baseline.version)
    gt = load_ground_truth(renders_dir)
    sets = test_records(dataset_dir, gt, (*params.test_sets, *params.held_out), params.max_images, renders_dir)
    n = _images_per_set(sets)
    if baseline.method == "classical":
        predict = classical_predictor(baseline.version)
    else:
        train = load_records(Path(dataset_dir) / "train.jsonl", gt, images_root=renders_dir)
        predict = prior_predictor(baseline.version, [r.gt for r in train])
    lines: list[dict[str, Any]] = []
    chunks = [(name, recs[a:a + BASELINE_CHUNK]) for name, recs in sets.items() for a in range(0, len(recs), BASELINE_CHUNK)]
    workers = min(params.workers, len(chunks)) if baseline.method == "classical" else 1
    if workers > 1:  # the classical skeletonisation reads every drawing: a third of a second each
        left = {name: sum(c == name for c, _ in chunks) for name in sets}

        def finished(i: int) -> None:
            name = chunks[i][0]
            left[name] -= 1
            if progress and not left[name]:
                log_line(f"{key} {name}: done, {len(sets[name])} images")

        for part in run_in_workers(_classical_part, [(key, baseline.version, name, recs) for name, recs in chunks], workers,
                                   None, names=[f"{key} {name}" for name, _ in chunks], stage=f"baseline {key}",
                                   meanwhile=lambda: _warm_tracking(params), finished=finished,
                                   setting="evaluate.workers"):
            lines += part
    else:
        for name, recs in sets.items():
            preds = [[(None, predict(r))] for r in progress_bar(recs, desc=f"{key} {name}", unit="image", disable=not progress)]
            lines += score_predictions(key, name, recs, preds)
    tags = {"s2ms.name": baseline.name, "s2ms.label": baseline.label, "s2ms.method": baseline.method,
            "s2ms.tables": ",".join(baseline.tables), "s2ms.order": order, "s2ms.arch": "none", "s2ms.recipe": "none",
            "s2ms.training_runs": "", **dict(provenance or {})}
    run_params = {"version": baseline.version, "training": "none", "recipe": "none", "steps": 0, "beta_stage1": 0.0,
                  "beta_stage2": 0.0, "temperature": "none", "top_p": "none", "samples": 1, "images_per_set": n,
                  "constrained": "none",
                  "data_fraction": 1.0, "prompt": "none", "base_model": "none"}
    return _finish(key, baseline.name, params, Path(out_dir), lines, tags, run_params, n, 1, t0, workers=workers)
