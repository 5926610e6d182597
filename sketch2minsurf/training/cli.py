"""Typer commands of the training package, registered on the ``s2ms`` app by ``sketch2minsurf.cli``.

``learning_check_command`` is the diagnostic of the learning check: register it with
``app.command("learning-check")(learning_check_command)`` in ``sketch2minsurf/cli.py``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

__all__ = ["learning_check_command"]


def learning_check_command(
    base_model: Path = typer.Option(..., help="model folder (e.g. data/models/tiny)"),
    dataset: Path = typer.Option(..., help="dataset folder (e.g. data/datasets/v4)"),
    renders: Path = typer.Option(..., help="renders folder holding the ground truth"),
    adapter: Optional[Path] = typer.Option(None, help="LoRA adapter folder (e.g. data/train/v4_2/stage2/adapter)"),
    version: str = typer.Option("v4", help="dataset version"),
    test_file: str = typer.Option("test_overlay.jsonl", help="test file inside the dataset folder"),
    limit: Optional[int] = typer.Option(None, help="first N test records only"),
    max_new_tokens: int = typer.Option(1024, help="generation budget per sample"),
    out: Optional[Path] = typer.Option(None, help="also write the report here (JSON)"),
) -> None:
    """Parse rate, score against the best blind answer, and true- vs shuffled-image loss."""
    from sketch2minsurf.skeleton import atomic_write_text

    from .diagnose import learning_check

    try:
        report = learning_check(base_model, dataset, renders, adapter=adapter, version=version, test_file=test_file,
                                limit=limit, max_new_tokens=max_new_tokens)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from e
    text = json.dumps(report, indent=2)
    if out:
        atomic_write_text(out, text + "\n")
    typer.echo(text)


if __name__ == "__main__":  # python -m sketch2minsurf.training.cli --help
    typer.run(learning_check_command)
