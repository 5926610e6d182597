"""DVC stage ``renders``: one camera and its images per subject, shared by every version.

``make_renders(params, subjects_dir, out_dir)`` reads the subject splits, and for every subject
(spread over ``params.workers`` processes, with a progress bar):

1. draws a camera from ``params.camera`` and fits the subject into the camera frame; that
   camera-frame skeleton is the ground truth the descriptions are written from;
2. decodes its surface (the decoder's build step, on a grid with ``decode_cells_per_radius``
   cells across the thinnest tube, and finer grids when the built surface fails the decoder's
   topology check: :data:`sketch2minsurf.render.RENDER_DECODE`);
3. renders the split's modes and writes ``images/<split>/<id>_<mode>.png``; the held-out
   ``freehand`` style (:mod:`sketch2minsurf.render.freehand`) is refused outside the test split.

It writes ``index.jsonl`` (one line per rendered subject: id, split, family, hash, camera,
camera-frame skeleton, image paths relative to ``out_dir`` and the SHA-256 of each PNG, so that
the index is a manifest of every image: the stages that read images depend on it, not on the
~20,000 files), ``failures.jsonl`` (seed, index
and reason of each subject that did not decode or render), ``timings.jsonl`` (the seconds each
subject took) and ``summary.json``. The index and the failures hold content only: a rerun with
the same params writes them byte for byte, so the stages below stay up to date; what a run
measures (timings, the summary's wall time) lives in files nothing depends on. More failures
than ``max_failed_fraction`` of a split fails the stage, so a broken decoder cannot silently
shrink the datasets.

The stage writes into a temporary folder beside ``out_dir`` and swaps it in whole at the end
(:func:`sketch2minsurf.io.atomic_dir`), so a killed run never leaves a half index; a lock beside
the folder (:func:`tasks._cli.run_stage`) refuses a second run while the first still works.
Subject ids and splits become file names, so they must be plain names (:data:`SAFE_NAME`).

The stage is three steps that any runner can share: :func:`render_jobs` (one job per subject),
:func:`render_subject` (one job; :func:`render_chunk` for a list of them) and
:func:`finish_renders` (the index, failure and summary files and the threshold). This module
runs the jobs on a process pool; ``flows/fanout.py`` runs the same jobs on a Dask cluster.

Run by ``dvc.yaml``::

    python -m tasks.renders --params params.yaml --subjects data/subjects --out data/renders
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import re
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from sketch2minsurf.render import ALL_MODES, HELD_OUT_MODES, RENDER_DECODE
from sketch2minsurf.render.camera import CameraRanges
from sketch2minsurf.render.freehand import FreehandStyle
from sketch2minsurf.render.styles import MODES, RenderStyle
from sketch2minsurf.skeleton import atomic_write_text
from sketch2minsurf.settings import reject_unknown_keys
from tasks._cli import run_stage

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class RendersParams:
    """``params.yaml`` section ``renders``."""

    seed: int = field(default=7, metadata={"help": "seed of cameras and hand-drawn styles"})
    workers: int = field(default=2, metadata={"help": "processes (the machine has 2 cores)"})
    decode_cells_per_radius: float = field(
        default=RENDER_DECODE.cells_per_radius, metadata={"help": "decoder grid cells across the thinnest tube's radius"}
    )
    decode_resolution: tuple[int, int] = field(
        default=(RENDER_DECODE.min_resolution, RENDER_DECODE.max_resolution),
        metadata={"help": "fewest and most decoder grid cells along the longest side"},
    )
    max_failed_fraction: float = field(
        default=0.02, metadata={"help": "the stage fails when more of a split than this fails"}
    )
    modes: Mapping[str, tuple[str, ...]] = field(
        default_factory=lambda: {"train": ("line", "shaded", "overlay"), "val": ("line", "shaded", "overlay"),
                                 "test": ALL_MODES},
        metadata={"help": "render modes per split; the held-out modes (freehand) in test only"},
    )
    camera: CameraRanges = field(default_factory=CameraRanges)
    style: RenderStyle = field(default_factory=RenderStyle)
    freehand: FreehandStyle = field(default_factory=FreehandStyle)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RendersParams":
        reject_unknown_keys(cls, d, "params renders: unknown key(s)")
        kw = dict(d)
        kw["camera"] = CameraRanges.from_dict(kw.get("camera") or {})
        kw["style"] = RenderStyle.from_dict(kw.get("style") or {})
        kw["freehand"] = FreehandStyle.from_dict(kw.get("freehand") or {})
        if "decode_resolution" in kw:
            lo_hi = kw["decode_resolution"]
            if not (isinstance(lo_hi, (list, tuple)) and len(lo_hi) == 2 and 8 <= lo_hi[0] <= lo_hi[1]):
                raise ValueError(f"params renders.decode_resolution = {lo_hi!r}: give [fewest, most] cells, 8 <= fewest <= most")
            kw["decode_resolution"] = tuple(int(v) for v in lo_hi)
        if "modes" in kw:
            modes = {}
            for split, ms in (kw["modes"] or {}).items():
                if split not in SPLITS:
                    raise ValueError(f"params renders.modes: unknown split {split!r} (allowed: {', '.join(SPLITS)})")
                bad = [m for m in ms if m not in ALL_MODES]
                if bad:
                    raise ValueError(f"params renders.modes.{split}: unknown mode(s) {bad} (allowed: {', '.join(ALL_MODES)})")
                held = [m for m in ms if m in HELD_OUT_MODES]
                if held and split != "test":
                    # The held-out style measures drawings no model was trained on.
                    raise ValueError(f"params renders.modes.{split}: {', '.join(held)} is the held-out style, for the "
                                     f"test split only; remove it from {split} (allowed there: {', '.join(MODES)})")
                modes[split] = tuple(ms)
            kw["modes"] = modes
        p = cls(**kw)
        if p.workers < 1:
            raise ValueError(f"params renders.workers = {p.workers}: must be >= 1")
        if not 0 <= p.max_failed_fraction < 1:
            raise ValueError(f"params renders.max_failed_fraction = {p.max_failed_fraction}: must be in [0, 1)")
        return p

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["modes"] = {k: list(v) for k, v in self.modes.items()}
        return d


def decode_config(p: Mapping[str, Any]):
    """The renderer's decoder settings with this stage's grid (``decode_cells_per_radius``,
    ``decode_resolution``) laid over them."""
    lo, hi = p["decode_resolution"]
    return RENDER_DECODE.replace(cells_per_radius=float(p["decode_cells_per_radius"]), min_resolution=int(lo), max_resolution=int(hi))


def _runnable_wait() -> float | None:
    """Seconds this process's threads have spent runnable but waiting for a core (Linux).

    The second field of ``/proc/self/task/*/schedstat``: time in the run queue. A worker that is
    busy but shares its cores with other programs waits there; a worker that is starved of work
    (or blocked on I/O) does not, so wall - CPU - this is the pool's own idle time.
    """
    import glob

    total, found = 0, False
    for path in glob.glob("/proc/self/task/*/schedstat"):
        try:
            total += int(open(path).read().split()[1])
            found = True
        except (OSError, IndexError, ValueError):
            continue
    return total / 1e9 if found else None


def _timing(t0: float, c0: float, q0: float | None) -> dict[str, Any]:
    q1 = _runnable_wait() if q0 is not None else None
    return {
        "seconds": round(time.perf_counter() - t0, 3),
        "cpu_seconds": round(time.process_time() - c0, 3),
        "wait_seconds": round(q1 - q0, 3) if q1 is not None else None,
    }


def render_subject(job: dict[str, Any]) -> dict[str, Any]:
    """Camera, decode and images for one subject; never raises: a failure comes back as a record
    with ``error`` (the type and message) so the parent can report it with the subject's seed."""
    from sketch2minsurf.io import atomic_write_bytes
    from sketch2minsurf.render import png_bytes, render_decode, render_mesh, sample_camera
    from sketch2minsurf.skeleton import Skeleton

    subj, p = job["subject"], job["params"]
    base = {k: subj[k] for k in ("id", "split", "index", "seed", "family", "hash", "n_nodes")}
    t0, c0, q0 = time.perf_counter(), time.process_time(), _runnable_wait()
    try:
        world = Skeleton.from_dict(subj["skeleton"])
        # One stream per subject, so a subject's images never depend on which worker drew it.
        rng = np.random.default_rng(np.random.SeedSequence([p["seed"], subj["seed"], subj["index"]]))
        cam, sk = sample_camera(world, rng, CameraRanges.from_dict(p["camera"]))
        mesh, res, tries = render_decode(sk, decode_config(p))
        style = RenderStyle.from_dict(p["style"])
        hand = FreehandStyle.from_dict(p.get("freehand") or {})
        images = render_mesh(mesh, job["modes"], seed=int(rng.integers(2**31)), style=style, freehand=hand)
        paths, digests = {}, {}
        for mode, img in images.items():
            rel = f"images/{subj['split']}/{subj['id']}_{mode}.png"
            data = png_bytes(img)
            atomic_write_bytes(Path(job["out"]) / rel, data)
            paths[mode] = rel
            digests[mode] = hashlib.sha256(data).hexdigest()
    except Exception as e:  # noqa: BLE001 - reported per subject, counted against the threshold
        return {**base, "error": f"{type(e).__name__}: {' '.join(str(e).split())}", **_timing(t0, c0, q0)}
    return {
        **base,
        "camera": cam.to_dict(),
        "skeleton": sk.to_dict(),
        "images": paths,
        # The PNGs' content hashes make index.jsonl a faithful manifest of the images, so the
        # stages that read them depend on this one file instead of walking ~20,000 images.
        "sha256": digests,
        "faces": int(len(mesh.faces)),
        "resolution": res,
        "decode_tries": tries,
        **_timing(t0, c0, q0),
    }


def _read_split(subjects_dir: Path, split: str) -> list[dict[str, Any]]:
    path = subjects_dir / f"{split}.jsonl"
    if not path.exists():
        raise ValueError(f"{path}: missing; run the subjects stage first (dvc repro subjects)")
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def _pool_use(results: list[dict[str, Any]], wall: float, workers: int) -> dict[str, Any]:
    """How the workers spent the stage's wall time: computing, waiting for a core, idle.

    ``utilisation`` is the subjects' CPU seconds over ``wall x workers``; ``contention`` the
    share spent runnable but waiting for a core that another program held; ``idle`` the rest
    (start-up, the parent's serial parts, the last tasks' tail, I/O). On a machine of its own the
    stage's ``idle`` is its real inefficiency; ``contention`` is the price of sharing the machine.
    The waits are summed over a worker's threads (the software rasteriser has its own), so two
    threads waiting at once count twice: the shares can add up to a little over 1, and ``idle``
    is then 0.
    """
    cpu = sum(r.get("cpu_seconds") or 0.0 for r in results)
    waits = [r.get("wait_seconds") for r in results]
    capacity = max(wall * workers, 1e-9)
    out: dict[str, Any] = {"cpu_seconds": round(cpu, 2), "utilisation": round(cpu / capacity, 3)}
    if waits and all(w is not None for w in waits):
        wait = float(sum(waits))
        out.update(
            {
                "wait_seconds": round(wait, 2),
                "contention": round(wait / capacity, 3),
                "idle": round(max(0.0, 1.0 - (cpu + wait) / capacity), 3),
            }
        )
    return out


def render_jobs(params: RendersParams, subjects_dir: str | Path, out_dir: str | Path,
                limit: int | None = None) -> list[dict[str, Any]]:
    """One :func:`render_subject` job per subject of every split (the first ``limit`` only when given)."""
    subjects_dir, pdict = Path(subjects_dir), params.to_dict()
    jobs = []
    for split in SPLITS:
        modes = params.modes.get(split, ())
        for k, subj in enumerate(_read_split(subjects_dir, split)):
            check_subject_names(subj, f"{subjects_dir / f'{split}.jsonl'}:{k + 1}")
            jobs.append({"subject": subj, "params": pdict, "modes": list(modes), "out": str(out_dir)})
    return jobs[:limit] if limit is not None else jobs


def render_chunk(jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """:func:`render_subject` over a list of jobs, in order: one task of a fan-out."""
    return [render_subject(job) for job in jobs]


#: Per-run measurements: kept out of index.jsonl and failures.jsonl (timings.jsonl holds them).
TIMING_KEYS = ("seconds", "cpu_seconds", "wait_seconds")

#: What a subject id may be: it becomes a file name under images/<split>/.
SAFE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def _content(r: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in r.items() if k not in TIMING_KEYS}


def check_subject_names(subj: Any, where: str) -> None:
    """Refuse a subject whose ``split`` or ``id`` would write outside ``images/<split>/``."""
    if not isinstance(subj, Mapping):
        raise ValueError(f"{where}: a subject line must be a JSON object; rebuild the subjects (dvc repro subjects)")
    split, sid = subj.get("split"), subj.get("id")
    if split not in SPLITS:
        raise ValueError(f"{where}: split {str(split)[:80]!r} is not one of {', '.join(SPLITS)}; "
                         "rebuild the subjects (dvc repro subjects)")
    if not isinstance(sid, str) or not SAFE_NAME.match(sid) or ".." in sid:
        raise ValueError(f"{where}: subject id {str(sid)[:80]!r} is not a plain file name (letters, digits, _ . -, "
                         "no '..'); rebuild the subjects (dvc repro subjects)")


def write_renders(params: RendersParams, jobs: list[dict[str, Any]], results: list[dict[str, Any]],
                  out_dir: str | Path, wall: float, workers: int | None) -> dict[str, Any]:
    """``index.jsonl``, ``failures.jsonl``, ``timings.jsonl`` and ``summary.json`` from the
    results (in job order); returns the summary. :func:`check_failures` applies the threshold."""
    out = Path(out_dir)
    if len(results) != len(jobs):
        raise RuntimeError(f"{len(results)} render results for {len(jobs)} subjects; every job must return one record")
    ok = [r for r in results if "error" not in r]
    failed = [r for r in results if "error" in r]
    for r in failed:
        print(f"render failed: {r['id']} (seed {r['seed']}, index {r['index']}): {r['error']}", file=sys.stderr)
    atomic_write_text(out / "index.jsonl", "".join(json.dumps(_content(r), separators=(",", ":")) + "\n" for r in ok))
    atomic_write_text(out / "failures.jsonl", "".join(json.dumps(_content(r), separators=(",", ":")) + "\n" for r in failed))
    atomic_write_text(out / "timings.jsonl", "".join(
        json.dumps({"id": r["id"], "split": r["split"], **{k: r.get(k) for k in TIMING_KEYS}}, separators=(",", ":")) + "\n"
        for r in results))
    per_split = {}
    for split in SPLITS:
        n = sum(1 for j in jobs if j["subject"]["split"] == split)
        nf = sum(1 for r in failed if r["split"] == split)
        per_split[split] = {"subjects": n, "rendered": n - nf, "failed": nf}
    secs = [r["seconds"] for r in ok]
    summary = {
        "splits": per_split,
        "failures": dict(Counter(r["error"].split(":")[0] for r in failed)),
        "wall_seconds": round(wall, 2),
        "workers": workers,
        "median_seconds_per_subject": round(float(np.median(secs)), 3) if secs else None,
        **(_pool_use(results, wall, workers if len(jobs) > 1 else 1) if workers is not None else {}),
        "params": params.to_dict(),
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def check_failures(params: RendersParams, summary: Mapping[str, Any], out_dir: str | Path) -> None:
    """RuntimeError when more of a split failed than ``max_failed_fraction``."""
    out = Path(out_dir)
    for split, c in summary["splits"].items():
        if c["failed"] > math.floor(params.max_failed_fraction * c["subjects"]):
            raise RuntimeError(
                f"{c['failed']} of {c['subjects']} {split} subjects failed to decode or render "
                f"(more than max_failed_fraction = {params.max_failed_fraction}); see {out / 'failures.jsonl'} "
                "for seeds and reasons, fix the cause or raise the threshold"
            )


def finish_renders(params: RendersParams, jobs: list[dict[str, Any]], results: list[dict[str, Any]],
                   out_dir: str | Path, wall: float, workers: int | None) -> dict[str, Any]:
    """The stage's end, however the jobs ran: :func:`write_renders`, then :func:`check_failures`.

    ``workers`` is how many processes shared the work (None when unknown: the summary then
    leaves out how they spent their time). Raises RuntimeError, after writing the files, when
    more of a split failed than ``max_failed_fraction``.
    """
    summary = write_renders(params, jobs, results, out_dir, wall, workers)
    check_failures(params, summary, out_dir)
    return summary


def make_renders(
    params: RendersParams, subjects_dir: str | Path, out_dir: str | Path, progress: bool = True
) -> dict[str, Any]:
    """Render every subject of every split into ``out_dir`` on ``params.workers`` processes;
    returns the summary (:func:`finish_renders`). The folder is replaced whole at the end, also
    when the failure threshold then raises (the files say which subjects failed)."""

    from sketch2minsurf.io import atomic_dir

    out = Path(out_dir)
    with atomic_dir(out) as stage:
        summary = _render_into(params, subjects_dir, stage, progress)
    check_failures(params, summary, out)
    return summary


def _render_into(params: RendersParams, subjects_dir: str | Path, out: Path, progress: bool) -> dict[str, Any]:
    from sketch2minsurf.progress import progress as progress_bar

    jobs = render_jobs(params, subjects_dir, out)
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []
    bar = progress_bar(total=len(jobs), desc="renders", unit="subject", disable=not progress, file=sys.stderr)
    if params.workers == 1 or len(jobs) <= 1:
        for job in jobs:
            results.append(render_subject(job))
            bar.update()
    else:
        import multiprocessing as mp

        # spawn, not fork: each worker opens its own off-screen GL context from a clean state.
        with mp.get_context("spawn").Pool(params.workers) as pool:
            for r in pool.imap(render_subject, jobs, chunksize=2):
                results.append(r)
                bar.update()
    bar.close()
    return write_renders(params, jobs, results, out, time.perf_counter() - t0, params.workers)


def main(argv: list[str] | None = None) -> int:
    from tasks._cli import load_section

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", required=True, help="params.yaml to read the 'renders' section from")
    ap.add_argument("--subjects", required=True, help="folder written by the subjects stage")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)

    def body() -> None:
        params = RendersParams.from_dict(load_section(a.params, "renders"))
        s = make_renders(params, a.subjects, a.out, progress=not a.no_progress)
        n, ok = (sum(v[k] for v in s["splits"].values()) for k in ("subjects", "rendered"))
        return f"made {a.out}: {ok} of {n} subjects rendered, {n - ok} failed, on {s.get('workers')} worker(s)"

    # RuntimeError: too many subjects failed to render (the stage lists them)
    return run_stage(body, errors=(ValueError, RuntimeError), out=a.out,
                     start=f"renders: rendering every subject of {a.subjects} into {a.out}")


if __name__ == "__main__":
    raise SystemExit(main())
