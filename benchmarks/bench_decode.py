"""Benchmark of the surface decoder: full decode and build-only time on 16-node skeletons.

Run on demand (it is not a test): ``.venv/bin/python benchmarks/bench_decode.py [--repeats N]``.
It pins itself to one CPU core and one BLAS/OpenMP thread before numpy loads, decodes a few
jittered 16-node skeletons (:func:`sketch2minsurf.decoder.examples.grid16`), and prints the
median seconds of

* the full decode (build, relaxation, shell and every check of the report) at the default grid,
* the build alone at the default grid (evened out, as ``decode`` uses it),
* the build alone at render resolution (``--render-resolution`` cells, no remeshing), the
  setting a renderer needs for a picture,

together with the per-stage medians from the reports. Issue 3's targets are 0.5 s for the full
decode and 0.05 s for the build at render resolution; the script prints both next to the medians.

Figures of 2026-12-14 on the shared two-core development machine (3 skeletons x 3 runs, median
17 249 faces; load average 1.2-1.3, mostly the two benchmark runs themselves, so CPU time is the
fairer figure). Before and after the speed-ups of issue 3, measured side by side (the old
decoder from a copy on ``PYTHONPATH``, each run pinned to its own core):

* before (decoder of commit 7593109): full decode 3.27 s wall / 2.42 s CPU (relax 1.98 s,
  build 0.84, shell 0.38, checks 0.10 s wall); build alone at the default grid 0.61 s CPU;
  build at render resolution 64 without remeshing 0.046 s CPU.
* after: full decode 2.81 s wall / 1.98 s CPU (relax 1.48 s, build 0.81, shell 0.34, checks
  0.11 s wall); build alone at the default grid 0.61 s CPU; build at render resolution 64
  0.047 s CPU, within the 0.05 s target.

Second round (09:22 UTC, load average 7 from other sessions, old and new side by side on their
own cores; old = commit 604cdad, new = main at fd24341): full decode 1.45 s -> 1.14 s CPU
(5.68 -> 3.90 s wall), relax stage 2.87 -> 1.66 s wall; builds unchanged (0.44 s CPU default
grid, 0.038 s at render resolution). The constrained stop rule now uses the free rule's area
tolerance (about half the flow steps on grid16, areas within 0.03 %).

After the second and third rounds the 0.5 s full-decode target was NOT met (1.14 s CPU; 0.96-1.0
s in quieter runs): relaxation was about 42 % of it, pymeshlab's isotropic remeshing 31 %,
pymeshlab's self-intersection counts 13 %.

Fourth round (15:25 UTC, load average 2.4 from another session's pipeline, old and new one after
the other on core 1, twice; old = main at 2a939bd, new = branch decoder-round4): the default
build is now marching cubes at 1.8 cells per radius evened out on the exact level set
(tangential smoothing, Newton projection, valence-equalising edge flips) instead of pymeshlab's
remeshing at 3.0 cells, 10 056 faces instead of 17 249. Full decode 1.34 / 1.38 s -> 0.58 /
0.61 s CPU (0.43-0.44 of the old time), build at the default grid 0.53 -> 0.11 s CPU, build
at render resolution 64 unchanged (0.039-0.043 s CPU). At this load the old decoder takes
1.34-1.38 s instead of its 1.0-1.13 s on a quieter machine; scaled by the measured ratio
the new one takes about 0.43-0.50 s there, so the target is met by that estimate, not by a
direct measurement on a quiet core. See ``benchmarks/RESULTS-decoder.md``.

Then the default grid went to 1.6 cells per radius (with one retry on a 1.25x finer grid when a
build's topology is wrong), measured on a quiet machine (15:41 UTC, load 1.1, old and new one
after the other on core 1): full decode **0.478 / 0.458 s** CPU (8 035 faces), the old decoder
1.407 / 1.322 s beside it; build at render resolution 0.039-0.043 s. Both targets met.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per skeleton")
    ap.add_argument("--skeletons", type=int, default=3, help="how many jittered 16-node skeletons")
    ap.add_argument("--render-resolution", type=int, default=64, help="grid cells for the render build")
    ap.add_argument("--cpu", type=int, default=None, help="pin to this core (default: the first allowed)")
    args = ap.parse_args(argv)

    if hasattr(os, "sched_setaffinity"):
        allowed = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {args.cpu if args.cpu is not None else allowed[0]})

    from sketch2minsurf.decoder import DEFAULT_CONFIG, build_surface, decode
    from sketch2minsurf.decoder.examples import grid16

    render_cfg = DEFAULT_CONFIG.replace(remesh=False)
    skeletons = [grid16(seed) for seed in range(args.skeletons)]
    # One untimed run warms imports, pymeshlab's plugin load and numpy's caches.
    decode(skeletons[0])

    def timed(fn):
        # Wall time, and the process's CPU time: on a shared machine the second is what one
        # unloaded core would take (the process is pinned to one core and one thread).
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        return out, time.perf_counter() - w, time.process_time() - c

    full, build, render, faces = [], [], [], []
    stages: dict[str, list[float]] = {}
    for sk in skeletons:
        for _ in range(args.repeats):
            res, w, c = timed(lambda: decode(sk))
            full.append((w, c))
            for k, v in res.report["timings"].items():
                stages.setdefault(k, []).append(v)
            faces.append(res.report["faces"])
            _, w, c = timed(lambda: build_surface(sk))
            build.append((w, c))
            _, w, c = timed(lambda: build_surface(sk, resolution=args.render_resolution, config=render_cfg))
            render.append((w, c))

    med = statistics.median

    def both(xs):
        return f"wall {med(x[0] for x in xs):.3f} s, cpu {med(x[1] for x in xs):.3f} s"

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"16-node skeletons: {len(skeletons)} x {args.repeats} runs, one core, "
        f"median faces {med(faces):.0f}, load average {load:.1f}"
    )
    print(f"full decode             median {both(full)}   (target 0.5 s)")
    for k, v in stages.items():
        print(f"  {k:<21} median wall {med(v):.3f} s")
    print(f"build, default grid     median {both(build)}")
    print(f"build, render grid {args.render_resolution:<4} median {both(render)}   (target 0.05 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
