"""The ``s2ms`` command line (docs/cli.md).

Every command exits 0 on success and 2 on bad input, with a one-line reason on stderr. Commands
that belong to heavier parts of the system (the decoder, the renderer) import them only when
called, so ``s2ms score`` starts quickly and never loads torch.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, NoReturn, Optional

import typer

from .description import VERSIONS, describe, parse
from .scoring import score_batch
from .io import atomic_write_text
from .skeleton import MAX_FILE_BYTES, Skeleton, SkeletonError

#: Largest .jsonl batch read by ``s2ms score`` (docs/cli.md); each line is a skeleton or a
#: description, so each line is also held to the skeleton file limit.
MAX_BATCH_BYTES = 256 * 1024 * 1024

app = typer.Typer(
    name="s2ms",
    help="Sketch2MinSurf: sketches to skeletons to editable minimal surfaces.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

_JSONL_SUFFIXES = {".jsonl", ".ndjson"}


def fail(message: str) -> NoReturn:
    """Print a one-line error to stderr and exit with status 2."""
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(2)


def _read_text(path: Path, limit: int = MAX_FILE_BYTES) -> str:
    """The file's text, refused before reading when it is over ``limit`` bytes."""
    if str(path) == "-":
        text = sys.stdin.read(limit + 1)
        if len(text) > limit:
            fail(f"stdin: more than {limit / 1e6:.1f} MB of input; give a smaller file")
        return text
    try:
        size = path.stat().st_size
        if size > limit:
            fail(f"{path}: file too large ({size / 1e6:.1f} MB; at most {limit / 1e6:.1f} MB)")
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        fail(f"{path}: no such file")
    except IsADirectoryError:
        fail(f"{path}: is a directory, expected a file")
    except (OSError, UnicodeDecodeError) as e:
        fail(f"{path}: cannot read ({e})")


def _limit(path: Path) -> int:
    return MAX_BATCH_BYTES if path.suffix.lower() in _JSONL_SUFFIXES else MAX_FILE_BYTES


def _lines(path: Path, text: str) -> list[str]:
    lines = text.split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    for i, line in enumerate(lines, 1):
        if not line.strip():
            fail(f"{path}:{i}: empty line; write null for a missing prediction")
    return lines


def _read_predictions(path: Path) -> list[Any]:
    """Prediction entries: JSON values, or raw model text where a line is not JSON."""
    text = _read_text(path, _limit(path))

    def entry(s: str) -> Any:
        if len(s) > MAX_FILE_BYTES:
            return s  # the parser refuses it as too long, without building a huge object first
        try:
            return json.loads(s)
        except (ValueError, RecursionError):
            return s  # raw model output: the parser will say what is wrong with it

    if path.suffix.lower() in _JSONL_SUFFIXES:
        return [entry(line) for line in _lines(path, text)]
    return [entry(text)]


def _read_ground_truth(path: Path) -> list[Skeleton]:
    text = _read_text(path, _limit(path))
    chunks = (
        [(f"{path}:{i}", line) for i, line in enumerate(_lines(path, text), 1)]
        if path.suffix.lower() in _JSONL_SUFFIXES
        else [(str(path), text)]
    )
    out = []
    for where, chunk in chunks:
        if len(chunk) > MAX_FILE_BYTES:
            fail(f"{where}: ground truth line too large ({len(chunk) / 1e6:.1f} MB; at most {MAX_FILE_BYTES / 1e6:.1f} MB)")
        try:
            out.append(Skeleton.from_dict(json.loads(chunk)))
        except RecursionError:
            fail(f"{where}: ground truth JSON nested too deeply; a skeleton nests three levels")
        except ValueError as e:  # JSONDecodeError and SkeletonError are both ValueErrors
            kind = "ground truth is not valid JSON" if isinstance(e, json.JSONDecodeError) else "bad ground truth"
            fail(f"{where}: {kind}: {e}")
    return out


@app.command("score")
def score_command(
    pred: Path = typer.Argument(..., help="Predictions: a skeleton JSON file, or a .jsonl file with one entry per line."),
    gt: Path = typer.Argument(..., help="Ground truth: a skeleton JSON file, or a .jsonl file in the same order."),
    indent: Optional[int] = typer.Option(None, help="Indent the JSON output."),
) -> None:
    """Score predictions against ground truth (docs/metrics.md); JSON on stdout."""
    truths = _read_ground_truth(gt)
    preds = _read_predictions(pred)
    if len(preds) != len(truths):
        fail(f"{pred} has {len(preds)} predictions but {gt} has {len(truths)} ground truths; give one per line, in the same order")
    try:
        result = score_batch(preds, truths)
    except SkeletonError as e:
        fail(f"{gt}: {e}")
    typer.echo(json.dumps(result, indent=indent))


@app.command("parse")
def parse_command(
    text: Path = typer.Argument(..., help="File with raw model output ('-' reads stdin)."),
    version: Optional[str] = typer.Option(None, "--version", "-v", help=f"Dataset version whose frame the text is in: {', '.join(VERSIONS)}."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write the skeleton JSON here instead of stdout."),
) -> None:
    """Parse model output into a canonical skeleton JSON."""
    if version is not None and version not in VERSIONS:
        fail(f"unknown version {version!r}; use one of {', '.join(VERSIONS)}")
    result = parse(_read_text(text), version)
    if not result.ok or result.skeleton is None:
        fail(result.label)
    if out is None:
        typer.echo(result.skeleton.to_json())
    else:
        try:
            result.skeleton.save(out)
        except OSError as e:
            fail(f"{out}: cannot write the skeleton ({e.strerror or e}); give a writable file path")


@app.command("describe")
def describe_command(
    skeleton: Path = typer.Argument(..., help="Skeleton JSON file (camera frame)."),
    version: str = typer.Option("v4", "--version", "-v", help=f"Dataset version: {', '.join(VERSIONS)}."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write the description here instead of stdout."),
) -> None:
    """Write the description of a skeleton for a dataset version (what the model learns to say)."""
    if version not in VERSIONS:
        fail(f"unknown version {version!r}; use one of {', '.join(VERSIONS)}")
    try:
        text = describe(Skeleton.load(skeleton), version)
    except SkeletonError as e:
        fail(str(e))
    if out is None:
        typer.echo(text)
    else:
        try:
            atomic_write_text(out, text + "\n")
        except OSError as e:
            fail(f"{out}: cannot write the description ({e.strerror or e}); give a writable file path")


def _register_heavy_commands() -> None:
    # The decoder, the renderer and the training diagnostic keep their options beside their code;
    # their modules import the heavy libraries only when a command runs.
    from .decoder.cli import decode_command
    from .evaluation.cli import learning_check_command, predict_command
    from .render.cli import render_command
    from .report.cli import table_command
    from .studio.cli import studio_command

    app.command("decode")(decode_command)
    app.command("render")(render_command)
    app.command("learning-check")(learning_check_command)
    app.command("predict")(predict_command)
    app.command("table")(table_command)
    app.command("studio")(studio_command)


_register_heavy_commands()


def main() -> None:  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
