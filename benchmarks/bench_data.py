"""Throughput of data generation on this machine (run on demand; not a test).

    .venv/bin/python -m benchmarks.bench_data [--subjects 200] [--workers 2] [--profile 30]

1. Profile: on one core, the median seconds per subject of each step (draw the subject, fit a
   camera, decode, rasterise + find lines, compose all six modes, encode six PNGs) over
   ``--profile`` subjects.
2. Throughput: the renders stage itself (``tasks.renders.make_renders``) on ``--subjects``
   subjects with *all six* modes for every subject and ``--workers`` processes, timed end to
   end (process start-up included), then extrapolated linearly to the 3,000 training subjects of
   the default params. ``--subjects 3000`` measures the full run instead of extrapolating.

The target: 3,000 subjects (the paper's training-set size) with all six renders in at most 10
minutes on 2 cores.
The machine is shared, so the CPU seconds per subject are printed beside the wall time, and the
stage's summary splits the workers' wall time three ways (``tasks.renders._pool_use``):
computing (CPU seconds), waiting for a core while runnable (the run-queue time of
``/proc/self/task/*/schedstat``: another program, or the other worker's threads, held it), and
idle (start-up, the parent's serial parts, the tail of the last tasks, I/O). Only "idle" is the
pool's own waste; "waiting" is the price of a shared machine.

The measured figures, with the machine's load and the commands, are in
``benchmarks/RESULTS-pipeline.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

# Run from the repository root as a module (python -m benchmarks.bench_data), so that the
# stage modules (tasks.renders, tasks.subjects) import by name.
ROOT = Path(__file__).resolve().parents[1]

import numpy as np
import yaml

from sketch2minsurf.render import (
    MODES, RenderStyle, png_bytes, render_decode, sample_camera,
)
from sketch2minsurf.render.camera import CameraRanges
from sketch2minsurf.subjects import SubjectConfig, generate_subject


def profile(n: int, params: dict) -> dict[str, float]:
    from sketch2minsurf.render.lines import visible_strokes
    from sketch2minsurf.render.raster import get_rasterizer
    from sketch2minsurf.render.styles import compose

    cfg = SubjectConfig.from_dict(params["subjects"]["generator"])
    ranges = CameraRanges.from_dict(params["renders"]["camera"])
    style = RenderStyle.from_dict(params["renders"]["style"])
    from tasks.renders import decode_config

    decoder = decode_config(params["renders"])
    get_rasterizer(style.size)  # window creation is a one-off per process, not per subject
    steps: dict[str, list[float]] = {k: [] for k in ("subject", "camera", "decode", "raster_lines", "compose6", "png6")}
    for i in range(n):
        t = time.process_time()
        s = generate_subject(99, i, cfg)
        steps["subject"].append(time.process_time() - t)
        t = time.process_time()
        _, sk = sample_camera(s.skeleton, np.random.default_rng(i), ranges)
        steps["camera"].append(time.process_time() - t)
        t = time.process_time()
        mesh, _, _ = render_decode(sk, decoder)
        steps["decode"].append(time.process_time() - t)
        t = time.process_time()
        v, f, nrm = mesh.vertices, mesh.faces, mesh.vertex_normals
        buf = get_rasterizer(style.size).draw(v, f, nrm)
        strokes = visible_strokes(v, f, nrm, buf.depth, style.depth_eps, style.crease_deg)
        steps["raster_lines"].append(time.process_time() - t)
        t = time.process_time()
        imgs = compose(MODES, buf.gray, buf.mask, strokes, np.random.default_rng(i), style)
        steps["compose6"].append(time.process_time() - t)
        t = time.process_time()
        for img in imgs.values():
            png_bytes(img)
        steps["png6"].append(time.process_time() - t)
    return {k: statistics.median(v) for k, v in steps.items()}


def throughput(n: int, workers: int, params: dict) -> dict[str, float]:
    from tasks.renders import RendersParams, make_renders
    from tasks.subjects import SubjectsParams, make_subjects

    sp = dict(params["subjects"], n_train=n, n_val=0, n_test=0)
    rp = dict(params["renders"], workers=workers, max_failed_fraction=0.99, modes={"train": list(MODES), "val": list(MODES), "test": list(MODES)})
    import resource

    def cpu() -> float:
        # This process and its reaped worker processes: the CPU the stage really used.
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        make_subjects(SubjectsParams.from_dict(sp), Path(tmp) / "s", progress=False)
        t1, c1 = time.perf_counter(), cpu()
        summary = make_renders(RendersParams.from_dict(rp), Path(tmp) / "s", Path(tmp) / "r", progress=False)
        t2, c2 = time.perf_counter(), cpu()
        png = sum(p.stat().st_size for p in (Path(tmp) / "r").rglob("*.png"))
    ok = summary["splits"]["train"]["rendered"]
    return {
        "subjects_s": t1 - t0,
        "renders_s": t2 - t1,
        "renders_cpu_s": c2 - c1,
        "rendered": ok,
        "failed": summary["splits"]["train"]["failed"],
        "median_worker_s_per_subject": summary["median_seconds_per_subject"],
        "failures": summary["failures"],
        # How the workers spent the stage's wall time (tasks.renders._pool_use): on a shared
        # machine "contention" (runnable, waiting for a core) is the other programs' share.
        "worker_cpu_s": summary["cpu_seconds"],
        "utilisation": summary["utilisation"],
        "contention": summary.get("contention"),
        "idle": summary.get("idle"),
        "png_mb_per_subject": png / max(ok, 1) / 1e6,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--profile", type=int, default=30)
    ap.add_argument("--params", default=str(ROOT / "params.yaml"))
    args = ap.parse_args()
    params = yaml.safe_load(Path(args.params).read_text())
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    if args.profile:
        prof = profile(args.profile, params)
        total = sum(prof.values())
        print(f"profile, one core, median CPU seconds per subject over {args.profile} subjects:")
        for k, v in prof.items():
            print(f"  {k:13s} {v:7.3f}")
        print(f"  {'sum':13s} {total:7.3f}")
    if args.subjects:
        r = throughput(args.subjects, args.workers, params)
        per = r["renders_s"] / args.subjects
        target = params["subjects"]["n_train"]
        est = (r["subjects_s"] / args.subjects + per) * target
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()}))
        print(
            f"renders stage, {args.workers} workers, all six modes: {args.subjects} subjects in "
            f"{r['renders_s']:.1f} s wall ({per:.3f} s/subject; subjects stage {r['subjects_s']:.1f} s)"
        )
        kind = "measured" if args.subjects >= target else "extrapolated linearly"
        cpu_per = r["renders_cpu_s"] / args.subjects
        print(f"{target} subjects: {est / 60:.1f} min wall ({kind}); target <= 10 min; "
              f"PNGs {r['png_mb_per_subject'] * target / 1e3:.2f} GB")
        print(f"CPU: {cpu_per:.3f} s per subject, so {cpu_per * target / args.workers / 60:.1f} min for {target} "
              f"on {args.workers} uncontended cores (load average now {os.getloadavg()[0]:.1f})")
        util = r["renders_cpu_s"] / max(r["renders_s"] * args.workers, 1e-9)
        print(f"utilisation (stage CPU-s / wall-s / workers): {util:.2f}; workers' own split of their "
              f"wall time: computing {r['utilisation']:.2f}, waiting for a core held by another program "
              f"{r['contention'] if r['contention'] is not None else float('nan'):.2f}, idle "
              f"{r['idle'] if r['idle'] is not None else float('nan'):.2f}")


if __name__ == "__main__":
    main()
