"""Benchmark of the skeleton repair: how many bad predictions become a surface, with and without it.

Run on demand (it is not a test)::

    .venv/bin/python benchmarks/bench_repair.py [--subjects N] [--predictions data/eval/<row>/predictions.jsonl]

Test skeletons come from the subject generator (:mod:`sketch2minsurf.subjects`, seed
``--seed``), seen by a sampled camera (:func:`sketch2minsurf.render.camera.sample_camera`)
and written as a description and parsed back, as a model's output is (two decimals; the
relative frame and no sizes for v2). Each is then corrupted the ways a weak model's output
goes wrong, one kind per case, every draw from ``numpy.random.SeedSequence([seed, subject,
case])``:

* ``clean``: as described (the control);
* ``no_sizes``: a v2 description, no sizes at all;
* ``mean_pull``: coordinates pulled towards their mean by a factor drawn from 0.15-0.6, sizes kept;
* ``jitter``: every coordinate moved by a normal draw of 0.4 x the median size;
* ``collapse``: two to four nodes moved onto one node's position;
* ``near_mean``: every node within 0.02 of the mean (most of them on one point after rounding);
* ``one_point``: all nodes at one point;
* ``edges``: one or two edges removed and one to three random edges added;
* ``weak``: mean pull, jitter, a random extra edge and no sizes together.

With ``--predictions`` the parsed skeletons of a row's ``predictions.jsonl`` (lines with status
``ok``, see docs/evaluation-contract.md) are measured too, as case ``file``.

Every case is decoded by the stage's own function
(:func:`sketch2minsurf.evaluation.surfaces.decode_skeleton`, fast settings and the retry at the
decoder's defaults) twice: with ``repair: false`` (the stage before the repair: missing sizes
filled, everything else refused) and with ``repair: true``; the decoder alone (no size filling
either) is the first of these with every skeleton without sizes counted as refused. A case counts as decoded when it
gives an edge-manifold surface and a watertight shell. The script prints, per case, the shares
decoded without and with repair, the share repaired, and the median seconds of the repair itself
(:func:`sketch2minsurf.decoder.repair.repair`, timed alone) and of the whole repaired decode.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

CASES = ("clean", "no_sizes", "mean_pull", "jitter", "collapse", "near_mean", "one_point", "edges", "weak")


def _parsed(sk, version: str):
    """``sk`` written as a ``version`` description and parsed back (what a model's text gives)."""
    from sketch2minsurf.description import describe, parse

    res = parse(describe(sk, version), version)
    if not res.ok:
        raise RuntimeError(f"round trip failed: {res.label}")
    return res.skeleton


def corrupt(sk, case: str, rng):
    """The parsed skeleton of ``sk`` (camera frame) corrupted as ``case``."""
    import numpy as np

    from sketch2minsurf.skeleton import Skeleton

    p = np.array(sk.positions)
    sz = np.array(sk.sizes)
    edges, types, ops = sk.edges.tolist(), sk.edge_types.tolist(), list(sk.operators)
    version = "v4"
    mean = p.mean(axis=0)
    if case == "no_sizes":
        version = "v2"
    elif case == "mean_pull":
        p = mean + rng.uniform(0.15, 0.6) * (p - mean)
    elif case == "jitter":
        p = p + rng.normal(0.0, 0.4 * float(np.median(sz)), p.shape)
    elif case == "collapse":
        k = int(rng.integers(2, min(4, len(p)) + 1))
        idx = rng.choice(len(p), k, replace=False)
        p[idx] = p[idx[0]]
    elif case == "near_mean":
        p = mean + rng.uniform(-0.02, 0.02, p.shape)
    elif case == "one_point":
        p[:] = mean
    elif case == "edges":
        drop = set(rng.choice(len(edges), min(len(edges), int(rng.integers(1, 3))), replace=False).tolist())
        keep = [j for j in range(len(edges)) if j not in drop]
        edges, types, ops = [edges[j] for j in keep], [types[j] for j in keep], [ops[j] for j in keep]
        have = {(min(a, b), max(a, b)) for a, b in edges}
        for _ in range(int(rng.integers(1, 4))):
            a, b = sorted(rng.choice(len(p), 2, replace=False).tolist())
            if (a, b) not in have:
                have.add((a, b))
                edges.append([a, b])
                types.append(1)
                ops.append(None)
    elif case == "weak":
        version = "v2"
        p = mean + rng.uniform(0.15, 0.6) * (p - mean)
        p = p + rng.normal(0.0, 0.4 * float(np.median(sz)), p.shape)
        have = {(min(a, b), max(a, b)) for a, b in edges}
        a, b = sorted(rng.choice(len(p), 2, replace=False).tolist())
        if (a, b) not in have:
            edges.append([a, b])
            types.append(1)
            ops.append(None)
    elif case != "clean":
        raise ValueError(f"unknown case {case!r} (allowed: {', '.join(CASES)})")
    out = Skeleton(p, sz, np.array(edges, dtype=np.int64).reshape(-1, 2), np.array(types, dtype=np.int64), ops)
    return _parsed(out, version)


def test_skeletons(seed: int, count: int):
    """``count`` camera-frame test skeletons of the subject generator, as v4 descriptions parse them."""
    import numpy as np

    from sketch2minsurf.render.camera import sample_camera
    from sketch2minsurf.subjects import generate_subjects

    out = []
    for s in generate_subjects(seed, count):
        _, view = sample_camera(s.skeleton, np.random.default_rng(np.random.SeedSequence([seed, s.index, 99])))
        out.append(_parsed(view, "v4"))
    return out


def file_skeletons(path: Path):
    from sketch2minsurf.skeleton import Skeleton

    out = []
    for k, text in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not text.strip():
            continue
        d = json.loads(text)
        if d.get("status") == "ok" and d.get("skeleton") is not None:
            try:
                out.append(Skeleton.from_dict(d["skeleton"]))
            except ValueError as e:
                print(f"{path}:{k}: skipped, skeleton does not load ({e})", file=sys.stderr)
    return out


def measure(sk, params_off, params_on) -> dict:
    from sketch2minsurf.decoder.pipes import DecodeError
    from sketch2minsurf.decoder.repair import RepairConfig, repair
    from sketch2minsurf.evaluation.surfaces import _good, decode_skeleton

    off, _ = decode_skeleton(sk, params_off)
    t = time.perf_counter()
    try:
        repair(sk, params_on.decode_config(), RepairConfig(size_factor=params_on.missing_size))
    except DecodeError:
        pass
    t_repair = time.perf_counter() - t
    t = time.perf_counter()
    on, _ = decode_skeleton(sk, params_on)
    # the decoder alone, without the stage's size filling: a skeleton without sizes is refused
    return {"plain": _good(off) and sk.has_sizes, "off": _good(off), "on": _good(on), "repaired": bool(on.get("repaired")), "t_repair": t_repair,
            "t_decode": time.perf_counter() - t, "error_on": on.get("error"), "error_off": off.get("error"),
            "actions": sorted({a["action"] for a in on.get("repair") or []})}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--subjects", type=int, default=12, help="test subjects per case")
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated cases")
    ap.add_argument("--predictions", type=Path, default=None, help="a row's predictions.jsonl (parsed lines are measured)")
    ap.add_argument("--json", type=Path, default=None, help="also write every measurement here")
    a = ap.parse_args(argv)

    import numpy as np

    from sketch2minsurf.evaluation.surfaces import DecodePredictionsParams

    cases = [c.strip() for c in a.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad:
        ap.error(f"unknown case(s) {bad}; allowed: {', '.join(CASES)}")
    if a.predictions is not None and not a.predictions.is_file():
        ap.error(f"{a.predictions}: no such file")
    off, on = DecodePredictionsParams(repair=False), DecodePredictionsParams(repair=True)
    base = test_skeletons(a.seed, a.subjects) if a.subjects else []
    todo: list[tuple[str, object]] = []
    for c_i, case in enumerate(cases):
        for k, sk in enumerate(base):
            todo.append((case, corrupt(sk, case, np.random.default_rng(np.random.SeedSequence([a.seed, k, c_i])))))
    if a.predictions is not None:
        todo += [("file", sk) for sk in file_skeletons(a.predictions)]
    # one untimed repair of a collapsed skeleton first, so no timing pays for first imports
    from sketch2minsurf.decoder.repair import repair
    from sketch2minsurf.skeleton import Skeleton

    repair(Skeleton(np.zeros((3, 3)), None, [(0, 1), (1, 2)], [1, 1]))
    rows: dict[str, list[dict]] = {}
    t0 = time.perf_counter()
    for case, sk in todo:
        m = measure(sk, off, on)
        m["case"] = case
        rows.setdefault(case, []).append(m)
        if not m["on"]:
            print(f"  {case}: still no surface: {m['error_on']}", file=sys.stderr)
    print(f"{len(todo)} skeletons ({a.subjects} subjects x {len(cases)} cases"
          f"{', plus ' + str(len(rows.get('file', []))) + ' from ' + str(a.predictions) if a.predictions else ''}), "
          f"{time.perf_counter() - t0:.0f} s; cpu count {os.cpu_count()}")
    print("| case | n | decoder alone | stage without repair (sizes filled) | with repair | repaired | "
          "median repair s | median decode s (repaired) |")
    print("|---|---|---|---|---|---|---|---|")
    allm = [m for ms in rows.values() for m in ms]
    for case, ms in list(rows.items()) + [("all", allm)]:
        n = len(ms)
        rep = [m["t_repair"] for m in ms if m["repaired"]]
        dec = [m["t_decode"] for m in ms if m["repaired"]]
        med = lambda v: f"{statistics.median(v):.3f}" if v else "-"  # noqa: E731
        print(f"| {case} | {n} | {sum(m['plain'] for m in ms) / n:.0%} | {sum(m['off'] for m in ms) / n:.0%} | {sum(m['on'] for m in ms) / n:.0%} | "
              f"{sum(m['repaired'] for m in ms) / n:.0%} | {med(rep)} | {med(dec)} |")
    if a.json is not None:
        a.json.write_text(json.dumps(allm, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    raise SystemExit(main())
