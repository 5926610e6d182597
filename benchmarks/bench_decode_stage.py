"""Benchmark of the ``decode_predictions`` stage on real predicted skeletons, two versions side by side.

Run on demand (it is not a test)::

    .venv/bin/python benchmarks/bench_decode_stage.py --project /work/final3 [--sample 40] [--slowest 10]
        [--retried 0] [--seed 0] [--before HEAD] [--json out.json]

It replays the distinct parsed skeletons of a finished default run (``<project>/data/eval/<row>/
predictions.jsonl``, the skeletons, and ``<project>/data/surfaces/<row>/surfaces.jsonl``, the
seconds that run recorded for each) through
:func:`sketch2minsurf.evaluation.surfaces.decode_skeleton` with the stage's default settings
(``decode_predictions`` section empty: fast settings, retry at the decoder's defaults, repair on),
once with the code of git revision ``--before`` (exported with ``git archive`` into a temporary
folder) and once with this checkout's code. The skeletons are a seeded sample of ``--sample`` of
them plus the ``--slowest`` ones by the recorded seconds and a seeded sample of ``--retried`` of
those the run decoded again at the decoder's defaults (``--all``: every one).

Each version runs in its own worker process (one BLAS/OpenMP thread each); the skeletons go to
the two workers one at a time, alternately first, so both see the same load. Per skeleton the
script records the wall and CPU seconds (``time.process_time`` of the worker) and the verdict
(edge-manifold, watertight, error); it prints, per version, the sum, median, 90th percentile and
maximum of both, the manifold and watertight counts over the distinct skeletons and over the
predictions they stand for (``count``), and every skeleton whose verdict changed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _worker(code: str) -> int:
    """Read ``{"hash", "skeleton"}`` lines on stdin, write one result line each on stdout."""
    sys.path.insert(0, code)
    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams, decode_skeleton
    from sketch2minsurf.skeleton import Skeleton

    params = DecodePredictionsParams.from_dict({})
    print(json.dumps({"ready": True, "code": code}), flush=True)
    for text in sys.stdin:
        job = json.loads(text)
        sk = Skeleton.from_dict(job["skeleton"])
        w, c = time.perf_counter(), time.process_time()
        out, _ = decode_skeleton(sk, params)
        wall, cpu = time.perf_counter() - w, time.process_time() - c
        out.pop("seconds", None)
        print(json.dumps({"hash": job["hash"], "wall": wall, "cpu": cpu, "line": out}, default=str), flush=True)
    return 0


def _skeletons(project: Path) -> tuple[dict[str, dict], dict[str, dict]]:
    """(hash -> skeleton JSON, hash -> {"seconds", "count", "row"} recorded by the run)."""
    sys.path.insert(0, str(ROOT))
    from sketch2minsurf.evaluation.surfaces import _skeleton_key

    recorded: dict[str, dict] = {}
    for f in sorted((project / "data" / "surfaces").glob("*/surfaces.jsonl")):
        for text in f.read_text().splitlines():
            r = json.loads(text)
            old = recorded.setdefault(r["hash"], {"seconds": 0.0, "count": 0, "row": f.parent.name, "retried": None})
            old["seconds"] = max(old["seconds"], float(r["seconds"]))
            old["retried"] = old["retried"] or r.get("retried")
            old["count"] += int(r["count"])
    found: dict[str, dict] = {}
    for f in sorted((project / "data" / "eval").glob("*/predictions.jsonl")):
        for text in f.read_text().splitlines():
            d = json.loads(text)
            if d.get("status") != "ok" or d.get("skeleton") is None:
                continue
            h, sk, _ = _skeleton_key(d)
            if sk is not None and h in recorded and h not in found:
                found[h] = sk.to_dict()
    return found, recorded


def _start(code: str) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "NUMEXPR_NUM_THREADS": "1", "PYTHONPATH": code}
    p = subprocess.Popen([sys.executable, __file__, "--worker", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True, env=env, cwd=code)
    line = p.stdout.readline()
    if not line or not json.loads(line).get("ready"):
        raise SystemExit(f"worker for {code} did not start")
    return p


def _ask(p: subprocess.Popen, h: str, sk: dict) -> dict:
    p.stdin.write(json.dumps({"hash": h, "skeleton": sk}) + "\n")
    p.stdin.flush()
    line = p.stdout.readline()
    if not line:
        raise SystemExit("a worker died; see its error above")
    return json.loads(line)


def _good(line: dict) -> bool:
    return line.get("error") is None and bool(line.get("edge_manifold")) and bool(line.get("watertight"))


def _stats(xs: list[float]) -> dict[str, float]:
    xs = sorted(xs)
    q = lambda f: xs[min(len(xs) - 1, int(f * len(xs)))]  # noqa: E731 - nearest rank: each figure is a time some skeleton took
    return {"sum": sum(xs), "median": q(0.5), "p90": q(0.9), "max": xs[-1]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--project", type=Path, help="a project folder after a default run (data/eval, data/surfaces)")
    ap.add_argument("--sample", type=int, default=40, help="seeded random sample of distinct skeletons")
    ap.add_argument("--slowest", type=int, default=10, help="plus the slowest ones by the run's recorded seconds")
    ap.add_argument("--retried", type=int, default=0,
                    help="plus a seeded sample of those the run decoded again at the decoder's defaults")
    ap.add_argument("--all", action="store_true", help="every distinct skeleton instead")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--before", default="HEAD", help="git revision of the code to compare against")
    ap.add_argument("--json", type=Path, help="write every per-skeleton result here")
    a = ap.parse_args(argv)
    if a.worker:
        return _worker(a.worker)
    if a.project is None or not (a.project / "data" / "surfaces").is_dir():
        ap.error("--project must be a project folder with data/surfaces/<row>/surfaces.jsonl (run dvc repro first)")

    found, recorded = _skeletons(a.project)
    hashes = sorted(found)
    if a.all:
        pick = hashes
    else:
        rng = random.Random(a.seed)
        pick = sorted(hashes, key=lambda h: -recorded[h]["seconds"])[: a.slowest]
        retried = [h for h in hashes if recorded[h]["retried"] and h not in pick]
        pick += rng.sample(retried, min(a.retried, len(retried)))
        rest = [h for h in hashes if h not in pick]
        pick += rng.sample(rest, min(a.sample, len(rest)))
    print(f"{len(found)} distinct skeletons found, {len(pick)} replayed", file=sys.stderr)

    tmp = tempfile.TemporaryDirectory(prefix="bench_before_")
    rev = subprocess.run(["git", "rev-parse", "--short", a.before], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.strip()
    arch = subprocess.run(["git", "archive", a.before, "sketch2minsurf"], cwd=ROOT, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", tmp.name], input=arch.stdout, check=True)
    # what "after" runs: the checkout as the workers load it, now
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "sketch2minsurf"], cwd=ROOT, capture_output=True,
                                text=True).stdout.strip())
    sides = {"before": _start(tmp.name), "after": _start(str(ROOT))}
    results: dict[str, dict[str, dict]] = {"before": {}, "after": {}}
    for k, h in enumerate(pick):
        for side in (("before", "after") if k % 2 == 0 else ("after", "before")):
            results[side][h] = _ask(sides[side], h, found[h])
        b, n = results["before"][h], results["after"][h]
        print(f"{k + 1}/{len(pick)} {h} recorded {recorded[h]['seconds']:.2f}s  before {b['wall']:.2f}s "
              f"{'ok' if _good(b['line']) else 'BAD'}  after {n['wall']:.2f}s {'ok' if _good(n['line']) else 'BAD'}",
              file=sys.stderr, flush=True)
    for p in sides.values():
        p.stdin.close()
        p.wait()

    print(f"\nbefore: {a.before} ({rev}); after: this checkout ({head}{', uncommitted changes' if dirty else ''}); "
          f"{len(pick)} skeletons, load average at the end {os.getloadavg()[0]:.2f}")
    print("| side | wall sum | wall median | wall p90 | wall max | CPU sum | CPU median | CPU p90 | CPU max "
          "| manifold | watertight | good (by predictions) | retried |")
    print("|---|" + "---|" * 12)
    for side, res in results.items():
        w, c = _stats([r["wall"] for r in res.values()]), _stats([r["cpu"] for r in res.values()])
        lines = [r["line"] for r in res.values()]
        man = sum(1 for x in lines if x["error"] is None and x["edge_manifold"])
        wat = sum(1 for x in lines if x["error"] is None and x["watertight"])
        by_pred = sum(recorded[h]["count"] for h, r in res.items() if _good(r["line"]))
        total = sum(recorded[h]["count"] for h in res)
        print(f"| {side} | {w['sum']:.1f} | {w['median']:.2f} | {w['p90']:.2f} | {w['max']:.2f} | {c['sum']:.1f} | "
              f"{c['median']:.2f} | {c['p90']:.2f} | {c['max']:.2f} | {man}/{len(lines)} | {wat}/{len(lines)} | "
              f"{by_pred}/{total} | {sum(1 for x in lines if x.get('retried'))} |")
    rec = _stats([recorded[h]["seconds"] for h in pick])
    print(f"(the run's recorded seconds of these skeletons: sum {rec['sum']:.1f}, median {rec['median']:.2f}, "
          f"p90 {rec['p90']:.2f}, max {rec['max']:.2f})")
    changed = [h for h in pick if _good(results["before"][h]["line"]) != _good(results["after"][h]["line"])
               or results["before"][h]["line"].get("error") != results["after"][h]["line"].get("error")]
    print(f"\nverdicts changed: {len(changed)}")
    for h in changed:
        b, n = results["before"][h]["line"], results["after"][h]["line"]
        print(f"- {h}: before {'good' if _good(b) else 'bad'} ({b.get('error') or b.get('retried') or ''}) -> after "
              f"{'good' if _good(n) else 'bad'} ({n.get('error') or n.get('retried') or ''})")
    if a.json:
        from sketch2minsurf.io import atomic_write_text

        atomic_write_text(a.json, json.dumps({"before": a.before, "pick": pick, "recorded": {h: recorded[h] for h in pick},
                                              "results": results}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
