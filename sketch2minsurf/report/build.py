"""The report, start to end: settings from params, runs from MLflow, tables, files.

1. :func:`report_settings` finds the store and experiment (``evaluate.tracking`` of params.yaml,
   or given), the test-set order (``evaluate.test_sets``), the held-out sets reported after the
   overall score (``evaluate.held_out``) and the tables (``report.tables``).
2. :func:`build_report` reads the runs (:func:`.store.read_rows`), builds the tables and renders
   them; with ``out_dir`` it writes ``ablation.md/.tex/.png``, ``architectures.md/.tex/.png`` and
   ``report.json`` (every file atomically) and returns the Markdown that the CLI prints.
3. with claims in the params (``claims``), :func:`build_report` writing Markdown into a folder also
   measures each on the same current runs (:mod:`.claims`) and writes ``claims.md`` and ``claims.json``;
4. :func:`publish_markdown` reads the written Markdown back for the Prefect artifact.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from ..intervals import BootstrapParams
from ..io import atomic_write_bytes, atomic_write_text
from .render import bar_chart_png, latex_table, markdown_table
from .store import StoreRead, read_rows, resolve_tracking_uri
from .table import TABLES, Table, ablation_table, architecture_table, ordered_test_sets, test_set_table

__all__ = ["ReportSettings", "report_settings", "build_report", "report_notes", "publish_markdown", "FORMATS", "FILES"]

FORMATS = ("md", "tex", "png")
# table -> file stem in the out folder
FILES = {"ablation": "ablation", "architecture": "architectures"}
CLAIMS = "claims"
_TITLES = {
    "ablation": "Ablation of the model settings (mean over the test sets)",
    "architecture": "Single-stage against two-stage (+Reward) training per architecture (mean over the test sets)",
}


@dataclass(frozen=True)
class ReportSettings:
    tracking_uri: str
    experiment: str
    tables: tuple[str, ...] = TABLES
    test_sets: tuple[str, ...] = ()
    held_out: tuple[str, ...] = ()
    # {row key: params hash} of the params file, in its order (.state.expected_rows); None: no
    # params file, every active run is read
    expected: dict[str, str] | None = None
    # the params' claims (.claims.load_claims) and the bootstrap of their intervals
    claims: tuple = ()
    bootstrap: BootstrapParams = BootstrapParams()


def _choices(values: Sequence[str], allowed: Sequence[str], what: str) -> tuple[str, ...]:
    bad = [v for v in values if v not in allowed]
    if bad or not values:
        raise ValueError(f"{what} = {list(values)!r}: use one or more of {', '.join(allowed)}")
    return tuple(dict.fromkeys(values))


def report_settings(params_path: str | Path | None = "params.yaml", tracking_uri: str | None = None,
                    experiment: str | None = None, tables: Sequence[str] | None = None) -> ReportSettings:
    """Where the runs are and what to build: options override params.yaml's sections.

    A relative ``sqlite:///`` URI from params is taken relative to the params file's folder (the
    repository root, where DVC runs the stages); one given as an option, to the working folder.
    The params file may be missing only when both ``tracking_uri`` and ``experiment`` are given.
    """
    from ..settings import read_params

    data: dict[str, Any] = {}
    path = Path(params_path) if params_path is not None else None
    if path is not None and path.is_file():
        data = read_params(path)
    elif tracking_uri is None or experiment is None:
        raise ValueError(f"{path}: no such params file; pass --params PATH, or both --tracking-uri and --experiment")
    evaluate = data.get("evaluate") or {}
    tracking = evaluate.get("tracking") or {}
    if tracking_uri is None:
        if "uri" not in tracking:
            raise ValueError(f"{path}: no evaluate.tracking.uri; add it (see the project's params.yaml) or pass --tracking-uri")
        from sketch2minsurf.evaluation.provenance import store_root

        # in a DVC experiment's temporary copy, the store of the project's root (as the stages log)
        tracking_uri = resolve_tracking_uri(str(tracking["uri"]), store_root() or path.resolve().parent)
    else:
        tracking_uri = resolve_tracking_uri(tracking_uri)
    if experiment is None:
        if "experiment" not in tracking:
            raise ValueError(f"{path}: no evaluate.tracking.experiment; add it or pass --experiment")
        experiment = str(tracking["experiment"])
    if tables is None:
        tables = (data.get("report") or {}).get("tables") or list(TABLES)
    from .claims import load_claims
    from .state import expected_rows

    return ReportSettings(
        claims=load_claims(data), bootstrap=BootstrapParams.from_dict(evaluate.get("bootstrap")),
        tracking_uri=tracking_uri, experiment=experiment,
        tables=_choices(list(tables), TABLES, "report.tables"),
        test_sets=tuple(str(s) for s in evaluate.get("test_sets") or ()),
        held_out=tuple(str(s) for s in evaluate.get("held_out") or ()),
        expected=expected_rows(data) if data.get("rows") or data.get("baselines") else None,
    )


def _tick(table: Table) -> list[str]:
    col = [c.key for c in table.columns]
    if table.name == "architecture":
        return [f"{r[col.index('architecture')]}\n{r[col.index('row')]}" for r in table.rows]
    return [str(r[0]).rsplit(" (", 1)[-1].rstrip(")") for r in table.rows]  # the row's name


def build_report(settings: ReportSettings, out_dir: str | Path | None = None,
                 formats: Sequence[str] = FORMATS) -> dict[str, Any]:
    """Read the runs and build the tables; write the files when ``out_dir`` is given.

    Returns ``{"markdown": str (every built table), "tables": {name: Table}, "store": StoreRead,
    "files": [paths written], "empty": [tables with no rows]}``. No evaluation run at all, or no
    row for any selected table, raises ValueError naming the experiment and the fix.
    """
    formats = _choices(list(formats), FORMATS, "formats")
    from .state import StateSelection, current_rows

    store: StoreRead = read_rows(settings.tracking_uri, settings.experiment)
    selection = (current_rows(store.rows, settings.expected) if settings.expected is not None
                 else StateSelection(list(store.rows)))
    rows = selection.rows
    seen = ordered_test_sets(rows, settings.test_sets)
    # Held-out sets get columns of their own after Overall, not a place among the test sets.
    test_sets = [s for s in seen if s not in settings.held_out]
    held_out = [s for s in settings.held_out if s in seen]
    builders = {"ablation": ablation_table, "architecture": architecture_table}
    tables, empty = {}, []
    for name in settings.tables:
        t = builders[name](rows)
        if t.rows:
            tables[name] = t
        else:
            empty.append(name)
    if not tables:
        raise ValueError(
            f"MLflow experiment {settings.experiment!r} at {settings.tracking_uri} has {len(store.rows)} evaluation "
            f"run(s) but none of the current params tagged for the {' or '.join(settings.tables)} table (tag s2ms.tables; "
            f"{len(selection.stale)} stale, {len(selection.unknown)} of rows params does not name); "
            "run `dvc repro` (or the evaluate stages) first")

    docs: dict[str, str] = {}
    left_out = _left_out_markdown(selection)
    for name, t in tables.items():
        detail = test_set_table(t, rows, test_sets, held_out)
        docs[name] = (f"# {_TITLES[name]}\n\n"
                      f"_From MLflow experiment `{settings.experiment}`: {len(t.rows)} rows, one active run each, "
                      f"all made by the current params._\n\n"
                      + left_out + markdown_table(t, heading=None) + "\n" + markdown_table(detail))
    markdown = "\n".join(docs.values())

    files: list[str] = []
    if out_dir is not None:
        out = Path(out_dir)
        for name, t in tables.items():
            stem = out / FILES[name]
            if "md" in formats:
                files.append(str(atomic_write_text(stem.with_suffix(".md"), docs[name])))
            if "tex" in formats:
                detail = test_set_table(t, rows, test_sets, held_out)
                tex = (f"% Built by `s2ms table` from MLflow experiment {settings.experiment}; "
                       "needs \\usepackage{booktabs,graphicx}.\n"
                       + latex_table(t, _TITLES[name] + ". " + " ".join(t.notes), f"tab:s2ms_{name}") + "\n"
                       + latex_table(detail, f"{_TITLES[name]}: Evaluation Score per test set.",
                                     f"tab:s2ms_{name}_test_sets"))
                files.append(str(atomic_write_text(stem.with_suffix(".tex"), tex)))
            if "png" in formats:
                png = bar_chart_png(t, _TITLES[name], _tick(t))
                files.append(str(atomic_write_bytes(stem.with_suffix(".png"), png)))
        report = {
            "experiment": settings.experiment, "tracking_uri": settings.tracking_uri, "test_sets": test_sets,
            "held_out": held_out,
            "tables": {name: t.row_keys for name, t in tables.items()}, "empty_tables": empty,
            "rows": [r.to_dict() for r in rows], "skipped_runs": store.skipped,
            "stale_rows": selection.stale, "missing_rows": selection.missing, "unknown_runs": selection.unknown,
        }
        files.append(str(atomic_write_text(out / "report.json", json.dumps(report, indent=2) + "\n")))
        # The score per row for `dvc plots show` (dvc.yaml's top-level plots), in params order.
        lines = ["row,name,score"] + [f"{r.key},{r.name.replace(',', ' ')},{r.metric('score')}" for r in rows
                                      if r.metric("score") is not None]
        files.append(str(atomic_write_text(out / "scores.csv", "\n".join(lines) + "\n")))
    claims = None
    if settings.claims and out_dir is not None and "md" in formats:  # claims.md and claims.json, with the Markdown
        from .claims import claims_json, claims_markdown, measure_claims

        results = measure_claims(settings.claims, rows, settings.tracking_uri, settings.test_sets or test_sets,
                                 settings.bootstrap)
        claims = {"markdown": claims_markdown(results, settings.bootstrap, settings.experiment),
                  "json": claims_json(results, settings.bootstrap, settings.experiment)}
        if out_dir is not None:
            files.append(str(atomic_write_text(Path(out_dir) / f"{CLAIMS}.md", claims["markdown"])))
            files.append(str(atomic_write_text(Path(out_dir) / f"{CLAIMS}.json",
                                               json.dumps(claims["json"], indent=2) + "\n")))
    return {"markdown": markdown, "tables": tables, "store": store, "files": files, "empty": empty,
            "selection": selection, "claims": claims}


def _left_out_markdown(selection) -> str:
    """A list of the rows the tables leave out (stale runs, rows with no run), or nothing."""
    notes = selection.notes()
    return ("**Left out of this table:**\n\n" + "".join(f"- {n}\n" for n in notes) + "\n") if notes else ""


def report_notes(result: dict[str, Any]) -> list[str]:
    """One line per thing the user should know that is not an error: skipped runs, duplicates,
    tables with no rows."""
    store: StoreRead = result["store"]
    notes = [f"note: skipped run {s['run_id']}: {s['reason']}" for s in store.skipped]
    if result.get("selection") is not None:
        notes += [f"note: {n}" for n in result["selection"].notes()]
    notes += [f"note: row {r.key} has {len(r.superseded)} older active run(s) ({', '.join(r.superseded)}); "
              f"read the newest, {r.run_id}" for r in store.rows if r.superseded]
    notes += [f"note: no evaluation run is tagged for the {name} table; not built" for name in result["empty"]]
    return notes


def publish_markdown(out_dir: str | Path) -> str:
    """The report's Markdown for a Prefect artifact: ``ablation.md``, then ``architectures.md`` and
    ``claims.md`` if written. Raises ValueError when the report was not built into ``out_dir``."""
    out = Path(out_dir)
    parts = [(out / f"{stem}.md") for stem in (*FILES.values(), CLAIMS)]
    found = [p.read_text(encoding="utf-8") for p in parts if p.is_file()]
    if not found:
        raise ValueError(f"{out}: no ablation.md or architectures.md; run the report stage "
                         "(`python -m tasks.report --params params.yaml --out reports`) first")
    return "\n".join(found)


#: ``s2ms.kind`` of the report stage's MLflow run.
REPORT_KIND = "report"


def report_experiment(experiment: str) -> str:
    """The experiment of the report's run: beside the evaluation experiment, not in it, so that
    every run there stays one row's evaluation."""
    return f"{experiment}-report"


def log_report_run(settings: ReportSettings, result: dict[str, Any]) -> str:
    """Log the report as one MLflow run (``s2ms.kind=report``) of :func:`report_experiment`
    (``s2ms-eval-report``; artifacts beside the evaluation experiment's): every written file as an
    artifact, each measured claim's difference and interval as metrics
    (``claim.<name>.difference``, ``.low``, ``.high``) and its verdict as a tag
    (``s2ms.claim.<name>``); then delete the earlier ACTIVE report runs, so the UI shows the
    report of the current state alone. Returns the run id."""
    from urllib.parse import urlparse
    from urllib.request import url2pathname

    from mlflow.entities import Metric, ViewType

    from sketch2minsurf.evaluation.provenance import dvc_experiment, git_commit
    from sketch2minsurf.training.tracking import ensure_experiment

    from .store import _mlflow_client

    client = _mlflow_client(settings.tracking_uri)
    source = client.get_experiment_by_name(settings.experiment)
    if source is None:
        raise ValueError(f"no MLflow experiment {settings.experiment!r} at {settings.tracking_uri} to log the report beside")
    name = report_experiment(settings.experiment)
    where = urlparse(source.artifact_location or "")
    if where.scheme == "file":
        artifacts = Path(url2pathname(where.path)).parent / name
        exp = client.get_experiment(ensure_experiment(settings.tracking_uri, name, str(artifacts)))
    else:  # a tracking server's artifact store: where it puts a new experiment's
        from sketch2minsurf.training.tracking import CLASSIC_KIND, EXPERIMENT_KIND_TAG

        exp = client.get_experiment_by_name(name) or client.get_experiment(
            client.create_experiment(name, tags={EXPERIMENT_KIND_TAG: CLASSIC_KIND}))
    claims = (result.get("claims") or {}).get("json", {}).get("claims", [])
    tags = {"s2ms.kind": REPORT_KIND, "s2ms.git_commit": git_commit(), "s2ms.dvc_exp": dvc_experiment(),
            **{f"s2ms.claim.{c['name']}": c["verdict"] for c in claims}}
    earlier = client.search_runs([exp.experiment_id], filter_string=f"tags.`s2ms.kind` = '{REPORT_KIND}'",
                                 run_view_type=ViewType.ACTIVE_ONLY)
    run = client.create_run(exp.experiment_id, run_name="report", tags=tags)
    rid = run.info.run_id
    try:
        import time

        now = int(time.time() * 1000)
        metrics = [Metric(f"claim.{c['name']}.{k}", float(c[k]), now, 0) for c in claims
                   for k in ("difference", "low", "high") if c.get(k) is not None]
        if metrics:
            client.log_batch(rid, metrics=metrics)
        for path in result.get("files") or ():
            client.log_artifact(rid, str(path))
        client.set_terminated(rid, "FINISHED")
    except BaseException:
        client.delete_run(rid)  # no half-logged report; the previous one stays
        raise
    for r in earlier:
        client.delete_run(r.info.run_id)
    return rid
