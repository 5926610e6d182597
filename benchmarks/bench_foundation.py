"""Throughput of scoring and parsing on this machine (run on demand; not a test).

    .venv/bin/python benchmarks/bench_foundation.py [--pairs 2000] [--repeats 7] [--nodes 16]

Scoring: pairs of random 16-node skeletons (about 1.5 edges per node, solid and virtual, sizes)
built fresh from their JSON objects for every pair, so validation and every cached spectrum are
paid for; the ground truth is a noisy copy of the prediction with some edges changed. Parsing:
v4 descriptions of the same skeletons, parsed from text. Both run on one core (BLAS threads are
pinned to 1) and print the median over the repeats, plus min and max.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

from sketch2minsurf.description import describe, parse  # noqa: E402
from sketch2minsurf.metrics import structural_metrics  # noqa: E402
from sketch2minsurf.skeleton import Skeleton  # noqa: E402


def random_skeleton(rng: np.random.Generator, n: int) -> Skeleton:
    pos = rng.uniform(-0.9, 0.9, size=(n, 3))
    # a random spanning tree plus a few extra edges
    edges = {(int(rng.integers(0, i)), i) for i in range(1, n)}
    while len(edges) < int(1.5 * n):
        a, b = sorted(rng.choice(n, 2, replace=False).tolist())
        edges.add((a, b))
    edges = sorted(edges)
    types = rng.choice(["solid", "virtual"], size=len(edges), p=[0.7, 0.3]).tolist()
    return Skeleton(pos, rng.uniform(0.03, 0.2, n), edges, types)


def timed(fn, repeats: int) -> tuple[list[float], list[float]]:
    """Wall-clock and process CPU seconds of each repeat (CPU time is what one core spent,
    which stays honest when other jobs share the machine)."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--nodes", type=int, default=16)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    preds = [random_skeleton(rng, args.nodes) for _ in range(args.pairs)]
    gts = []
    for p in preds:
        g = random_skeleton(rng, args.nodes)
        gts.append(Skeleton(p.positions + rng.normal(0, 0.02, p.positions.shape), p.sizes, g.edges, g.edge_types))
    pred_dicts = [p.to_dict() for p in preds]
    gt_dicts = [g.to_dict() for g in gts]
    texts = [describe(p, "v4") for p in preds]

    def score_all():
        for pd, gd in zip(pred_dicts, gt_dicts):
            structural_metrics(Skeleton.from_dict(pd), Skeleton.from_dict(gd))

    def score_built():
        for p, g in zip(preds, gts):
            structural_metrics(p, g)

    def parse_all():
        for t in texts:
            parse(t, "v4")

    score_all()  # warm-up
    def fresh_copies():
        return [
            (Skeleton(p.positions, p.sizes, p.edges, p.edge_types, p.operators),
             Skeleton(g.positions, g.sizes, g.edges, g.edge_types, g.operators))
            for p, g in zip(preds, gts)
        ]

    def cold(repeats: int) -> tuple[list[float], list[float]]:
        # New skeleton objects for every repeat, built outside the clock: the metrics then pay
        # for the adjacency matrices and Laplacian spectra of both sides, as on first use.
        wall, cpu = [], []
        for _ in range(repeats):
            pairs = fresh_copies()
            w, c = timed(lambda: [structural_metrics(p, g) for p, g in pairs], 1)
            wall += w
            cpu += c
        return wall, cpu

    rows = [
        ("score, skeletons from JSON objects", args.pairs, timed(score_all, args.repeats)),
        ("score, parsed skeletons (cold caches)", args.pairs, cold(args.repeats)),
        ("score, same skeletons (warm caches)", args.pairs, timed(score_built, args.repeats)),
        ("parse v4 descriptions", len(texts), timed(parse_all, args.repeats)),
    ]
    print(f"# {platform.processor() or platform.machine()}, python {platform.python_version()}, "
          f"numpy {np.__version__}, {args.nodes}-node skeletons, median of {args.repeats}")
    # the machine is shared: the load at the end of the run says how quiet it was
    print("# load average (1, 5, 15 min): " + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    print(f"# mean description length: {statistics.mean(len(t) for t in texts):.0f} characters")
    print(f"{'':40s} {'per second (wall)':>20s} {'per CPU second':>16s}")
    for name, count, (wall, cpu) in rows:
        w = statistics.median(count / t for t in wall)
        c = statistics.median(count / t for t in cpu)
        print(f"{name:40s} {w:20.0f} {c:16.0f}")


if __name__ == "__main__":
    main()
