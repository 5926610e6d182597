"""Prefect tasks shared by the flows: read the DAG, run one DVC stage, summarise, publish.

Each task is small and does one thing; the flows in ``train_eval.py`` and ``reevaluate.py`` only
choose which stages to run. Retries are given where I/O can fail and nowhere else: ``dvc pull`` /
``dvc push`` (remote storage) and a stage that could not start because another ``dvc`` held the
repository lock. A stage whose own code fails is not retried: training for minutes again to hit
the same bug would only hide it.
"""

from __future__ import annotations

import re
import subprocess
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Iterator, Sequence

import yaml
from prefect import get_run_logger, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from flows.dag import (
    REPORT_STAGES,
    DagError,
    Stage,
    apply_params_overlay,
    dvc_command,
    dvc_env,
    in_role,
    is_lock_error,
    read_stages,
    repro_outcome,
    stage_output,
)

TAIL_LINES = 40  # lines of a stage's output kept in the log and in an error
_BAR = re.compile(r"\d+%\|")  # a tqdm progress line
_EXC = re.compile(r"^[A-Za-z_][\w.]*(Error|Exception|Interrupt)\b")  # a traceback's last line


class StageFailed(RuntimeError):
    """A ``dvc repro`` of one stage exited non-zero."""


class DvcLockBusy(RuntimeError):
    """Another ``dvc`` process held the repository lock; worth a retry."""


@dataclass(frozen=True)
class StageRun:
    """What one ``dvc repro -s`` did."""

    stage: str
    outcome: str  # ran | restored | unchanged | failed | skipped
    seconds: float


def _dvc(root: str, *args: str, merged: bool = False) -> subprocess.CompletedProcess[str]:
    """Run dvc; ``merged`` sends its stderr into stdout, so a stage's lines stay in the order printed."""
    if merged:
        return subprocess.run(dvc_command(*args), cwd=root, env=dvc_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    return subprocess.run(dvc_command(*args), cwd=root, env=dvc_env(), capture_output=True, text=True)


def _tail(text: str, n: int = TAIL_LINES) -> str:
    return "\n".join(text.rstrip().splitlines()[-n:])


def _no_bars(text: str) -> str:
    """The output without progress-bar lines, which say nothing once the stage is done."""
    return "\n".join(ln for ln in text.splitlines() if not _BAR.search(ln) and ln.strip())


def _retry_on_lock(task, task_run, state) -> bool:  # noqa: ANN001 - Prefect's callback shape
    """Retry a stage only when dvc could not take the repository lock."""
    try:
        state.result()
    except DvcLockBusy:
        return True
    except Exception:  # noqa: BLE001 - any other failure is the stage's own and final
        return False
    return False


@task(cache_policy=NO_CACHE)
def load_stages(root: str) -> list[Stage]:
    """Read the stage graph from DVC, in run order."""
    stages = read_stages(root)
    get_run_logger().info("DVC pipeline: %s", " -> ".join(s.name for s in stages))
    return stages


@task(cache_policy=NO_CACHE)
def overlay_params(root: str, overlay: str, allow_unsafe: bool = False) -> None:
    """Merge a params overlay (e.g. the GPU profile) into params.yaml (see ``apply_params_overlay``
    for what ``allow_unsafe`` lets through)."""
    apply_params_overlay(root, overlay, allow_unsafe=allow_unsafe)
    get_run_logger().info("merged %s into params.yaml", overlay)


@task(cache_policy=NO_CACHE, retries=3, retry_delay_seconds=[10, 30, 90])
def dvc_pull(root: str) -> None:
    """Fetch cached stage outputs from the configured DVC remote."""
    res = _dvc(root, "pull", "--allow-missing")
    if res.returncode != 0:
        raise RuntimeError(f"dvc pull failed: {_tail(res.stderr or res.stdout, 3)}")


@task(cache_policy=NO_CACHE, retries=3, retry_delay_seconds=[10, 30, 90])
def dvc_push(root: str) -> None:
    """Upload the run's outputs to the configured DVC remote."""
    res = _dvc(root, "push")
    if res.returncode != 0:
        raise RuntimeError(f"dvc push failed: {_tail(res.stderr or res.stdout, 3)}")


#: How many stage commands may run at once in this flow run (``run_graph``'s ``parallel``).
_SLOTS = threading.BoundedSemaphore(1)


@contextmanager
def _turn(log: Any, stage: str) -> Iterator[None]:
    """Hold one of :data:`_SLOTS` while the stage's command runs; say so when it has to wait
    (the task shows as running in the UI meanwhile)."""
    slots = _SLOTS
    if not slots.acquire(blocking=False):
        log.info("%s: waiting for a running stage to finish (the flow's parallel setting)", stage)
        slots.acquire()
    try:
        yield
    finally:
        slots.release()


def _fail(stage: str, code: int, out: str, what: str = "dvc exit") -> StageFailed:
    """The stage's own one-line error (the stages print "error: ..."), which says more than DVC's."""
    lines = [ln.strip() for ln in out.splitlines() if ln.strip()]
    last = next((ln for ln in reversed(lines) if ln.lower().startswith("error:") and "failed to reproduce" not in ln),
                None) or next((ln for ln in reversed(lines) if _EXC.match(ln)), lines[-1] if lines else "no output")
    return StageFailed(f"stage {stage!r} failed ({what} {code}): {last.strip()} "
                       f"- fix it and run again (dvc repro {stage} shows the full output)")


def _log_ran(log: Any, stage: str, out: str) -> None:
    own = _tail(_no_bars(stage_output(stage, out)), 12)
    log.info("last lines of %s:\n%s", stage, own or "(the stage printed nothing)")


@task(
    cache_policy=NO_CACHE,
    retries=2,
    retry_delay_seconds=[5, 20],
    retry_condition_fn=_retry_on_lock,
    task_run_name="dvc repro {stage}",
)
def repro_stage(root: str, stage: str, force: bool = False) -> StageRun:
    """Run one DVC stage (``dvc repro -s``); DVC skips it when nothing it depends on changed.

    ``dvc repro`` holds the repository lock while the stage runs, so the flow's stage tasks take
    turns (:data:`_SLOTS`); the retry is for a ``dvc`` started outside the flow."""
    log = get_run_logger()
    args = ["repro", "--single-item", stage] + (["--force"] if force else [])
    with _turn(log, stage):
        t0 = time.perf_counter()
        res = _dvc(root, *args, merged=True)
        secs = round(time.perf_counter() - t0, 2)
    out = res.stdout
    if res.returncode != 0:
        if is_lock_error(out):
            raise DvcLockBusy(f"dvc repro {stage}: another dvc process holds the repository lock (retried; "
                              "wait for it to finish, or remove .dvc/tmp/lock if no dvc is running)")
        log.error("dvc repro %s failed after %.1f s:\n%s", stage, secs, _tail(stage_output(stage, out) or out))
        raise _fail(stage, res.returncode, out)
    outcome = repro_outcome(stage, out)
    log.info("%s: %s in %.1f s", stage, outcome, secs)
    if outcome == "ran":
        _log_ran(log, stage, out)
    return StageRun(stage, outcome, secs)


@task(cache_policy=NO_CACHE, task_run_name="run {stage.name}")
def run_stage_beside(root: str, stage: Stage, force: bool = False) -> StageRun:
    """Run one stage beside others: ``dvc status`` decides, the command runs outside DVC's
    repository lock, and ``dvc commit`` records it in dvc.lock and the cache.

    This is DVC's own way to record a command run by hand; the lock is held only for the status
    and the commit (``--wait-for-lock``: the stages running beside this one hold it briefly).
    The outputs are removed first, as ``dvc repro`` removes them (``persist`` ones stay).
    """
    import json
    import shutil

    log = get_run_logger()
    t0 = time.perf_counter()
    res = _dvc(root, "--wait-for-lock", "status", "--json", stage.name)
    if res.returncode != 0:
        raise _fail(stage.name, res.returncode, res.stdout + res.stderr)
    changed = json.loads(res.stdout or "{}")
    if not force and not changed:
        log.info("%s: unchanged (dvc status)", stage.name)
        return StageRun(stage.name, "unchanged", round(time.perf_counter() - t0, 2))
    with _turn(log, stage.name):
        for out in stage.outs:
            path = Path(root) / out
            if out in stage.persist or not path.exists():
                continue
            shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
        log.info("%s: %s\n> %s", stage.name, "forced" if force else json.dumps(changed)[:300], stage.cmd)
        ran = subprocess.run(stage.cmd, shell=True, cwd=root, env=dvc_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    if ran.returncode != 0:
        log.error("%s failed after %.1f s:\n%s", stage.name, time.perf_counter() - t0, _tail(ran.stdout))
        raise _fail(stage.name, ran.returncode, ran.stdout, "exit")
    res = _dvc(root, "--wait-for-lock", "commit", "--force", stage.name)
    if res.returncode != 0:
        raise StageFailed(f"stage {stage.name!r} ran but dvc commit failed: {_tail(res.stderr or res.stdout, 3)}")
    secs = round(time.perf_counter() - t0, 2)
    log.info("%s: ran in %.1f s", stage.name, secs)
    _log_ran(log, stage.name, ran.stdout)
    return StageRun(stage.name, "ran", secs)


def run_graph(root: str, plan: Sequence[Stage], force: set[str] = frozenset(), parallel: int = 1) -> list[StageRun]:
    """Run ``plan`` as DVC's graph: each stage's task waits on the tasks of its own upstream
    stages (so Prefect draws the DAG), and a stage whose upstream failed is recorded as skipped.

    ``parallel`` is how many stage commands may run at once. With 1 every stage goes through
    ``dvc repro``, which holds the repository lock while it runs; above 1 the stages run beside
    each other through :func:`run_stage_beside`. Returns the runs in plan order; the failure,
    if any, is raised by the caller after the summary is published.
    """
    global _SLOTS
    if parallel < 1:
        raise DagError(f"parallel = {parallel}: give at least 1 (stage commands at once)")
    _SLOTS = threading.BoundedSemaphore(parallel)
    futures: dict[str, Any] = {}
    for s in plan:  # run order, so every upstream future exists before its stage is submitted
        ups = [futures[u] for u in s.upstream if u in futures]
        if parallel == 1:
            futures[s.name] = repro_stage.submit(root, s.name, force=s.name in force, wait_for=ups)
        else:
            futures[s.name] = run_stage_beside.submit(root, s, force=s.name in force, wait_for=ups)
    runs: list[StageRun] = []
    for s in plan:
        fut = futures[s.name]
        fut.wait()
        state = fut.state
        if state.is_completed():
            # A copy: Prefect links a task's result object to its task, and the summary would
            # then draw an edge from every stage, burying DVC's DAG in the run's graph.
            runs.append(replace(fut.result()))
        elif state.is_failed() or state.is_crashed():
            runs.append(StageRun(s.name, "failed", 0.0))
        else:  # NotReady: an upstream stage failed, so this one never started
            runs.append(StageRun(s.name, "skipped", 0.0))
    return runs


def _md_cell(x: Any) -> str:
    return str(x).replace("|", "\\|").replace("\n", " ")


@task(cache_policy=NO_CACHE)
def summarize(root: str, plan: Sequence[Stage], runs: Sequence[StageRun]) -> str:
    """Markdown: stage outcomes, ``dvc metrics show`` and the params the stages used."""
    outs = {s.name: s.outs for s in plan}
    lines = ["## Pipeline run", "", "| stage | outcome | seconds | outputs |", "|---|---|---:|---|"]
    for r in runs:
        lines.append(f"| {_md_cell(r.stage)} | {r.outcome} | {r.seconds:.1f} | {_md_cell(', '.join(outs.get(r.stage, ())))} |")
    res = _dvc(root, "metrics", "show", "--md")
    # With no metrics files dvc prints a header without rows: that is "none yet", not a table.
    metrics = res.stdout.strip() if res.returncode == 0 and len(res.stdout.strip().splitlines()) > 2 else ""
    lines += ["", "## Metrics (`dvc metrics show`)", "", metrics or "_No metrics files in the pipeline yet._"]
    lines += ["", "## Params (as recorded in `dvc.lock`)", "", "```yaml", _locked_params(root).rstrip(), "```"]
    return "\n".join(lines) + "\n"


def _locked_params(root: str) -> str:
    """The params sections the stages were run with, deduplicated, as YAML."""
    lock = Path(root) / "dvc.lock"
    if not lock.is_file():
        return "# no dvc.lock yet"
    data = yaml.safe_load(lock.read_text(encoding="utf-8")) or {}
    merged: dict[str, Any] = {}
    for st in (data.get("stages") or {}).values():
        for _file, sections in (st.get("params") or {}).items():
            if _file == "params.yaml":
                merged.update(sections)
    # Flow style for the innermost mappings and lists keeps a section to a few lines.
    return yaml.safe_dump(merged, sort_keys=False, width=100, default_flow_style=None) if merged else "# no params recorded"


def report_markdown(root: str, stages: Sequence[Stage]) -> dict[str, str]:
    """The report stages' Markdown outputs by artifact key: ``ablation.md`` is ``ablation-table``."""
    found: dict[str, str] = {}
    for s in in_role(stages, REPORT_STAGES):
        for out in s.outs:
            p = Path(root) / out
            files = sorted(p.rglob("*.md")) if p.is_dir() else [p] if p.suffix == ".md" else []
            for f in files:
                key = "".join(c if c.isalnum() else "-" for c in f.stem.lower()).strip("-") + "-table"
                if f.is_file() and key not in found:
                    found[key] = f.read_text(encoding="utf-8")
    return found


@task(cache_policy=NO_CACHE)
def publish(root: str, stages: Sequence[Stage], summary: str, flow: str) -> list[str]:
    """Publish the report's tables (once a report stage wrote them) and the run summary as artifacts."""
    keys = []
    for key, table in report_markdown(root, stages).items():
        create_markdown_artifact(key=key, markdown=table, description=f"{flow}: {key.replace('-', ' ')}")
        keys.append(key)
    create_markdown_artifact(key="pipeline-summary", markdown=summary, description=f"{flow}: stage outcomes, metrics, params")
    keys.append("pipeline-summary")
    return keys


def finish(runs: Sequence[StageRun]) -> dict[str, str]:
    """Outcome per stage; raises when a stage failed, so the flow run ends FAILED."""
    bad = [r.stage for r in runs if r.outcome == "failed"]
    if bad:
        skipped = [r.stage for r in runs if r.outcome == "skipped"]
        raise StageFailed(f"stage {bad[0]!r} failed" + (f"; not run: {', '.join(skipped)}" if skipped else "")
                          + " (see that task's log)")
    return {r.stage: r.outcome for r in runs}


__all__ = [
    "DagError",
    "StageFailed",
    "StageRun",
    "load_stages",
    "overlay_params",
    "dvc_pull",
    "dvc_push",
    "repro_stage",
    "run_graph",
    "run_stage_beside",
    "summarize",
    "publish",
    "finish",
]
