"""``s2ms table``: the ablation and architecture tables from MLflow, registered by ``sketch2minsurf.cli``.

Prints the Markdown on stdout; with ``--out DIR`` also writes the Markdown, LaTeX and PNG files
and ``report.json`` there (:func:`~sketch2minsurf.report.build.build_report`). Bad input or an
empty store is one ``error: ...`` line on stderr and exit status 2.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import typer

__all__ = ["table_command"]

#: MLflow's HTTP client settings the command sets unless the environment already does: an
#: unreachable tracking server is one error within seconds, not minutes of retries
#: (MLflow's own defaults are 7 retries with backoff and a 120 s timeout per request).
HTTP_DEFAULTS = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0", "MLFLOW_HTTP_REQUEST_TIMEOUT": "5"}


def table_command(
    params: Path = typer.Option(Path("params.yaml"), "--params", help="params.yaml with evaluate.tracking and report"),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri", help="MLflow store (default: evaluate.tracking.uri)"),
    experiment: Optional[str] = typer.Option(None, "--experiment", help="MLflow experiment (default: evaluate.tracking.experiment)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="also write the files into this folder"),
    fmt: Optional[str] = typer.Option(None, "--format", help="files to write with --out: md, tex, png or all (default all)"),
    table: str = typer.Option("all", "--table", help="ablation, architecture or all (all: params' report.tables)"),
) -> None:
    """The ablation and architecture tables, rebuilt from the MLflow evaluation runs alone."""
    from .build import FORMATS, build_report, report_notes, report_settings
    from .table import TABLES

    def fail(message: str) -> None:
        typer.echo(f"error: {' '.join(str(message).split())}", err=True)
        raise typer.Exit(2)

    if table not in (*TABLES, "all"):
        fail(f"--table {table!r}: use ablation, architecture or all")
    if fmt is not None and fmt not in (*FORMATS, "all"):
        fail(f"--format {fmt!r}: use md, tex, png or all")
    if fmt is not None and out is None:
        fail("--format chooses the files written with --out DIR; add --out")
    for key, value in HTTP_DEFAULTS.items():
        os.environ.setdefault(key, value)
    try:
        settings = report_settings(params, tracking_uri, experiment, None if table == "all" else [table])
        uri = settings.tracking_uri
        try:
            result = build_report(settings, out, FORMATS if fmt in (None, "all") else [fmt])
        except Exception as e:
            from mlflow.exceptions import MlflowException
            from requests.exceptions import RequestException

            if not isinstance(e, (MlflowException, RequestException)):
                raise
            message = " ".join(str(getattr(e, "message", e)).split())
            if len(message) > 300:
                message = message[:299] + "\u2026"
            fail(f"cannot read the MLflow store {uri!s}: {message}; check --tracking-uri "
                 "(sqlite:///PATH, or the http(s):// address of a running tracking server)")
    except ValueError as e:
        fail(str(e))
    except OSError as e:
        fail(f"cannot write the report to {out}: {e}")
    for line in report_notes(result):
        typer.echo(line, err=True)
    typer.echo(result["markdown"], nl=False)
    if out is not None:
        typer.echo(f"wrote {len(result['files'])} files to {out}", err=True)
