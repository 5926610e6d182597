"""Cost of the held-out ``freehand`` image beside the renders' other images (run on demand; not a test).

    .venv/bin/python -m benchmarks.bench_freehand [--subjects 20]

On one core, for ``--subjects`` subjects drawn and fitted as the renders stage does (the default
params' generator and camera), the median CPU seconds of each step: decode, rasterise, the six
modes (feature lines and composition), their six PNGs, and the ``freehand`` drawing with its
PNG. The first subject pays the one-off imports (scikit-image's contour and polygon modules) and
is timed apart. Prints one JSON object; CPU seconds, so a busy machine inflates them less than
wall time (say what else ran beside it).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

ROOT = Path(__file__).resolve().parents[1]

import numpy as np
import yaml

from sketch2minsurf.render import MODES, FreehandStyle, RenderStyle, png_bytes, render_decode, sample_camera
from sketch2minsurf.render.camera import CameraRanges
from sketch2minsurf.subjects import SubjectConfig, generate_subject


def measure(n: int, params: dict) -> dict:
    from sketch2minsurf.render.freehand import draw_freehand
    from sketch2minsurf.render.lines import visible_strokes
    from sketch2minsurf.render.raster import get_rasterizer
    from sketch2minsurf.render.styles import compose

    cfg = SubjectConfig.from_dict(params["subjects"]["generator"])
    ranges = CameraRanges.from_dict(params["renders"]["camera"])
    style = RenderStyle.from_dict(params["renders"]["style"])
    hand = FreehandStyle.from_dict(params["renders"].get("freehand") or {})
    steps: dict[str, list[float]] = {k: [] for k in ("decode", "rasterise", "six_modes", "six_pngs", "freehand", "freehand_png")}
    first_freehand = None
    for i in range(n + 1):
        s = generate_subject(params["subjects"]["seed"] + 1, i, cfg)
        _, sk = sample_camera(s.skeleton, np.random.default_rng(i), ranges)
        t = time.process_time()
        mesh = render_decode(sk)[0]
        decode = time.process_time() - t
        v, f, nrm = (np.asarray(a, dtype=dt) for a, dt in ((mesh.vertices, np.float64), (mesh.faces, np.int64),
                                                            (mesh.vertex_normals, np.float64)))
        t = time.process_time()
        buf = get_rasterizer(style.size).draw(v, f, nrm)
        raster = time.process_time() - t
        t = time.process_time()
        strokes = visible_strokes(v, f, nrm, buf.depth, style.depth_eps, style.crease_deg)
        imgs = compose(MODES, buf.gray, buf.mask, strokes, np.random.default_rng(i), style)
        six = time.process_time() - t
        t = time.process_time()
        for img in imgs.values():
            png_bytes(img)
        pngs = time.process_time() - t
        t = time.process_time()
        fh = draw_freehand(buf.depth, buf.mask, np.random.default_rng(i), hand)
        freehand = time.process_time() - t
        t = time.process_time()
        png_bytes(fh)
        fh_png = time.process_time() - t
        if i == 0:  # imports and the rasteriser's window: timed apart
            first_freehand = freehand
            continue
        for k, x in zip(steps, (decode, raster, six, pngs, freehand, fh_png)):
            steps[k].append(x)
    med = {k: round(statistics.median(v), 4) for k, v in steps.items()}
    per_subject = med["decode"] + med["rasterise"] + med["six_modes"] + med["six_pngs"]
    return {
        "subjects": n,
        "median_cpu_seconds": med,
        "max_cpu_seconds_freehand": round(max(steps["freehand"]), 4),
        "first_freehand_cpu_seconds_with_imports": round(first_freehand, 4),
        "six_mode_subject_cpu_seconds": round(per_subject, 4),
        "per_image_cpu_seconds_six_modes": round(per_subject / len(MODES), 4),
        "per_image_cpu_seconds_freehand": round(med["freehand"] + med["freehand_png"], 4),
        "loadavg": os.getloadavg(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--subjects", type=int, default=20)
    a = ap.parse_args()
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    print(json.dumps(measure(a.subjects, params), indent=2))


if __name__ == "__main__":
    main()
