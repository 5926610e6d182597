"""Surfaces from a row's predictions (stage ``decode_predictions@<row>``, docs/pipeline.md).

:func:`decode_row` reads ``<eval_dir>/predictions.jsonl`` and, as a recipe:

1. takes every prediction whose status is ``ok`` (a *parsed* prediction) and groups them by the
   content hash of their skeleton (:func:`sketch2minsurf.subjects.content_hash`, node-order
   free), so a skeleton predicted ten times is decoded once and counted ten times;
2. decodes each distinct skeleton with the surface decoder (:func:`sketch2minsurf.decoder.decode`),
   at most ``max_skeletons`` of them (those the comparison sheet shows first, then the test sets'
   in turn); any failure of one
   skeleton, a :class:`~sketch2minsurf.decoder.DecodeError` or anything else, is recorded with its
   reason and never stops the row;
3. writes ``surfaces.jsonl`` (one line per distinct skeleton) and ``summary.json`` (the rates over
   parsed predictions, DVC metrics), the surfaces of the sheet's examples as
   ``meshes/<hash>.ply`` and the comparison sheet ``sheet.png`` (:mod:`.sheets`);
4. adds ``manifold_rate``, ``watertight_rate`` and ``decode_failure_rate`` and the sheet (under
   ``sheets/``) to the row's MLflow evaluation run, found by the id ``run.json`` records.

Speed. A row has up to 50 predictions and the stage runs for every row, so the decoder first runs
with coarser settings than its defaults (:data:`FAST_DECODER`: a 32..96 grid, at most 15
relaxation steps, and a shell half as thick, 0.05 times the smallest size, whose offset layers
rarely touch where two sheets of the surface come close and so rarely need the decoder's slow
volumetric shell). Where the 96-cell cap leaves a grid cell more than twice the thinnest tube's
radius (a skeleton with one very thin node, which the decoder refuses at that cap), the fast
try's grid follows the radius rule up to the decoder's default cap (160 cells) and the line
records ``max_resolution``; the short relaxation and the thin shell stay, so such a skeleton no
longer pays for the full decode at the defaults (200 flow steps on the finest grid, 20 to 40 s;
measured on a default run's predictions in benchmarks/RESULTS-decode-stage.md).
Edge-manifoldness and the watertight shell
are properties of the built and thickened mesh, which these settings keep; the relaxation is
only shorter. Where the fast decode gives no edge-manifold surface with a watertight shell, the
skeleton is decoded again with the decoder's own defaults (``retry_default``), so a failure in
``surfaces.jsonl`` is the decoder's verdict, never an artifact of the fast settings; a skeleton
that breaks the decoder's input rules fails at once, without decoding. ``decode_predictions.decoder``
in params.yaml overrides any decoder setting (for both tries), and ``summary.json`` records the
settings used.

Sizes. Versions v1 and v2 describe no node sizes, and the decoder needs one per node. A
prediction without sizes is decoded with every size set to ``missing_size`` times the median
edge length of the predicted skeleton (0.15: the subjects' own ratio is 0.10 to 0.18, median
0.13), and its line says ``sizes: "filled"``; ``missing_size: null`` makes such predictions
decode failures instead.

Repair. With ``repair`` on (the default), a skeleton the decoder refuses is first changed as
little as it takes to be accepted (:func:`sketch2minsurf.decoder.repair.repair`: sizes filled
as above or shrunk to fit, coincident nodes merged or moved apart, crossing pipes separated) and
a build with the wrong topology is repaired once more and decoded again. Each line records the
changes under ``repair`` (empty when none) and ``repaired``; ``summary.json`` counts the parsed
predictions whose skeleton was repaired (``repaired``, ``repaired_share``). Only the surface
comes from the repaired skeleton: the scores in ``predictions.jsonl`` are the evaluation's, of
the prediction as the model wrote it, and this stage never rescores. ``repair: false`` decodes
the predictions as they are.
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..io import atomic_write_text
from ..settings import reject_unknown_keys
from ..skeleton import Skeleton

__all__ = [
    "FAST_DECODER",
    "DecodePredictionsParams",
    "load_predictions",
    "decode_skeleton",
    "decode_row",
    "summarise",
    "log_to_run",
    "run_metrics",
    "SURFACES",
    "SUMMARY",
    "SHEET",
    "MESHES",
]

SURFACES, SUMMARY, SHEET, MESHES = "surfaces.jsonl", "summary.json", "sheet.png", "meshes"

#: Decoder settings of this stage, before ``decode_predictions.decoder`` overrides them.
FAST_DECODER: dict[str, Any] = {
    "min_resolution": 32,
    "max_resolution": 96,
    "max_iterations": 15,
    "thickness_factor": 0.05,
}


@dataclass(frozen=True)
class DecodePredictionsParams:
    """``params.yaml`` section ``decode_predictions``."""

    max_skeletons: int | None = field(
        default=40, metadata={"help": "decode at most this many distinct skeletons per row (null: all)"}
    )
    sheet_count: int = field(default=8, metadata={"help": "examples on the comparison sheet"})
    decoder: Mapping[str, Any] = field(
        default_factory=dict,
        metadata={"help": "DecodeConfig fields, over this stage's fast settings (FAST_DECODER)"},
    )
    missing_size: float | None = field(
        default=0.15,
        metadata={"help": "size for predictions without sizes, x median edge length (null: decode failure)"},
    )

    workers: int = field(
        default=2,
        metadata={"help": "processes that decode the skeletons side by side (1: one at a time in the stage's process)"},
    )
    retry_default: bool = field(
        default=True,
        metadata={"help": "decode again with the decoder's defaults where the fast settings give no manifold, watertight result"},
    )
    repair: bool = field(
        default=True,
        metadata={"help": "repair skeletons the decoder refuses, recording the changes (false: decode them as they are)"},
    )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "DecodePredictionsParams":
        d = dict(d or {})
        reject_unknown_keys(cls, d, "params decode_predictions: unknown key(s)")
        p = cls(**d)
        p.decode_config()  # checks the decoder keys
        if p.max_skeletons is not None and not (isinstance(p.max_skeletons, int) and p.max_skeletons >= 0):
            raise ValueError(f"params decode_predictions.max_skeletons = {p.max_skeletons!r}: an integer >= 0 or null")
        if not (isinstance(p.sheet_count, int) and p.sheet_count >= 0):
            raise ValueError(f"params decode_predictions.sheet_count = {p.sheet_count!r}: an integer >= 0")
        if p.missing_size is not None and not (isinstance(p.missing_size, (int, float)) and p.missing_size > 0):
            raise ValueError(f"params decode_predictions.missing_size = {p.missing_size!r}: a number > 0 or null")
        if not (isinstance(p.workers, int) and not isinstance(p.workers, bool) and p.workers >= 1):
            raise ValueError(f"params decode_predictions.workers = {p.workers!r}: an integer >= 1")
        if not isinstance(p.retry_default, bool):
            raise ValueError(f"params decode_predictions.retry_default = {p.retry_default!r}: true or false")
        if not isinstance(p.repair, bool):
            raise ValueError(f"params decode_predictions.repair = {p.repair!r}: true or false")
        return p

    def decode_config(self, fast: bool = True):
        """The :class:`~sketch2minsurf.decoder.DecodeConfig`: :data:`FAST_DECODER` (or, with ``fast``
        False, the decoder's defaults) with ``decoder`` over it."""
        from ..decoder.config import DecodeConfig

        if not isinstance(self.decoder, Mapping):
            raise ValueError(f"params decode_predictions.decoder must be a mapping of decoder settings, got {self.decoder!r}")
        reject_unknown_keys(DecodeConfig, self.decoder, "params decode_predictions.decoder: unknown key(s)")
        default = DecodeConfig().to_dict()
        for k, v in self.decoder.items():  # the decoder trusts its config: refuse wrong types here
            want = type(default[k])
            ok = isinstance(v, bool) if want is bool else (
                isinstance(v, (int, float)) and not isinstance(v, bool) and (want is float or isinstance(v, int)))
            if not ok:
                raise ValueError(f"params decode_predictions.decoder.{k} = {v!r}: must be {want.__name__} "
                                 f"(the decoder's default is {default[k]!r})")
        try:
            return DecodeConfig(**{**(FAST_DECODER if fast else {}), **dict(self.decoder)})
        except ValueError as e:  # a value out of its range (alpha in [0, 1), ...)
            raise ValueError(f"params decode_predictions.decoder: {e}") from None

    def settings(self) -> dict[str, Any]:
        """What ``summary.json`` records: the decoder values that differ from the decoder's defaults
        (fast try and retry), alpha, the size rule and the cap."""
        from ..decoder.config import DEFAULT_CONFIG

        default = DEFAULT_CONFIG.to_dict()
        changed = lambda c: {k: v for k, v in c.to_dict().items() if v != default[k]}  # noqa: E731
        return {"decoder": changed(self.decode_config()), "retry_decoder": changed(self.decode_config(fast=False)),
                # the fast try's grid cap where the fast grid is too coarse for the thinnest tube
                "widened_max_resolution": int(self.decode_config(fast=False).max_resolution),
                "alpha": float(self.decode_config().alpha), "missing_size": self.missing_size, "max_skeletons": self.max_skeletons,
                "retry_default": bool(self.retry_default), "repair": bool(self.repair)}


def _as_params(params: Any) -> DecodePredictionsParams:
    if isinstance(params, DecodePredictionsParams):
        return params
    if params is None or isinstance(params, Mapping):
        return DecodePredictionsParams.from_dict(params)
    raise ValueError(f"decode_row: params must be the decode_predictions section (a mapping), got {type(params).__name__}")


# ------------------------------------------------------------------------------- inputs
def load_predictions(eval_dir: str | Path) -> list[dict[str, Any]]:
    """The lines of ``<eval_dir>/predictions.jsonl``; a missing file or a bad line names the fix."""
    path = Path(eval_dir) / "predictions.jsonl"
    if not path.is_file():
        raise ValueError(f"{path}: missing; run the row's evaluation first (dvc repro evaluate@<row>)")
    lines = []
    for k, text in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not text.strip():
            continue
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}:{k}: not JSON ({e.msg}); rerun the evaluation") from None
        if not isinstance(d, dict) or "status" not in d:
            raise ValueError(f"{path}:{k}: a prediction line needs 'status' (see docs/evaluation-contract.md)")
        lines.append(d)
    return lines


def _skeleton_key(d: Mapping[str, Any]) -> tuple[str, Skeleton | None, str | None]:
    """``(hash, skeleton, error)`` of a parsed prediction; an unreadable skeleton gets a JSON hash."""
    import hashlib

    from ..subjects import content_hash

    try:
        sk = Skeleton.from_dict(d["skeleton"])
    except Exception as e:  # noqa: BLE001 - a status-ok line whose skeleton does not load
        raw = json.dumps(d.get("skeleton"), sort_keys=True, default=str)
        return "x" + hashlib.sha256(raw.encode()).hexdigest()[:15], None, f"skeleton does not load: {e}"
    return content_hash(sk), sk, None


def _filled(sk: Skeleton, factor: float | None) -> tuple[Skeleton, str]:
    """The skeleton with sizes (``predicted``, or ``filled`` where none were given).

    Raises ``DecodeError`` (rule ``coincide``) when the sizes are to be filled but the median
    edge length is 0: then at least half the edges join nodes at one point, and that, not the
    sizes the version never predicts, is the first thing wrong with the prediction.
    """
    if sk.has_sizes or factor is None or sk.has_any_size or sk.n_edges == 0:
        return sk, "predicted"
    p = sk.positions
    lengths = np.linalg.norm(p[sk.edges[:, 0]] - p[sk.edges[:, 1]], axis=1)
    length = float(np.median(lengths))
    if not length > 0:
        from ..decoder import DecodeError
        from ..decoder.pipes import coincident_pairs

        zero = int(np.sum(~(lengths > 0)))
        pairs = coincident_pairs(sk)
        what = (f"nodes {min(map(int, pairs[0]))} and {max(map(int, pairs[0]))} coincide" if len(pairs)
                else "the skeleton's edges have no length")
        raise DecodeError(f"{what} ({zero} of {sk.n_edges} edges have length 0, so no size can be filled in from "
                          "the median edge length); move the nodes apart or delete the extra ones", "coincide")
    return sk.with_sizes([factor * length] * sk.n_nodes), "filled"


# ------------------------------------------------------------------------------ decoding
def decode_skeleton(sk: Skeleton, params: DecodePredictionsParams, config=None) -> tuple[dict[str, Any], Any]:
    """Decode one skeleton; returns ``(line fields, surface mesh or None)``, never raises on bad input.

    1. The decoder's input rules (:func:`~sketch2minsurf.decoder.pipes.check_skeleton`): a
       skeleton that breaks one fails at once, with the rule as its reason; with ``repair`` on it
       is repaired instead (:func:`~sketch2minsurf.decoder.repair.repair`) and fails only where
       the repair gives up.
    2. Decode with the stage's fast settings; with ``repair`` on, a build of the wrong topology
       is repaired (:func:`~sketch2minsurf.decoder.repair.repair_topology`) and decoded again.
    3. If that gives no edge-manifold surface with a watertight shell, or fails, decode again with
       the decoder's own defaults (under the ``decoder`` overrides), so that a failure is never an
       artifact of the coarse grid or the thin shell; the line says ``retried`` and why.
    """
    from ..decoder import DecodeError
    from ..decoder.pipes import check_skeleton
    from ..decoder.repair import RepairConfig, repair, repair_topology

    config = config if config is not None else params.decode_config()
    t = time.perf_counter()
    actions: list = []
    # without repair, _filled below says whether the sizes were filled
    sk2, sizes = sk, ("predicted" if sk.has_sizes or not params.repair else "filled")
    if params.repair:
        settings = RepairConfig(size_factor=params.missing_size)
    out: dict[str, Any] = {"edge_manifold": False, "watertight": False, "genus": None, "boundary_loops": None,
                           "error": None, "seconds": 0.0, "sizes": sizes, "nodes": sk.n_nodes, "edges": sk.n_edges}
    mesh = None
    try:
        if params.repair:
            sk2, actions = repair(sk, config, settings)
        else:
            sk2, out["sizes"] = _filled(sk, params.missing_size)
            check_skeleton(sk2, config)
    except DecodeError as e:
        out["error"] = " ".join(str(e).split())
    except Exception as e:  # noqa: BLE001 - one skeleton's failure must never stop the row
        out["error"] = f"decoder failed ({type(e).__name__}): {' '.join(str(e).split())}"[:500]
    else:
        def attempt(sk_in: Skeleton, base, last: bool):
            # One decode. With repair on, a build of the wrong topology is repaired and decoded
            # again, and so, on the last settings tried, is a surface that is not edge-manifold
            # with a watertight shell (earlier, the retry at the defaults comes first: it
            # changes no skeleton).
            nonlocal actions
            cfg = _grid_for_radius(sk_in, base, fallback)
            fields, mesh = _decode_once(sk_in, cfg)
            for _ in range(settings.max_decodes - 1 if params.repair else 0):
                if fields.get("rule") == "topology":
                    why = "built surface had the wrong topology"
                elif last and fields["error"] is None and not _good(fields):
                    why = "surface not edge-manifold" if not fields["edge_manifold"] else "shell not watertight"
                else:
                    break
                try:
                    sk_in, more = repair_topology(sk_in, cfg, settings, reason=why)
                except DecodeError:
                    break  # the decode's own reason stays the line's error
                actions = actions + more
                cfg = _grid_for_radius(sk_in, base, fallback)
                fields, mesh = _decode_once(sk_in, cfg)
            if cfg.max_resolution != base.max_resolution:
                fields["max_resolution"] = int(cfg.max_resolution)
            return sk_in, fields, mesh

        fallback = params.decode_config(fast=False)
        retry = params.retry_default and fallback != config
        sk2, fields, mesh = attempt(sk2, config, not retry)
        if not _good(fields) and retry:
            why = fields["error"] or ("not edge-manifold" if not fields["edge_manifold"] else "shell not watertight")
            sk2, fields, mesh = attempt(sk2, fallback, True)
            fields["retried"] = f"fast settings: {why}"
        fields.pop("rule", None)
        out.update(fields)
    if params.repair:
        out["repair"] = [a.to_dict() for a in actions]
        out["repaired"] = bool(actions)
        if out["sizes"] == "filled" and not any(a.action == "fill_sizes" for a in actions):
            out["sizes"] = "predicted"  # some nodes had sizes and the rest were not needed
    out["seconds"] = round(time.perf_counter() - t, 3)
    return out, mesh


def _grid_for_radius(sk: Skeleton, config, fallback):
    """``config``, or, where its grid is too coarse for the thinnest tube (a cell more than twice
    that tube's radius at ``config.max_resolution``), ``config`` with the cap of ``fallback``
    (the decoder's defaults): the grid then follows the radius rule as far as the defaults
    would take it, and only the grid changes (the short relaxation and the thin shell stay).
    Where the wider cap does not help either, ``config`` is returned and its own refusal stands."""
    from ..decoder import DecodeError
    from ..decoder.build import grid_for
    from ..decoder.pipes import make_tubes

    if fallback.max_resolution <= config.max_resolution or not sk.has_sizes:
        return config
    try:
        tubes = make_tubes(sk)
        grid_for(tubes, None, config)
        return config
    except DecodeError as e:
        if e.rule != "grid":
            return config  # not the grid's refusal: the decode says what it is
    except Exception:  # noqa: BLE001 - the decode itself reports what is wrong with the skeleton
        return config
    wider = config.replace(max_resolution=fallback.max_resolution)
    try:
        grid_for(tubes, None, wider)
    except DecodeError:
        return config
    return wider


def _decode_job(sk: Skeleton, params: DecodePredictionsParams, keep_mesh: bool, config=None,
                one_thread: bool = False) -> tuple[dict[str, Any], Any]:
    """:func:`decode_skeleton`, with the surface only where it is kept (a worker sends back less).
    ``one_thread``: native thread pools at one thread, so that workers side by side do not
    oversubscribe the cores."""
    if one_thread:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            fields, mesh = decode_skeleton(sk, params, config)
    else:
        fields, mesh = decode_skeleton(sk, params, config)
    return fields, (mesh if keep_mesh else None)


def _good(fields: Mapping[str, Any]) -> bool:
    return fields.get("error") is None and bool(fields.get("edge_manifold")) and bool(fields.get("watertight"))


def _decode_once(sk: Skeleton, config) -> tuple[dict[str, Any], Any]:
    """The line fields of one :func:`~sketch2minsurf.decoder.decode` call, and its surface."""
    from ..decoder import DecodeError, decode

    try:
        res = decode(sk, config=config)
    except DecodeError as e:
        return {"edge_manifold": False, "watertight": False, "error": " ".join(str(e).split()), "rule": e.rule}, None
    except Exception as e:  # noqa: BLE001 - one skeleton's failure must never stop the row
        return {"edge_manifold": False, "watertight": False,
                "error": f"decoder failed ({type(e).__name__}): {' '.join(str(e).split())}"[:500]}, None
    rep = res.report
    return {"edge_manifold": bool(rep["edge_manifold"]), "watertight": bool(rep["solid"]["watertight"]),
            "genus": rep["genus"], "boundary_loops": int(rep["boundary_loops"]), "error": None,
            "expected": rep.get("expected"), "stopped": rep["relaxation"]["stopped"],
            "self_intersecting_faces": int(rep["self_intersecting_faces"]), "shell": rep["solid"].get("method"),
            "thickness": rep["solid"].get("thickness")}, res.surface


def summarise(results: Mapping[str, Mapping[str, Any]], counts: Mapping[str, int],
              per_set: Mapping[str, Counter] | None = None, *, distinct: int, predictions: int) -> dict[str, Any]:
    """``summary.json``: rates over the parsed predictions of the attempted skeletons (by count)."""
    parsed = sum(counts[h] for h in results)

    def rates(weights: Mapping[str, int]) -> dict[str, float]:
        n = sum(weights.get(h, 0) for h in results)
        if n == 0:
            return {"manifold_rate": 0.0, "watertight_rate": 0.0, "decode_failure_rate": 0.0}
        w = lambda pred: sum(weights.get(h, 0) for h, r in results.items() if pred(r)) / n  # noqa: E731
        return {"manifold_rate": w(lambda r: r["error"] is None and r["edge_manifold"]),
                "watertight_rate": w(lambda r: r["error"] is None and r["watertight"]),
                "decode_failure_rate": w(lambda r: r["error"] is not None)}

    out: dict[str, Any] = {**rates(counts), "parsed": int(sum(counts.values())), "distinct": int(distinct),
                           "attempted": len(results), "decoded": sum(1 for r in results.values() if r["error"] is None),
                           "predictions": int(predictions), "rated": int(parsed)}
    if any("repaired" in r for r in results.values()):
        # parsed predictions whose skeleton the decoder refused and the repair changed
        repaired = sum(counts[h] for h, r in results.items() if r.get("repaired"))
        out["repaired"] = int(repaired)
        out["repaired_share"] = repaired / parsed if parsed else 0.0
    if per_set:
        out["test_sets"] = {s: {**rates(c), "parsed": int(sum(c.values()))} for s, c in per_set.items()}
    return out


def _sheet_examples(lines: list[dict[str, Any]], count: int) -> list[int]:
    """Indices of the sheet's examples: the first prediction of every test set, then the second..."""
    by_set: dict[str, list[int]] = {}
    for i, d in enumerate(lines):
        by_set.setdefault(str(d.get("test_set")), []).append(i)
    picked: list[int] = []
    depth = 0
    while len(picked) < count and any(depth < len(v) for v in by_set.values()):
        for v in by_set.values():
            if depth < len(v) and len(picked) < count:
                picked.append(v[depth])
        depth += 1
    return picked


def decode_row(eval_dir: str | Path, out_dir: str | Path, params: Any = None, *,
               dataset_dir: str | Path | None = None, row: str | None = None,
               log_mlflow: bool = True, progress: bool = True) -> dict[str, Any]:
    """Decode the parsed predictions of ``eval_dir`` into ``out_dir``; returns the summary.

    Parameters
    ----------
    eval_dir : path
        The row's evaluation folder (``predictions.jsonl``, ``run.json``).
    out_dir : path
        Gets ``surfaces.jsonl``, ``summary.json``, ``sheet.png`` and ``meshes/<hash>.ply``.
    params : mapping or DecodePredictionsParams
        The ``decode_predictions`` section of params.yaml.
    dataset_dir : path, optional
        The dataset of the row's version: the sheet's sketch images and true skeletons come from
        its ``test_<set>.jsonl``; without it the sheet shows predictions only.
    row : str, optional
        The row key; refused when ``run.json`` names another row.
    log_mlflow : bool
        Add the rates and the sheet to the run ``run.json`` names (skipped with a warning when it
        has no run id).

    Returns
    -------
    dict
        What ``summary.json`` holds: ``manifold_rate``, ``watertight_rate``, ``decode_failure_rate``
        over the parsed predictions whose skeleton was decoded (``rated``; all parsed ones unless
        ``max_skeletons`` cut the list; 0 when there are none), ``parsed``, ``distinct``,
        ``attempted``, ``decoded`` (distinct skeletons without a decode error), per test set rates,
        timings and settings; plus ``mlflow_run_id`` when it was logged.
    """
    from sketch2minsurf.progress import progress as progress_bar

    p = _as_params(params)
    config = p.decode_config()
    eval_dir, out = Path(eval_dir), Path(out_dir)
    run_info = _run_info(eval_dir, row)
    t0 = time.perf_counter()

    # 1. Parsed predictions by skeleton hash.
    lines = load_predictions(eval_dir)
    hashes: list[str | None] = [None] * len(lines)
    skeletons: dict[str, Skeleton | None] = {}
    load_errors: dict[str, str] = {}
    counts: Counter = Counter()
    per_set: dict[str, Counter] = {}
    for i, d in enumerate(lines):
        if d.get("status") != "ok" or d.get("skeleton") is None:
            continue
        h, sk, err = _skeleton_key(d)
        hashes[i] = h
        counts[h] += 1
        per_set.setdefault(str(d.get("test_set")), Counter())[h] += 1
        if h not in skeletons:
            skeletons[h] = sk
            if err:
                load_errors[h] = err

    # 2. Decode each distinct skeleton once: the sheet's first, then the test sets taken in turn
    # (the first prediction of every set, then the second, ...), so that a cap samples every
    # test set alike instead of the first set in the file.
    examples = _sheet_examples(lines, p.sheet_count)
    sheet_hashes = list(dict.fromkeys(hashes[i] for i in examples if hashes[i] is not None))
    in_turn = [hashes[i] for i in _sheet_examples(lines, len(lines)) if hashes[i] is not None]
    order = list(dict.fromkeys(sheet_hashes + in_turn))
    if p.max_skeletons is not None:
        order = order[: p.max_skeletons]
    results: dict[str, dict[str, Any]] = {}
    meshes: dict[str, Any] = {}
    for h in order:
        if skeletons[h] is None:
            results[h] = {"edge_manifold": False, "watertight": False, "genus": None, "boundary_loops": None,
                          "error": load_errors[h], "seconds": 0.0}
    todo = [h for h in order if h not in results]
    desc = f"decode {run_info.get('row') or row or eval_dir.name}"
    workers = min(p.workers, len(todo))
    if workers > 1:
        # Each skeleton decodes alone in one process, so the lines are those of one process.
        from sketch2minsurf.workers import run_in_workers

        bar = progress_bar(total=len(todo), desc=desc, unit="skeleton", disable=not progress, file=sys.stderr)
        try:
            done = run_in_workers(_decode_job, [(skeletons[h], p, h in sheet_hashes, None, True) for h in todo], workers, None,
                                  names=[f"skeleton {h}" for h in todo], stage=desc, finished=lambda i: bar.update(1),
                                  setting="decode_predictions.workers")
        finally:
            bar.close()
    else:
        done = [_decode_job(skeletons[h], p, h in sheet_hashes, config)
                for h in progress_bar(todo, desc=desc, unit="skeleton", disable=not progress, file=sys.stderr)]
    for h, (fields, mesh) in zip(todo, done):
        results[h] = fields
        if mesh is not None:
            meshes[h] = mesh
    results = {h: results[h] for h in order}

    # 3. Files: surfaces.jsonl, summary.json, the sheet's meshes, the sheet.
    out.mkdir(parents=True, exist_ok=True)
    surf_lines = [json.dumps(_jsonable({"hash": h, "count": int(counts[h]), **r}), separators=(",", ":"))
                  for h, r in results.items()]
    atomic_write_text(out / SURFACES, "".join(s + "\n" for s in surf_lines))
    _write_meshes(out / MESHES, meshes)
    summary = summarise(results, counts, per_set, distinct=len(skeletons), predictions=len(lines))
    summary["seconds"] = round(time.perf_counter() - t0, 3)
    secs = [r["seconds"] for r in results.values() if r.get("seconds")]
    summary["seconds_per_skeleton"] = round(float(np.mean(secs)), 3) if secs else 0.0
    summary["settings"] = p.settings()

    from .sheets import decode_summary, write_sheet

    write_sheet(out / SHEET, [lines[i] for i in examples], [results.get(hashes[i]) if hashes[i] else None for i in examples],
                [meshes.get(hashes[i]) if hashes[i] else None for i in examples], dataset_dir=dataset_dir,
                title=f"{run_info.get('name') or row or eval_dir.name}: {decode_summary(summary)}")
    summary["sheet_examples"] = len(examples)
    atomic_write_text(out / SUMMARY, json.dumps(_jsonable(summary), indent=2) + "\n")

    # 4. MLflow: the row's evaluation run.
    if log_mlflow:
        summary["mlflow_run_id"] = log_to_run(eval_dir / "run.json", summary, out / SHEET)
    return summary


def _run_info(eval_dir: Path, row: str | None) -> dict[str, Any]:
    path = eval_dir / "run.json"
    if not path.is_file():
        return {}
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e.msg}); rerun the evaluation") from None
    if row is not None and info.get("row") not in (None, row):
        raise ValueError(f"{path} is the evaluation of row {info.get('row')!r}, not {row!r}; pass --eval data/eval/{row}")
    return info


#: The names ``_write_meshes`` gives its files: a content hash (16 hex digits), or ``x`` and 15
#: for a skeleton that did not load. Only such files are ever removed from the folder.
MESH_NAME = re.compile(r"^(?:[0-9a-f]{16}|x[0-9a-f]{15})\.ply$")


def _write_meshes(folder: Path, meshes: Mapping[str, Any]) -> None:
    """``<hash>.ply`` of each sheet surface; this function's older files of the folder (named by
    :data:`MESH_NAME`) are removed, any other file is left alone."""
    from ..io import atomic_write

    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("*.ply"):
        if MESH_NAME.match(old.name) and old.stem not in meshes and old.is_file() and not old.is_symlink():
            old.unlink()
    for h, mesh in meshes.items():
        atomic_write(folder / f"{h}.ply", lambda p, m=mesh: m.export(p, file_type="ply"))


def log_to_run(run_json: str | Path, summary: Mapping[str, Any], sheet: str | Path | None) -> str | None:
    """Rates and sheet into the evaluation run of ``run.json``; a run.json without an id only warns."""
    path = Path(run_json)
    info = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
    if not info.get("mlflow_run_id") or not info.get("tracking_uri"):
        print(f"warning: {path} names no MLflow run (mlflow_run_id, tracking_uri); surfaces not logged to MLflow",
              file=sys.stderr)
        return None
    from .tracking import reopen_row_run

    artifacts = [sheet] if sheet is not None and Path(sheet).is_file() else []
    return reopen_row_run(path, run_metrics(summary), artifacts, artifact_path="sheets")


def run_metrics(summary: Mapping[str, Any]) -> dict[str, float]:
    """What ``summary.json`` adds to the row's MLflow run: the three rates.

    With no parsed prediction there is nothing to rate: the table then shows the rates as not
    measured instead of as zeros (``summary.json`` keeps 0.0 with ``parsed: 0``).
    """
    if not summary.get("parsed"):
        return {"parsed_predictions": 0.0}
    return {k: float(summary[k]) for k in ("manifold_rate", "watertight_rate", "decode_failure_rate")}


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    return obj
