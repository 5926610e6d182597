"""Rendering and decoding fanned out onto Dask through Prefect's ``DaskTaskRunner``.

The per-item work is the project's own: ``tasks.renders.render_subject`` (one subject's camera,
decoded surface and images, exactly as the ``renders`` stage does it) and
``sketch2minsurf.decoder.decode`` (one skeleton to surface, shell and report). Each item is one
Prefect task, mapped over a Dask cluster: a local one by default (``workers`` processes, one
thread each, since VTK and the decoder are single-threaded), or an existing scheduler given by
``address`` (``tcp://host:8786``) when the work outgrows one machine. Dask workers need the
project installed and the input paths reachable; results come back to the flow, which writes
the index files.

Two flows:

- ``render-fanout``: the subjects of a ``subjects`` stage output rendered into ``out``, with the
  same ``index.jsonl`` / ``failures.jsonl`` records as the ``renders`` stage (the stage stays
  what ``dvc repro`` runs; this is the same work spread wider).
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


@task(cache_policy=NO_CACHE, task_run_name="render {job[subject][id]}")
def render_one(job: dict[str, Any]) -> dict[str, Any]:
    """Camera, decode and images for one subject (never raises: failures come back as records)."""
    from tasks.renders import render_subject

    return render_subject(job)


def render_jobs(subjects: Path, out: Path, params_file: Path, limit: int | None = None) -> list[dict[str, Any]]:
    """One job per subject, as the renders stage builds them from its params section."""
    from tasks.renders import SPLITS, RendersParams
    from tasks._cli import load_section

    params = RendersParams.from_dict(load_section(str(params_file), "renders"))
    pdict = params.to_dict()
    jobs = []
    for split in SPLITS:
        path = subjects / f"{split}.jsonl"
        if not path.is_file():
            raise ValueError(f"{path}: missing; run the subjects stage first (dvc repro subjects)")
        for line in path.read_text(encoding="utf-8").splitlines():
            if line.strip():
                jobs.append({"subject": json.loads(line), "params": pdict,
                             "modes": list(params.modes.get(split, ())), "out": str(out)})
    return jobs[:limit] if limit is not None else jobs


@flow(name="render-fanout", task_runner=dask_runner())
def render_fanout(subjects: str, out: str, params_file: str = "params.yaml", limit: int | None = None) -> dict[str, int]:
    """Render every subject (or the first ``limit``) as one Dask-mapped task each."""
    log = get_run_logger()
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = render_jobs(Path(subjects), out_dir, Path(params_file), limit)
    log.info("rendering %d subjects on Dask", len(jobs))
    results = render_one.map(jobs).result()
    ok = [r for r in results if "error" not in r]
    failed = [r for r in results if "error" in r]
    for r in failed:
        log.warning("render failed: %s (seed %s): %s", r["id"], r["seed"], r["error"])
    _write_jsonl(out_dir / "index.jsonl", ok)
    _write_jsonl(out_dir / "failures.jsonl", failed)
    return {"rendered": len(ok), "failed": len(failed)}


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
    if a.what == "render":
        res = render_fanout.with_options(task_runner=runner)(a.subjects, a.out, a.params, a.limit)
    else:
        res = decode_fanout.with_options(task_runner=runner)(a.skeletons, a.out, a.alpha, a.resolution)
    # Items that failed are counted in the result (and listed in the index files), not an error
    # of the fan-out: a prediction that does not decode is data, as in the stages.
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
