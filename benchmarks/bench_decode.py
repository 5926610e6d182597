"""Benchmark of the surface decoder: full decode and build-only time on 16-node skeletons.

Run on demand (it is not a test): ``.venv/bin/python benchmarks/bench_decode.py [--repeats N]``.
It pins itself to one CPU core and one BLAS/OpenMP thread before numpy loads, decodes a few
jittered 16-node skeletons (:func:`sketch2minsurf.decoder.examples.grid16`), and prints the
median seconds of

* the full decode (build, relaxation, shell and every check of the report) at the default grid,
* the build alone at the default grid (evened out, as ``decode`` uses it),
* the build alone at render resolution (``--render-resolution`` cells, no remeshing), the
  setting a renderer needs for a picture,

together with the per-stage medians from the reports. The targets are 0.5 s for the full
decode and 0.05 s for the build at render resolution: a designer who edits a skeleton should see
the surface within about half a second, and the renders stage builds one surface per subject for
thousands of subjects. The script prints both targets next to the medians.

The measured figures, before and after each change to the decoder, with the machine's load and
the commands that produced them, are in ``benchmarks/RESULTS-decoder.md``.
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
