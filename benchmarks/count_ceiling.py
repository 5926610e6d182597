"""How many test skeletons have a node the picture barely shows: a bound on reading the node count.

A node where a tube only passes through (two solid edges, no virtual one) is marked in the
picture by nothing but the bend of the tube there and a change of its radius. When the tube runs
almost straight through it in the camera's view, no reader, however good, can tell that node
from the tube, and a wrong node count scores 0. This script counts, on a test set's ground
truth (camera frame), the skeletons with at least one such node, for several bend angles, and
the node-count histogram, so that a count accuracy can be read against what the pictures allow.

    python -m benchmarks.count_ceiling --renders data/renders --dataset data/datasets/v4 --test-set overlay
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np


def through_node_bends(gt) -> list[float]:
    """The projected bend (degrees, 0 = straight on) at every node with two solid edges and no virtual one."""
    from sketch2minsurf.skeleton import SOLID

    n = gt.n_nodes
    xy = np.asarray(gt.positions)[:, :2]
    solid: list[list[int]] = [[] for _ in range(n)]
    virtual = np.zeros(n, dtype=int)
    for (a, b), kind in zip(gt.edges.tolist(), gt.edge_types.tolist()):
        if kind == SOLID:
            solid[a].append(b)
            solid[b].append(a)
        else:
            virtual[a] += 1
            virtual[b] += 1
    bends = []
    for i in range(n):
        if len(solid[i]) == 2 and not virtual[i]:
            u, v = xy[solid[i][0]] - xy[i], xy[solid[i][1]] - xy[i]
            cos = float(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v) + 1e-12))
            bends.append(180.0 - float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))
    return bends


def main(argv: list[str] | None = None) -> int:
    from sketch2minsurf.training.data import load_ground_truth, load_records

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--renders", required=True, help="renders folder (its ground truth)")
    ap.add_argument("--dataset", required=True, help="a dataset folder with test_<set>.jsonl")
    ap.add_argument("--test-set", default="overlay", help="which test file's subjects (all share them)")
    ap.add_argument("--angles", type=float, nargs="+", default=[5.0, 10.0, 20.0, 30.0], help="bends in degrees")
    a = ap.parse_args(argv)
    gt = load_ground_truth(a.renders)
    recs = load_records(Path(a.dataset) / f"test_{a.test_set}.jsonl", gt, images_root=a.renders)
    if not recs:
        raise SystemExit(f"{a.dataset}/test_{a.test_set}.jsonl: no records; build the dataset first (dvc repro dataset)")
    bends = [through_node_bends(r.gt) for r in recs]
    out = {
        "skeletons": len(recs),
        "share_with_a_through_node_bent_less_than": {f"{t:g}": float(np.mean([any(b < t for b in bs) for bs in bends])) for t in a.angles},
        "node_counts": dict(sorted(Counter(r.gt.n_nodes for r in recs).items())),
    }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
