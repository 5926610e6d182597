"""How long each part of a `dvc repro` took, read from its log.

Every stage ends with one line ``<stage> <key>: made <out>: ... (<seconds> s)`` (tasks/_cli.py),
and ``scripts/repro.sh`` ends with ``dvc repro finished in <seconds> s``. This sums the stages'
own seconds per part (renders, base models, trainings, ...), lists the slowest stages, and
compares the sum with the whole run's wall time (the difference is DVC's own work and each
stage's process start before its first line)::

    bash scripts/repro.sh > repro.log 2>&1
    python -m benchmarks.repro_times repro.log
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import defaultdict
from pathlib import Path

#: ``<stage>[ <key>]: made ... (<seconds> s)`` at the end of a line.
MADE = re.compile(r"^(?P<stage>[a-z_]+)(?: (?P<key>[A-Za-z0-9_.-]+))?: made .*\((?P<s>[0-9.]+) s\)\s*$")
RUNNING = re.compile(r"^Running stage '(?P<name>[^']+)':")
FINISHED = re.compile(r"^dvc repro finished in (?P<s>[0-9]+) s")


def read_log(path: Path) -> dict:
    """Per stage its seconds; the stages DVC ran; the whole run's seconds (None if not in the log)."""
    stages: dict[str, float] = {}
    ran: list[str] = []
    total = None
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        if m := RUNNING.match(line):
            ran.append(m["name"])
        elif m := MADE.match(line):
            name = m["stage"] + (f"@{m['key']}" if m["key"] else "")
            stages[name] = float(m["s"])
        elif m := FINISHED.match(line):
            total = float(m["s"])
    return {"stages": stages, "ran": ran, "total": total}


def parts(stages: dict[str, float]) -> dict[str, tuple[int, float]]:
    """Stage count and seconds per part (the stage name before ``@``), in order of first appearance."""
    out: dict[str, list] = defaultdict(lambda: [0, 0.0])
    for name, s in stages.items():
        p = out[name.split("@", 1)[0]]
        p[0] += 1
        p[1] += s
    return {k: (n, s) for k, (n, s) in out.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", type=Path, help="the output of `bash scripts/repro.sh` (or `dvc repro`)")
    ap.add_argument("--slowest", type=int, default=8, help="how many of the slowest stages to list")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    a = ap.parse_args(argv)
    if not a.log.is_file():
        print(f"error: {a.log}: no such log; save one with `bash scripts/repro.sh > repro.log 2>&1`", file=sys.stderr)
        return 2
    got = read_log(a.log)
    if not got["stages"]:
        print(f"error: {a.log}: no stage's 'made ... (N s)' line; is it the log of a `dvc repro` of this project?",
              file=sys.stderr)
        return 2
    by_part = parts(got["stages"])
    summed = sum(s for _, s in by_part.values())
    print(f"{len(got['ran'])} stages ran, {len(got['stages'])} with a 'made' line; their own seconds, per part:")
    for name, (n, s) in by_part.items():
        print(f"  {name:<20} {n:>3} stage(s) {s:>8.1f} s  {s / 60:>6.1f} min  {100 * s / summed:>5.1f} %")
    print(f"  {'sum':<20} {len(got['stages']):>3}          {summed:>8.1f} s  {summed / 60:>6.1f} min")
    if got["total"] is not None:
        print(f"whole run {got['total']:.0f} s ({got['total'] / 60:.1f} min); outside the stages' own lines "
              f"(DVC, process starts): {got['total'] - summed:.0f} s")
    print("slowest stages:")
    for name, s in sorted(got["stages"].items(), key=lambda kv: -kv[1])[: a.slowest]:
        print(f"  {name:<40} {s:>8.1f} s")
    if a.json:
        from sketch2minsurf.io import atomic_write_text

        atomic_write_text(a.json, json.dumps({"log": str(a.log), "total_s": got["total"], "stages": got["stages"],
                                              "parts": {k: {"stages": n, "seconds": s} for k, (n, s) in by_part.items()}},
                                             indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
