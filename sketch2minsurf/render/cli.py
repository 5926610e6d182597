"""``s2ms render``: one image of a camera-frame skeleton's decoded surface.

The main app, :mod:`sketch2minsurf.cli`, registers :func:`render_command`; it is kept here so the
renderer's options live beside the renderer. The skeleton is taken as already in the camera
frame and drawn with exactly the camera-frame camera: a node at (x, y) lands on pixel column
(x + 1) / 2 x 749 and row (1 - y) / 2 x 749 of the 750 x 750 image.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import ALL_MODES as MODES

__all__ = ["render_command"]


def _fail(message: str) -> None:
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(2)


def render_command(
    skeleton: Path = typer.Argument(..., help="skeleton JSON in the camera frame (x, y in [-1, 1] span the image)"),
    out: Path = typer.Option(..., "-o", "--out", help="PNG file to write (750 x 750 grayscale; RGB for freehand)"),
    mode: str = typer.Option("overlay", "--mode", help=f"one of: {', '.join(MODES)}"),
    seed: int = typer.Option(0, "--seed", help="seed of the hand-drawn and scan styles"),
    resolution: Optional[int] = typer.Option(None, "--resolution", help="decoder grid cells along the longest side"),
) -> None:
    """Render the decoded surface of SKELETON to a PNG in one of the six modes or the held-out freehand."""
    from ..skeleton import Skeleton, SkeletonError

    if mode not in MODES:
        _fail(f"unknown mode {mode!r}; choose one of {', '.join(MODES)}")
    if seed < 0:
        _fail(f"--seed {seed}: the seed must be >= 0")
    if out.suffix.lower() != ".png":
        _fail(f"{out}: the output must be a .png file")
    try:
        sk = Skeleton.load(skeleton)
    except SkeletonError as e:
        _fail(str(e))
    from ..decoder.pipes import DecodeError
    from . import render_skeleton, save_png

    try:
        images = render_skeleton(sk, (mode,), seed=seed, resolution=resolution)
    except (DecodeError, SkeletonError) as e:
        _fail(f"{skeleton}: cannot decode ({e})")
    except ValueError as e:
        _fail(f"{skeleton}: cannot render ({e})")
    try:
        save_png(out, images[mode])
    except OSError as e:
        _fail(f"{out}: cannot write ({e})")
