"""``s2ms decode``: the decoder's command, registered on the main app by ``sketch2minsurf.cli``.

The function is a thin shell over :func:`~sketch2minsurf.decoder.api.decode` and
:func:`~sketch2minsurf.decoder.api.write_outputs`: it turns bad input into one ``error: ...``
line on stderr and exit status 2 (docs/cli.md), and prints a one-line summary on success.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from .config import DEFAULT_CONFIG

__all__ = ["decode_command"]


def decode_command(
    skeleton: Path = typer.Argument(..., help="skeleton JSON file (docs/skeleton.md)"),
    out: Path = typer.Option(..., "-o", "--out", help="output folder"),
    alpha: float = typer.Option(DEFAULT_CONFIG.alpha, "--alpha", help="skeletal constraint, cross-sections >= alpha x size"),
    thickness: Optional[float] = typer.Option(
        None, "--thickness", help="shell thickness (default: 0.1 x the smallest size)"
    ),
    format: List[str] = typer.Option(
        [], "--format", "-f", help="extra formats: obj, glb, stl, 3dm (repeat or comma-separate)"
    ),
    preview: Optional[Path] = typer.Option(None, "--preview", help="also render a PNG preview here"),
    resolution: Optional[int] = typer.Option(
        None, "--resolution", help="grid cells along the longest side (default from the sizes)"
    ),
    repair: bool = typer.Option(
        False, "--repair", help="change a skeleton the decoder refuses as little as it takes (report.json lists the changes)"
    ),
) -> None:
    """Decode SKELETON into surface.ply, solid.ply and report.json in OUT (docs/decoder.md).

    With --repair a skeleton the decoder refuses is changed as little as it takes to be accepted
    (sizes filled or shrunk, coincident nodes merged or moved apart, crossing pipes separated);
    report.json lists every change under "repair" (empty when nothing changed; docs/repair.md).
    """
    from .api import decode, parse_formats, write_outputs
    from .pipes import DecodeError

    try:
        parse_formats(format)  # reject a bad --format before the slow part
        if repair:
            result = _decode_repaired(skeleton, alpha, thickness, resolution)
        else:
            result = decode(
                skeleton, alpha=alpha, thickness=thickness, resolution=resolution, progress=sys.stderr.isatty()
            )
        write_outputs(result, out, format, preview=preview)
    except DecodeError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from e
    except OSError as e:
        typer.echo(f"error: cannot write to {out}: {e}", err=True)
        raise typer.Exit(2) from e
    r = result.report
    fixed = f", {len(r['repair'])} repair(s)" if repair else ""
    typer.echo(
        f"{out}: genus {r['genus']}, {r['boundary_loops']} boundary loop(s), area {r['area']:.4g}, "
        f"relaxation {r['relaxation']['stopped']} after {r['relaxation']['iterations']} steps, "
        f"solid {'watertight' if r['solid']['watertight'] else 'NOT watertight'}{fixed}, {r['seconds']:.2f} s"
    )


def _decode_repaired(path: Path, alpha: float, thickness: Optional[float], resolution: Optional[int]):
    """The skeleton file read, its impossible edges dropped, repaired and decoded."""
    from ..skeleton import SkeletonError, read_json_file
    from .api import as_skeleton
    from .pipes import DecodeError
    from .repair import clean_edges, decode_repaired

    try:
        obj = read_json_file(path)
    except SkeletonError as e:
        raise DecodeError(str(e)) from e
    obj, dropped = clean_edges(obj)
    try:
        sk = as_skeleton(obj)
    except DecodeError as e:
        raise DecodeError(f"{path}: {e}") from e
    result, _ = decode_repaired(sk, alpha, thickness, resolution=resolution, progress=sys.stderr.isatty())
    result.report["repair"] = [a.to_dict() for a in dropped] + result.report["repair"]
    return result
