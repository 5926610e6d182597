"""The paper's claims, each measured at this scale: ``claims.md`` and ``claims.json``.

A claim (params.yaml's ``claims`` section, :class:`ClaimParams`) says that row ``a`` scores
``higher`` (or ``lower``) than row ``b`` on a metric over some test sets, optionally "by no more
than ``margin`` the other way" (a change that costs little). :func:`measure_claims` reads each
side's per-image metrics from the ``image_scores.json`` artifact of its CURRENT evaluation run (the
runs the tables read: :func:`.state.current_rows`), averages each image over the claim's test
sets and over the row's training seeds, and takes the paired bootstrap interval of the mean
difference over the images both rows were scored on (:func:`sketch2minsurf.intervals.paired_interval`).
The verdict (:func:`sketch2minsurf.intervals.verdict`) is ``holds``, ``reversed`` or ``not
resolved at this scale``; a claim whose rows have no current run, or whose run holds no
per-image scores, is ``not measured`` with the reason.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from sketch2minsurf.intervals import DIRECTIONS, BootstrapParams, paired_interval, verdict
from sketch2minsurf.metrics import METRIC_KEYS

from .store import EvalRow

__all__ = ["ClaimParams", "load_claims", "measure_claims", "claims_markdown", "claims_json", "NOT_MEASURED",
           "ARTIFACT", "row_image_values"]

NOT_MEASURED = "not measured"
#: The per-image scores every evaluation run logs (sketch2minsurf.evaluation.evaluate.IMAGE_SCORES).
ARTIFACT = "image_scores.json"
_TABLES = ("ablation", "architecture")


@dataclass(frozen=True)
class ClaimParams:
    """One entry of ``claims``: "row ``a`` is ``direction`` than row ``b`` on ``metric``"."""

    name: str = field(metadata={"help": "the claim's key"})
    claim: str = field(metadata={"help": "the claim in words, as the paper makes it"})
    a: str = field(metadata={"help": "key of rows (or baselines): the side the claim is about"})
    b: str = field(metadata={"help": "key of rows (or baselines): what a is compared against"})
    direction: str = field(default="higher", metadata={"help": f"a's value against b's: {', '.join(DIRECTIONS)}"})
    metric: str = field(default="score", metadata={"help": f"per-image metric, one of {', '.join(METRIC_KEYS)}"})
    margin: float = field(default=0.0, metadata={"help": "how far the other way still holds (a claim that something costs little)"})
    test_sets: tuple[str, ...] | None = field(default=None, metadata={"help": "test sets averaged per image (null: evaluate.test_sets)"})
    table: str = field(default="ablation", metadata={"help": f"the paper's table the claim comes from: {', '.join(_TABLES)}"})
    note: str = field(default="", metadata={"help": "what else differs between the rows, or how the paper reads"})

    def __post_init__(self) -> None:
        where = f"params claims.{self.name}"
        for k in ("claim", "a", "b"):
            if not isinstance(getattr(self, k), str) or not getattr(self, k):
                raise ValueError(f"{where}.{k}: {getattr(self, k)!r} must be a non-empty string")
        if self.a == self.b:
            raise ValueError(f"{where}: a and b are both {self.a!r}; a claim compares two rows")
        if self.direction not in DIRECTIONS:
            raise ValueError(f"{where}.direction: {self.direction!r} is not allowed; allowed: {', '.join(DIRECTIONS)}")
        if self.metric not in METRIC_KEYS:
            raise ValueError(f"{where}.metric: {self.metric!r} is not allowed; allowed: {', '.join(METRIC_KEYS)}")
        if isinstance(self.margin, bool) or not isinstance(self.margin, (int, float)) or self.margin < 0:
            raise ValueError(f"{where}.margin: {self.margin!r} must be a number >= 0")
        if self.table not in _TABLES:
            raise ValueError(f"{where}.table: {self.table!r} is not allowed; allowed: {', '.join(_TABLES)}")
        if self.test_sets is not None:
            if isinstance(self.test_sets, str) or not isinstance(self.test_sets, (list, tuple)) or not self.test_sets:
                raise ValueError(f"{where}.test_sets: {self.test_sets!r} must be a non-empty list of test sets or null")
            object.__setattr__(self, "test_sets", tuple(str(s) for s in self.test_sets))
        if not isinstance(self.note, str):
            raise ValueError(f"{where}.note: must be a string")


def load_claims(data: Mapping[str, Any]) -> tuple[ClaimParams, ...]:
    """The ``claims`` section of a params mapping, each checked against its test sets; no section
    is no claims."""
    from sketch2minsurf.settings import from_mapping

    section = data.get("claims") or {}
    if not isinstance(section, Mapping):
        raise ValueError("params claims: must be a mapping of claim name -> {claim, a, b, direction, ...}")
    ev = data.get("evaluate") or {}
    sets = set(ev.get("test_sets") or ()) | set(ev.get("held_out") or ())
    out = []
    for name, entry in section.items():
        if not isinstance(entry, Mapping):
            raise ValueError(f"params claims.{name}: expected a mapping with claim, a, b (and direction, metric, ...)")
        # A claim on a row this params file lacks (a profile that keeps a few rows) is reported as
        # not measured, not refused: the profile need not restate the claims.
        c = from_mapping(ClaimParams, {"name": str(name), **entry}, f"claims.{name}")
        bad = sorted(set(c.test_sets or ()) - sets)
        if bad and sets:
            raise ValueError(f"params claims.{name}.test_sets: {bad} not in evaluate.test_sets or held_out")
        out.append(c)
    return tuple(out)


# ---------------------------------------------------------------------------- measuring
def row_image_values(scores: Mapping[str, Any], metric: str, test_sets: Sequence[str]) -> dict[str, float]:
    """``{image id: value}`` from an ``image_scores.json``: the metric averaged per image over
    ``test_sets`` and then over the runs (training seeds) that scored every one of them."""
    per_run: list[dict[str, float]] = []
    for run in scores.get("runs") or ():
        acc: dict[str, list[float]] = {}
        for s in test_sets:
            entry = (run.get("test_sets") or {}).get(s)
            if entry is None:
                raise ValueError(f"image_scores.json of row {scores.get('row')}: no test set {s!r}")
            for i, v in zip(entry["ids"], entry[metric], strict=True):
                acc.setdefault(str(i), []).append(float(v))
        per_run.append({i: float(np.mean(v)) for i, v in acc.items()})
    if not per_run:
        return {}
    ids = [i for i in per_run[0] if all(i in r for r in per_run)]
    return {i: float(np.mean([r[i] for r in per_run])) for i in ids}


def _fetch(client, run_id: str) -> dict[str, Any] | None:
    from mlflow.exceptions import MlflowException

    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = client.download_artifacts(run_id, ARTIFACT, tmp)
        except (MlflowException, OSError):
            return None
        return json.loads(Path(path).read_text(encoding="utf-8"))


def _side(row: EvalRow, scores: Mapping[str, Any]) -> dict[str, Any]:
    return {"row": row.key, "name": row.name, "run_id": row.run_id, "seeds": len(scores.get("runs") or ())}


def measure_claims(claims: Sequence[ClaimParams], rows: Sequence[EvalRow], tracking_uri: str,
                   default_sets: Sequence[str], bootstrap: BootstrapParams = BootstrapParams(),
                   fetch=None) -> list[dict[str, Any]]:
    """One result per claim (module docstring). ``rows`` are the current runs (the tables' rows);
    ``fetch(run_id)`` gives a run's ``image_scores.json`` (default: the MLflow artifact)."""
    if fetch is None:
        import os

        from .store import _mlflow_client

        # one bar per downloaded file would fill the stage's log
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

        client = _mlflow_client(tracking_uri)
        fetch = lambda run_id: _fetch(client, run_id)  # noqa: E731
    by_key = {r.key: r for r in rows}
    cache: dict[str, Any] = {}
    out = []
    for c in claims:
        sets = list(c.test_sets or default_sets)
        res: dict[str, Any] = {"name": c.name, "claim": c.claim, "table": c.table, "metric": c.metric, "direction": c.direction,
                               "margin": float(c.margin), "test_sets": sets, "note": c.note}
        missing = [k for k in (c.a, c.b) if k not in by_key]
        if missing:
            out.append({**res, "verdict": NOT_MEASURED, "reason": f"no current evaluation run of {', '.join(missing)} "
                        "(a row this params file lacks, or one left out of the tables); run `dvc repro` for it"})
            continue
        sides = []
        for k in (c.a, c.b):
            r = by_key[k]
            if r.run_id not in cache:
                cache[r.run_id] = fetch(r.run_id)
            sides.append((r, cache[r.run_id]))
        lacking = [r.key for r, s in sides if s is None]
        if lacking:
            out.append({**res, "verdict": NOT_MEASURED, "reason": f"the run of {', '.join(lacking)} holds no {ARTIFACT} "
                        f"(an evaluation older than the per-image scores); rerun `dvc repro evaluate@{lacking[0]}`"})
            continue
        (ra, sa), (rb, sb) = sides
        try:
            va, vb = row_image_values(sa, c.metric, sets), row_image_values(sb, c.metric, sets)
        except ValueError as e:
            out.append({**res, "verdict": NOT_MEASURED, "reason": str(e)})
            continue
        ids = [i for i in va if i in vb]
        res.update(a=_side(ra, sa), b=_side(rb, sb), images=len(ids))
        if not ids:
            out.append({**res, "verdict": NOT_MEASURED, "reason": f"rows {c.a} and {c.b} share no test image"})
            continue
        a = np.array([va[i] for i in ids])
        b = np.array([vb[i] for i in ids])
        iv = paired_interval(a, b, bootstrap)
        res["a"]["mean"], res["b"]["mean"] = float(a.mean()), float(b.mean())
        res.update(difference=iv.mean, low=iv.low, high=iv.high, method=iv.method,
                   verdict=verdict(iv.low, iv.high, c.direction, c.margin))
        out.append(res)
    return out


# ---------------------------------------------------------------------------- writing
def _f(v: float | None) -> str:
    return "—" if v is None else f"{v:+.3f}" if v != 0 else "0.000"


def _sign(c: Mapping[str, Any]) -> str:
    rel = ">" if c["direction"] == "higher" else "<"
    m = c.get("margin") or 0.0
    if m:
        rel = "≥" if c["direction"] == "higher" else "≤"
        return f"{rel} B {'-' if c['direction'] == 'higher' else '+'} {m:g}"
    return f"{rel} B"


def claims_markdown(results: Sequence[Mapping[str, Any]], bootstrap: BootstrapParams, experiment: str) -> str:
    """``claims.md``: one table of every claim, then how to read it and each claim's note."""
    level = f"{bootstrap.confidence * 100:g} %"
    lines = [
        "# The paper's claims at this scale", "",
        f"_From the current evaluation runs of MLflow experiment `{experiment}` (the runs the tables read). "
        f"Each image's metric is averaged over the claim's test sets and the row's training seeds; A − B is the "
        f"mean over the images both rows were scored on, with its paired bootstrap {level} interval "
        f"({bootstrap.resamples} resamples of the image ids, {bootstrap.method}, seed {bootstrap.seed})._", "",
        f"| Claim | Table | A | B | Claimed | Metric | Seeds A/B | Images | A | B | A − B | {level} interval | Verdict |",
        "|:---|:---|:---|:---|:---:|:---|:---:|---:|---:|---:|---:|:---:|:---|",
    ]
    for c in results:
        a, b = c.get("a") or {}, c.get("b") or {}
        measured = "difference" in c
        cells = [
            c["claim"], c["table"], a.get("name") or "—", b.get("name") or "—", f"A {_sign(c)}", c["metric"],
            f"{a.get('seeds', '—')}/{b.get('seeds', '—')}" if a else "—",
            str(c.get("images", "—")),
            f"{a['mean']:.3f}" if measured else "—", f"{b['mean']:.3f}" if measured else "—",
            _f(c.get("difference")) if measured else "—",
            f"[{c['low']:+.3f}, {c['high']:+.3f}]" if measured else "—",
            f"**{c['verdict']}**" if c["verdict"] in ("holds", "reversed") else c["verdict"],
        ]
        lines.append("| " + " | ".join(str(x).replace("|", r"\|") for x in cells) + " |")
    lines += [
        "", "## How to read the verdicts", "",
        f"- **holds**: the whole {level} interval of A − B lies on the claimed side (beyond the margin, for a "
        "claim that a change costs little): at this scale the data support the claim.",
        f"- **reversed**: the whole interval lies on the other side: at this scale the opposite is true.",
        "- **not resolved at this scale**: the interval contains the line: these images and seeds cannot tell; "
        "it says nothing either way about the paper's scale.",
        f"- **{NOT_MEASURED}**: a row has no current run, or its run holds no per-image scores (the reason is below).",
        "- A row with one training seed has an interval over images only: it leaves out how much another "
        "training of the same row would differ. Seeds A/B says how many trainings each side averages.",
        "",
    ]
    notes = [(c["name"], c.get("note"), c.get("reason")) for c in results if c.get("note") or c.get("reason")]
    if notes:
        lines += ["## Notes", ""]
        for name, note, reason in notes:
            text = " ".join(t for t in (note, f"Not measured: {reason}." if reason else "") if t)
            lines.append(f"- `{name}`: {text}")
        lines.append("")
    return "\n".join(lines)


def claims_json(results: Sequence[Mapping[str, Any]], bootstrap: BootstrapParams, experiment: str) -> dict[str, Any]:
    from dataclasses import asdict

    counts = {v: sum(c["verdict"] == v for c in results) for v in dict.fromkeys(c["verdict"] for c in results)}
    return {"experiment": experiment, "bootstrap": asdict(bootstrap), "verdicts": counts, "claims": list(results)}
