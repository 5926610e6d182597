"""What every stage's command line does with bad input: one ``error: ...`` line on stderr and
exit status 2 (docs/cli.md), instead of a traceback."""

from __future__ import annotations

import sys
from typing import Callable

from sketch2minsurf.settings import load_section, read_params

__all__ = ["run_stage", "read_params", "load_section"]


def run_stage(body: Callable[[], object], errors: tuple[type[BaseException], ...] = (ValueError,)) -> int:
    """Run a stage's body; ``errors`` (bad params or data) become one line and status 2."""
    try:
        body()
    except errors as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    return 0
