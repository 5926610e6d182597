"""Rendering and decoding fanned out onto Dask through Prefect's ``DaskTaskRunner``.

The per-item work is the project's own: ``tasks.renders.render_chunk`` (the ``renders`` stage's
job function: each subject's camera, decoded surface and images) and
``sketch2minsurf.decoder.decode`` (one skeleton to surface, shell and report). Each item is one
Prefect task, mapped over a Dask cluster: a local one by default (``workers`` processes, one
thread each, since VTK and the decoder are single-threaded), or an existing scheduler given by
``address`` (``tcp://host:8786``) when the work outgrows one machine. Dask workers need the
project installed and the input paths reachable; results come back to the flow, which writes
the index files.

Two flows:

- ``render-fanout``: the subjects of a ``subjects`` stage output rendered into ``out``: the
  stage's own jobs (``tasks.renders.render_jobs``), run ``--chunk`` subjects per task, and its
  own end (``tasks.renders.finish_renders``): the same ``index.jsonl``, ``failures.jsonl`` and
  ``summary.json``, and the same failure threshold, which exits 2 with one line (the stage
  stays what ``dvc repro`` runs; this is the same work spread wider).
- ``decode-fanout``: every skeleton of a JSONL file (predictions, one per line; a null or
  invalid line is counted as a failure with its reason) decoded into ``out/<line>/``.

Command line (from the repository root)::

    python -m flows.fanout render --subjects data/subjects --out out/renders --workers 2
    python -m flows.fanout decode --skeletons preds.jsonl --out out/surfaces --address tcp://...
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.cache_policies import NO_CACHE
from prefect_dask import DaskTaskRunner


def dask_runner(workers: int = 2, address: str | None = None) -> DaskTaskRunner:
    """A Dask task runner: a scheduler at ``address``, or a local cluster of ``workers`` processes."""
    if address:
        return DaskTaskRunner(address=address)
    # Processes, one thread each: VTK's off-screen context and the decoder's sparse solves are
    # not thread-parallel, and a process per core is what the renders stage uses too.
    return DaskTaskRunner(cluster_kwargs={"n_workers": workers, "threads_per_worker": 1, "processes": True,
                                          "dashboard_address": None})


def _write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    from sketch2minsurf.skeleton import atomic_write_text

    atomic_write_text(path, "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in rows))


# --- rendering ------------------------------------------------------------------------------


@task(cache_policy=NO_CACHE, task_run_name="render {jobs[0][subject][id]}")
def render_many(jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The renders stage's own job function over a chunk of subjects (never raises: failures come
    back as records)."""
    from tasks.renders import render_chunk

    return render_chunk(jobs)


@flow(name="render-fanout", task_runner=dask_runner())
def render_fanout(subjects: str, out: str, params_file: str = "params.yaml", limit: int | None = None,
                  chunk: int = 1, workers: int | None = None) -> dict[str, int]:
    """Render every subject (or the first ``limit``) as Dask-mapped tasks of ``chunk`` subjects,
    then finish as the stage does: index, failures, summary, and the failure threshold (a
    RuntimeError, after the files are written). ``workers`` is recorded in the summary."""
    import time

    from tasks._cli import load_section
    from sketch2minsurf.io import atomic_dir
    from tasks.renders import RendersParams, check_failures, render_jobs, write_renders

    log = get_run_logger()
    if chunk < 1:
        raise ValueError(f"chunk = {chunk}: give at least 1 subject per task")
    out_dir = Path(out)
    params = RendersParams.from_dict(load_section(str(params_file), "renders"))
    # As in the stage: the set is written into a temporary folder beside `out` and swapped in
    # whole, so a killed flow never leaves a half index (the workers must reach that folder too).
    with atomic_dir(out_dir) as stage:
        jobs = render_jobs(params, Path(subjects), stage, limit)
        chunks = [jobs[i:i + chunk] for i in range(0, len(jobs), chunk)]
        log.info("rendering %d subjects on Dask in %d tasks", len(jobs), len(chunks))
        t0 = time.perf_counter()
        results = [r for part in render_many.map(chunks).result() for r in part]
        summary = write_renders(params, jobs, results, stage, time.perf_counter() - t0, workers)
    check_failures(params, summary, out_dir)
    failed = sum(s["failed"] for s in summary["splits"].values())
    return {"rendered": len(jobs) - failed, "failed": failed}


# --- decoding -------------------------------------------------------------------------------


@task(cache_policy=NO_CACHE, task_run_name="decode {index}")
def decode_one(index: int, skeleton: dict[str, Any] | None, out: str, alpha: float | None, resolution: int | None) -> dict[str, Any]:
    """Decode one skeleton into ``out/<index>/``; a bad one comes back as a record with ``error``."""
    from sketch2minsurf.decoder import decode, write_outputs

    if skeleton is None:
        return {"index": index, "error": "no skeleton (the prediction did not parse)"}
    try:
        res = decode(skeleton, alpha=alpha, resolution=resolution)
        write_outputs(res, Path(out) / f"{index:05d}")
    except Exception as e:  # noqa: BLE001 - counted and reported per item, never skipped silently
        return {"index": index, "error": f"{type(e).__name__}: {' '.join(str(e).split())}"}
    rep = res.report
    return {"index": index, "edge_manifold": bool(rep["edge_manifold"]), "watertight": bool(rep["solid"]["watertight"]),
            "genus": rep["genus"], "stopped": rep["relaxation"]["stopped"]}


def read_skeletons(path: Path) -> list[dict[str, Any] | None]:
    """One skeleton per JSONL line; a prediction record's ``skeleton`` key is taken when present."""
    items: list[dict[str, Any] | None] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        rec = json.loads(line)
        items.append(rec.get("skeleton", rec) if isinstance(rec, dict) and "nodes" not in rec else rec)
    return items


@flow(name="decode-fanout", task_runner=dask_runner())
def decode_fanout(skeletons: str, out: str, alpha: float | None = None, resolution: int | None = None) -> dict[str, int]:
    """Decode every skeleton of a JSONL file as one Dask-mapped task each."""
    log = get_run_logger()
    items = read_skeletons(Path(skeletons))
    log.info("decoding %d skeletons on Dask", len(items))
    futures = [decode_one.submit(i, sk, out, alpha, resolution) for i, sk in enumerate(items)]
    results = [f.result() for f in futures]
    Path(out).mkdir(parents=True, exist_ok=True)
    _write_jsonl(Path(out) / "decoded.jsonl", results)
    failed = [r for r in results if "error" in r]
    for r in failed:
        log.warning("decode %d failed: %s", r["index"], r["error"])
    return {"decoded": len(results) - len(failed), "failed": len(failed),
            "edge_manifold": sum(bool(r.get("edge_manifold")) for r in results),
            "watertight": sum(bool(r.get("watertight")) for r in results)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Fan rendering or decoding out onto Dask.")
    sub = ap.add_subparsers(dest="what", required=True)
    r = sub.add_parser("render", help="render the subjects of a subjects-stage folder")
    r.add_argument("--subjects", required=True)
    r.add_argument("--params", default="params.yaml", help="params file with the 'renders' section")
    r.add_argument("--limit", type=int, default=None, help="render only the first N subjects")
    r.add_argument("--chunk", type=int, default=1, help="subjects per Dask task")
    d = sub.add_parser("decode", help="decode every skeleton of a JSONL file")
    d.add_argument("--skeletons", required=True)
    d.add_argument("--alpha", type=float, default=None, help="skeletal constraint (default: the decoder's, DecodeConfig.alpha)")
    d.add_argument("--resolution", type=int, default=None)
    for p in (r, d):
        p.add_argument("--out", required=True)
        p.add_argument("--workers", type=int, default=2, help="local Dask worker processes")
        p.add_argument("--address", default=None, help="an existing Dask scheduler (tcp://host:8786)")
    a = ap.parse_args(argv)
    runner = dask_runner(a.workers, a.address)
    try:
        if a.what == "render":
            res = render_fanout.with_options(task_runner=runner)(a.subjects, a.out, a.params, a.limit, a.chunk,
                                                                 None if a.address else a.workers)
        else:
            res = decode_fanout.with_options(task_runner=runner)(a.skeletons, a.out, a.alpha, a.resolution)
    except (ValueError, RuntimeError) as e:
        # Bad input, or more renders failed than the stage's threshold allows (the files say which).
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    # Items that failed are counted in the result (and listed in the index files), not an error
    # of the fan-out: a prediction that does not decode is data, as in the stages. Renders past
    # the stage's failure threshold are the error above, as in the renders stage.
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
