"""What every stage's command line does with bad input: one ``error: ...`` line on stderr and
exit status 2 (SPEC section 7), instead of a traceback."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable

__all__ = ["run_stage", "read_params", "load_section"]


def read_params(path: str | Path, *required: str) -> dict[str, Any]:
    """The whole params file, with each of the ``required`` top-level sections present.

    A missing file, a YAML syntax error, a file that is not a mapping or a missing section
    raises :class:`ValueError` naming the file and the fix (``run_stage`` prints it as one line).
    """
    import yaml

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{p}: no such params file; pass --params PATH") from None
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        raise ValueError(f"{p}: not valid YAML{at}; fix the file (compare with the project's params.yaml)") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ValueError(f"{p}: the params file must be a mapping of sections, got {type(data).__name__}")
    for section in required:
        if section not in data:
            raise ValueError(f"{p}: no '{section}' section; add one (see the project's params.yaml)")
    return data


def load_section(path: str | Path, section: str) -> dict[str, Any]:
    """One top-level section of a params file (empty when the section is empty)."""
    return read_params(path, section)[section] or {}


def run_stage(body: Callable[[], object], errors: tuple[type[BaseException], ...] = (ValueError,)) -> int:
    """Run a stage's body; ``errors`` (bad params or data) become one line and status 2."""
    try:
        body()
    except errors as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    return 0
